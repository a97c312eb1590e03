"""Conformation points: where the 14 markers sit on a face texture, as a JSON file.

Format (``facecast-points`` version 1)::

    {"format": "facecast-points", "version": 1,
     "image_size": [512, 512],
     "points": [[x, y], ... 14 entries in marker order],
     "names": ["forehead_l", ...]}          # optional, informative

Coordinates are texture pixels, x right and y down. ``names`` is written for
people editing the file by hand; it is checked when present.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facecast_common.files import UserFile
from protocol.errors import shorten
from protocol.layout import MARKER_NAMES, N_MARKERS, DegenerateFace, FaceMetrics

FORMAT = "facecast-points"
VERSION = 1
ASSETS = Path(__file__).resolve().parent.parent / "assets"
DEFAULT_POINTS = ASSETS / "default_face.json"


class PointsError(ValueError):
    """A points file that cannot be used; the message names the file and the fix."""


@dataclass(frozen=True)
class Conformation:
    """Texture positions of the markers.

    Attributes
    ----------
    points : ndarray, shape (14, 2)
    image_size : (int, int)
        ``(w, h)`` of the texture the points belong to.
    """

    points: np.ndarray
    image_size: tuple[int, int]

    @property
    def metrics(self) -> FaceMetrics:
        return FaceMetrics.from_neutral(self.points)


MAX_SIZE = 65535  # texture pixels per side a points file may name
MAX_FILE_BYTES = 1 << 20  # a points file is about a kilobyte
POINTS_FILE = UserFile(
    "points file",
    MAX_FILE_BYTES,
    "give a JSON points file (docs/client.md), e.g. one saved by the edit mode",
    PointsError,
)


def _is_number(c) -> bool:
    # Compared as-is: a 400-digit integer is a number too, just out of range (and
    # float() of it would overflow).
    return bool(
        isinstance(c, (int, float, np.integer, np.floating)) and not isinstance(c, bool) and -1e9 <= c <= 1e9
    )


def validate(points, image_size, where: str = "points") -> Conformation:
    """Check shape, finiteness, bounds and face metrics; raise PointsError naming the problem."""
    if not (
        isinstance(image_size, (list, tuple, np.ndarray))
        and len(image_size) == 2
        and all(_is_number(v) and float(v).is_integer() for v in image_size)
    ):
        raise PointsError(
            f"{where}: image_size must be [width, height] in whole pixels, got {shorten(image_size, 60)}"
        )
    w, h = int(image_size[0]), int(image_size[1])
    if not (0 < w <= MAX_SIZE and 0 < h <= MAX_SIZE):
        raise PointsError(f"{where}: image_size must be in [1, {MAX_SIZE}] pixels, got {[w, h]}")
    if not isinstance(points, (list, tuple, np.ndarray)) or len(points) != N_MARKERS:
        n = len(points) if isinstance(points, (list, tuple, np.ndarray, dict, str)) else "no"
        raise PointsError(f"{where}: needs exactly {N_MARKERS} points (one per marker), got {n}")
    out = np.empty((N_MARKERS, 2))
    for i, p in enumerate(points):
        ok = (
            isinstance(p, (list, tuple, np.ndarray))
            and len(p) == 2
            and all(_is_number(c) and math.isfinite(c) for c in p)
        )
        if not ok:
            raise PointsError(
                f"{where}: point {i} ({MARKER_NAMES[i]}) must be [x, y] numbers, got {shorten(p, 60)}"
            )
        x, y = float(p[0]), float(p[1])
        if not (0 <= x <= w and 0 <= y <= h):
            raise PointsError(
                f"{where}: point {i} ({MARKER_NAMES[i]}) = [{x:g}, {y:g}] lies outside the {w}x{h} texture"
            )
        out[i] = x, y
    try:
        FaceMetrics.from_neutral(out)
    except DegenerateFace as e:
        raise PointsError(f"{where}: {e}; place the points as on a neutral face") from None
    return Conformation(out, (w, h))


def load_points(path: str | Path | None) -> Conformation:
    """Read a points file (None: the default face's)."""
    p = Path(path) if path is not None else DEFAULT_POINTS
    text = POINTS_FILE.read_text(p)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise PointsError(
            f"points file {p} is not valid JSON: {e.msg} at line {e.lineno} column {e.colno}"
        ) from None
    except (RecursionError, ValueError):  # nesting too deep; an integer too long to read
        raise PointsError(
            f"points file {p}: JSON nested too deeply or with a number too long "
            "to read; see the format in docs/client.md"
        ) from None
    if not isinstance(doc, dict):
        raise PointsError(f'points file {p}: expected a JSON object with "points" and "image_size"')
    if doc.get("format", FORMAT) != FORMAT:
        raise PointsError(f"points file {p}: format is {shorten(doc.get('format'), 60)}, expected {FORMAT!r}")
    version = doc.get("version", VERSION)
    if isinstance(version, bool) or version != VERSION:
        raise PointsError(
            f"points file {p}: version {shorten(version, 40)} is not supported "
            f"(this client reads version {VERSION})"
        )
    for key in ("points", "image_size"):
        if key not in doc:
            raise PointsError(f"points file {p} lacks the key {key!r}")
    names = doc.get("names")
    if names is not None and (not isinstance(names, list) or names != list(MARKER_NAMES)):
        raise PointsError(f"points file {p}: names must list the markers in order {list(MARKER_NAMES)}")
    return validate(doc["points"], doc["image_size"], f"points file {p}")


def save_points(path: str | Path, conformation: Conformation) -> None:
    """Write a points file (atomically: a crash never leaves half a file)."""
    c = validate(np.asarray(conformation.points).tolist(), conformation.image_size, str(path))
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "image_size": list(c.image_size),
        "points": [[round(float(x), 2), round(float(y), 2)] for x, y in c.points],
        "names": list(MARKER_NAMES),
    }
    from facecast_common.safe_output import write_atomic

    try:
        write_atomic(Path(path), json.dumps(doc, indent=1) + "\n")
    except ValueError as e:  # a directory, a link or a file of another user
        raise PointsError(str(e)) from None


class PointEditor:
    """Placing conformation points by clicking (the client's edit mode), without any GUI.

    Click near a point (within ``pick_radius`` texture pixels) to select it;
    click elsewhere to move the selected point there; drag to move it; ``next``
    selects the following marker (so points can be placed in order by clicking).
    Coordinates are texture pixels.
    """

    def __init__(self, conformation: Conformation, pick_radius: float = 12.0):
        self.points = np.array(conformation.points, dtype=float)
        self.image_size = conformation.image_size
        self.pick_radius = pick_radius
        self.selected: int | None = None

    def click(self, xy) -> None:
        p = np.asarray(xy, float)
        d = np.linalg.norm(self.points - p, axis=1)
        nearest = int(np.argmin(d))
        if d[nearest] <= self.pick_radius or self.selected is None:
            self.selected = nearest
        else:
            self.points[self.selected] = np.clip(p, 0, self.image_size)

    def drag(self, xy) -> None:
        if self.selected is not None:
            self.points[self.selected] = np.clip(np.asarray(xy, float), 0, self.image_size)

    def next(self) -> None:
        self.selected = 0 if self.selected is None else (self.selected + 1) % N_MARKERS

    def conformation(self) -> Conformation:
        """The edited points, validated (PointsError if they no longer make a face)."""
        return validate(self.points.tolist(), self.image_size, "edited points")

    def save(self, path) -> Conformation:
        c = self.conformation()
        save_points(path, c)
        return c
