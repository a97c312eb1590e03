"""Tracker configuration: bead colour bounds and tracker options, from TOML (design.md).

A config file looks like::

    [markers]
    hsv_low = [50, 120, 70]      # OpenCV HSV: H 0..179, S and V 0..255
    hsv_high = [74, 255, 255]    # hsv_low H > hsv_high H: the hue range wraps (red)
    auto_colour = false          # learn the bounds from the calibration frame instead

    [tracker]
    smoothing = "one_euro"       # none | half_gaussian | one_euro
    max_dropped = 4              # re-initialise after more than this many dropped frames
    auto_reinit = true           # find the face and re-label by itself after a loss
    rectification = "model"      # model (3-D head model) | homography (reference quad)
    refine_model = true          # learn the bead depths from the first seconds of motion
    eyes = true                  # measure the eyes (openness, gaze) from the same frames
    pose_texture = true          # the nose's rigid texture for yaw and pitch (false: the beads alone)

    [camera]                     # optional: a calibrated camera (default: focal = width)
    fx = 800.0                   # px, at image_size
    fy = 800.0
    cx = 319.5
    cy = 239.5
    distortion = [0.0, 0.0, 0.0, 0.0, 0.0]   # OpenCV k1 k2 p1 p2 k3 (optional)
    image_size = [640, 480]      # the size these were measured at; scaled to others

Every key is optional; unknown keys are errors (a typo must not be silently ignored).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import cast

from facecast_common.errors import ConfigError
from facecast_common.files import UserFile
from facecast_common.tables import check_keys, check_table

DEFAULT_HSV_LOW = (50, 120, 70)
DEFAULT_HSV_HIGH = (74, 255, 255)
SMOOTHERS = ("none", "half_gaussian", "one_euro")
MAX_DROPPED = 10_000
MAX_CONFIG_BYTES = 1 << 20  # a tracker config is a few hundred bytes
CONFIG_FILE = UserFile(
    "config file",
    MAX_CONFIG_BYTES,
    "give the path of a TOML file with a [markers] section (docs/tracker.md)",
    ConfigError,
)
CENTRES = ("colour", "threshold")
RECTIFICATIONS = ("model", "homography")
_CAMERA_KEYS = ("fx", "fy", "cx", "cy", "distortion", "image_size")


def _short(v) -> str:
    from protocol.errors import shorten

    return shorten(v, 60)


@dataclass
class TrackerConfig:
    """Everything the tracker core can be tuned with.

    Attributes
    ----------
    hsv_low, hsv_high : tuple of 3 int
        OpenCV HSV bounds of the bead colour (H 0..179, S, V 0..255). ``hsv_low[0] >
        hsv_high[0]`` means the hue range wraps around 0 (red beads).
    auto_colour : bool
        Learn the bounds from the calibration frame (colour_calibration.py); the
        bounds above are the first guess.
    smoothing : str
        Causal temporal filter of rectified positions, one of :data:`SMOOTHERS`.
    max_dropped : int
        Consecutive dropped frames tolerated before the tracker re-initialises.
    auto_reinit : bool
        Re-initialise by finding the face and re-labelling against the stored
        calibration (no performer action); False falls back to a fresh calibration.
    one_euro_min_cutoff, one_euro_beta : float
        One Euro filter parameters (Hz at 30 fps, and speed coefficient).
    half_gaussian_sigma : float
        Width in frames of the causal half-Gaussian window.
    min_quality : float
        Lowest quality of match (0..1) a blob needs to count as a marker.
    centres : str
        How a bead's sub-pixel centre is measured, one of :data:`CENTRES`:
        ``"colour"`` weights each pixel by the bead's share of its colour (not
        pulled by a dark brow or lips under the rim), ``"threshold"`` is the
        centroid of the thresholded region.
    rectification : str
        ``"model"``: remove the head motion in 3-D with the head model and pose;
        ``"homography"``: map the reference quad onto its calibration position.
    refine_model : bool
        Refine the head model's depths from the first seconds of head motion.
    eyes : bool
        Measure both eyes' openness and gaze (vision/eyes.py) and send them.
    pose_texture : bool
        Track the rigid texture of the nose and between the eyes (optical flow) for the
        head pose, so that a smile's cheek raise or a brow raise does not read as a nod.
    camera : dict or None
        Calibrated intrinsics ``fx, fy, cx, cy`` px, optional ``distortion``
        (OpenCV coefficients) and ``image_size`` (w, h) they were measured at;
        None: focal length = image width, principal point at the centre.
    """

    hsv_low: tuple[int, int, int] = DEFAULT_HSV_LOW
    hsv_high: tuple[int, int, int] = DEFAULT_HSV_HIGH
    auto_colour: bool = False
    smoothing: str = "one_euro"
    max_dropped: int = 4
    auto_reinit: bool = True
    one_euro_min_cutoff: float = 3.0
    one_euro_beta: float = 30.0
    half_gaussian_sigma: float = 1.0
    min_quality: float = 0.25
    centres: str = "colour"
    rectification: str = "model"
    refine_model: bool = True
    eyes: bool = True
    pose_texture: bool = True
    camera: dict | None = None

    def __post_init__(self):
        self.hsv_low = _check_hsv("hsv_low", self.hsv_low)
        self.hsv_high = _check_hsv("hsv_high", self.hsv_high)
        if self.smoothing not in SMOOTHERS:
            raise ConfigError(f"smoothing = {_short(self.smoothing)} is not one of {', '.join(SMOOTHERS)}")
        if self.centres not in CENTRES:
            raise ConfigError(f"centres = {_short(self.centres)} is not one of {', '.join(CENTRES)}")
        if (
            isinstance(self.max_dropped, bool)
            or not isinstance(self.max_dropped, int)
            or not 0 <= self.max_dropped <= MAX_DROPPED
        ):
            # (booleans are ints in Python: `max_dropped = true` must not mean 1)
            raise ConfigError(
                f"max_dropped = {_short(self.max_dropped)} must be an integer in [0, {MAX_DROPPED}]"
            )
        for name, lo, hi in (
            ("one_euro_min_cutoff", 0.01, 1000.0),
            ("one_euro_beta", 0.0, 1e6),
            ("half_gaussian_sigma", 0.01, 100.0),
            ("min_quality", 0.0, 1.0),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
                raise ConfigError(f"{name} = {_short(v)} must be a number in [{lo:g}, {hi:g}]")
        if self.rectification not in RECTIFICATIONS:
            raise ConfigError(
                f"rectification = {_short(self.rectification)} is not one of {', '.join(RECTIFICATIONS)}"
            )
        if self.camera is not None:
            self.camera = _check_camera(self.camera)
        for s, lo, hi in zip(("S", "V"), self.hsv_low[1:], self.hsv_high[1:]):
            if lo > hi:
                raise ConfigError(
                    f"hsv_low {s} = {lo} is above hsv_high {s} = {hi}; swap them "
                    "(only the hue range may wrap)"
                )

    def with_colour(self, low, high) -> TrackerConfig:
        """This config with the bead colour bounds ``low`` and ``high`` (HSV, checked)."""
        # Three of each, or __post_init__ says what is wrong.
        return replace(
            self,
            hsv_low=cast("tuple[int, int, int]", tuple(int(v) for v in low)),
            hsv_high=cast("tuple[int, int, int]", tuple(int(v) for v in high)),
        )


def _check_hsv(name, value):
    if isinstance(value, str):
        raise ConfigError(f"{name} must be a list of three integers [H, S, V], got {_short(value)}")
    try:
        vals = tuple(value)
    except TypeError:
        raise ConfigError(f"{name} must be a list of three integers [H, S, V], got {_short(value)}") from None
    if len(vals) != 3 or not all(isinstance(v, int) and not isinstance(v, bool) for v in vals):
        raise ConfigError(f"{name} must be a list of three integers [H, S, V], got {_short(list(vals))}")
    h, s, v = vals
    if not (0 <= h <= 179 and 0 <= s <= 255 and 0 <= v <= 255):
        raise ConfigError(
            f"{name} = {_short(list(vals))} is out of range: OpenCV HSV has H in 0..179, S and V in 0..255"
        )
    return vals


def _check_camera(cam):
    if not isinstance(cam, dict):
        raise ConfigError("[camera] must be a table with fx, fy, cx, cy")
    check_keys(cam, _CAMERA_KEYS, None, "camera")
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in cam]
    if missing:
        raise ConfigError(f"[camera] needs fx, fy, cx and cy (px); missing {', '.join(missing)}")
    # fx, fy, cx, cy: float; distortion: tuple of floats; image_size: (width, height) ints
    out: dict[str, float | tuple[float, ...] | tuple[int, int]] = {}
    for k in ("fx", "fy", "cx", "cy"):
        v = cam[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"camera.{k} must be a number (px), got {v!r}")
        if k in ("fx", "fy") and not 1.0 <= v <= 1e6:
            raise ConfigError(f"camera.{k} = {v!r} must be a focal length in px in [1, 1e6]")
        out[k] = float(v)
    dist = cam.get("distortion", [])
    if (
        isinstance(dist, (str, bytes))
        or not isinstance(dist, (list, tuple))
        or len(dist) not in (0, 4, 5, 8)
        or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and abs(v) < 1e3
            for v in dist
        )
    ):
        raise ConfigError(
            f"camera.distortion must be 4, 5 or 8 OpenCV coefficients [k1, k2, p1, p2, k3...], got {dist!r}"
        )
    out["distortion"] = tuple(float(v) for v in dist)
    size = cam.get("image_size")
    if size is not None:
        if (
            isinstance(size, (str, bytes))
            or not isinstance(size, (list, tuple))
            or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 100000 for v in size)
        ):
            raise ConfigError(f"camera.image_size must be [width, height] in px, got {size!r}")
        out["image_size"] = (int(size[0]), int(size[1]))
    return out


# The kinds TOML must give; ranges and meanings are TrackerConfig's to check ("object":
# the value is checked there, with a message that says what the setting wants).
_MARKER_KEYS: dict[str, type] = {"hsv_low": object, "hsv_high": object, "auto_colour": bool}
_TRACKER_KEYS: dict[str, type] = {
    "smoothing": object,
    "max_dropped": object,
    "auto_reinit": bool,
    "one_euro_min_cutoff": object,
    "one_euro_beta": object,
    "half_gaussian_sigma": object,
    "min_quality": object,
    "centres": object,
    "rectification": object,
    "refine_model": bool,
    "eyes": bool,
    "pose_texture": bool,
}
assert set(_MARKER_KEYS) | set(_TRACKER_KEYS) | {"camera"} == {f.name for f in fields(TrackerConfig)}


def load_config(path) -> TrackerConfig:
    """Read a TOML config file.

    Raises
    ------
    ConfigError
        Missing or unreadable file, bad TOML, unknown section or key, or a value
        of the wrong type or range; the message names the file and the key.
    """
    p = Path(path)
    text = CONFIG_FILE.read_text(p)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(
            f"{p}: not valid TOML ({_short(str(e))[1:-1]}); see docs/tracker.md for an example"
        ) from None
    except (RecursionError, MemoryError, ValueError):
        raise ConfigError(
            f"{p}: TOML nested too deeply or too large to read; a tracker config "
            "is two flat tables, [markers] and [tracker]"
        ) from None
    kw = {}
    if "tracking" in doc:  # another name for [tracker]
        if "tracker" in doc:
            raise ConfigError(f"{p}: give [tracker] or [tracking], not both (they are the same section)")
        doc["tracker"] = doc.pop("tracking")
    if "camera" in doc:
        try:
            kw["camera"] = _check_camera(doc.pop("camera"))
        except ConfigError as e:
            raise ConfigError(f"{p}: {e}") from None
    for section, schema in (("markers", _MARKER_KEYS), ("tracker", _TRACKER_KEYS)):
        kw.update(check_table(doc.pop(section, {}), schema, str(p), section))
    if doc:
        raise ConfigError(
            f"{p}: unknown section(s) {_short(', '.join(sorted(doc)))[1:-1]}; "
            "expected [markers], [tracker] and [camera]"
        )
    for key in ("one_euro_min_cutoff", "one_euro_beta", "half_gaussian_sigma", "min_quality"):
        if key in kw:
            v = kw[key]
            if (
                not isinstance(v, (int, float))
                or isinstance(v, bool)
                or v < 0
                or (isinstance(v, int) and v > 1e6)
            ):  # float() of a 400-digit int overflows
                raise ConfigError(f"{p}: tracker.{key} must be a number >= 0, got {_short(v)}")
            kw[key] = float(v)  # NaN and infinity: TrackerConfig names the range
    try:
        return TrackerConfig(**kw)
    except ConfigError as e:
        raise ConfigError(f"{p}: {e}") from None


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float):
        return repr(float(v))
    return str(int(v))


def config_to_toml(config: TrackerConfig, bounds=None, note: str = "") -> str:
    """The TOML text of ``config``, which :func:`load_config` reads back to the same config.

    ``bounds`` (a ``segmentation.ColourBounds``, e.g. the colour learned at
    calibration) replaces the config's HSV bounds and turns ``auto_colour`` off,
    so the file starts the next session with the colour this one learned.
    """
    low, high, auto = config.hsv_low, config.hsv_high, config.auto_colour
    if bounds is not None:
        low, high, auto = tuple(bounds.low), tuple(bounds.high), False
    lines = [f"# {line}" for line in note.splitlines()] + [
        "[markers]",
        f"hsv_low = {_toml_value(low)}      # OpenCV HSV: H 0..179, S and V 0..255",
        f"hsv_high = {_toml_value(high)}",
        f"auto_colour = {_toml_value(auto)}",
        "",
        "[tracker]",
    ]
    for f in fields(TrackerConfig):
        if f.name in _TRACKER_KEYS:
            lines.append(f"{f.name} = {_toml_value(getattr(config, f.name))}")
    if config.camera:
        lines += ["", "[camera]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in config.camera.items()]
    return "\n".join(lines) + "\n"


def save_config(path, config: TrackerConfig, bounds=None, note: str = "") -> None:
    """Write :func:`config_to_toml` to ``path`` whole or not at all (an earlier file survives
    a failed write); OSError when it cannot be written."""
    from facecast_common.safe_output import write_atomic

    write_atomic(path, config_to_toml(config, bounds, note))
