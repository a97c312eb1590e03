"""Your own face for the morph, in one step: the calibration frame with the beads painted out.

At calibration the tracker holds a camera frame of the performer's neutral face
with all 14 bead centres known. :func:`face_picture` turns it into a face
texture and its conformation points: each bead is found around its centre (the
pixels of its colour, grown over its rim, shadow and highlight) and painted out
(``cv2.inpaint``, Telea's method, from the skin around it); the frame is turned
upright (the forehead and cheekbone beads level), cropped to a square around
the head with room for the hair, neck and shoulders, and scaled to ``size``.
The bead centres, carried through the same map, are the points: the morph's
features sit exactly on the performer's. :func:`write_face_picture` saves the
PNG and, beside it with the same name and ``.json``, the points file of
docs/client.md, which the client finds on its own (``animation-client
--texture my_face.png``).

Arrays in, arrays out (x right, y down, image pixels); the tracker's preview
(key S) and the documentation's pictures call it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

from protocol.layout import MARKER_NAMES, N_MARKERS

__all__ = ["FacePictureError", "face_picture", "paint_out_beads", "points_path", "write_face_picture"]

POINTS_FORMAT, POINTS_VERSION = "facecast-points", 1  # docs/client.md; animation_client.faces.points


class FacePictureError(ValueError):
    """No face picture can be made (markers missing, a frame too small)."""


def _face_width(markers: np.ndarray) -> float:
    return float(abs(markers[2, 0] - markers[7, 0]))


def bead_mask(image: np.ndarray, markers: np.ndarray, face_width: float | None = None) -> np.ndarray:
    """Pixels of the beads, shape (h, w) uint8 (255 on a bead), from a BGR image and the centres.

    Around each centre, within 7 % of the face width, the pixels whose colour is
    close to the bead's own (its middle's median, in Lab) and joined to the
    middle are the bead; the disk that holds them, grown by two pixels and a
    quarter for the dark rim, the shadow and the highlight, is masked.
    """
    h, w = image.shape[:2]
    fw = face_width if face_width is not None else _face_width(markers)
    lab = cv2.cvtColor(image, cv2.COLOR_BGR2LAB).astype(np.float32)
    mask = np.zeros((h, w), np.uint8)
    reach = max(4, int(0.07 * fw))
    for x, y in np.asarray(markers, float):
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        cx, cy = int(round(x)), int(round(y))
        x0, x1, y0, y1 = (
            max(0, cx - reach),
            min(w, cx + reach + 1),
            max(0, cy - reach),
            min(h, cy + reach + 1),
        )
        if x1 - x0 < 3 or y1 - y0 < 3:
            continue
        win = lab[y0:y1, x0:x1]
        mid = win[max(0, cy - y0 - 1) : cy - y0 + 2, max(0, cx - x0 - 1) : cx - x0 + 2].reshape(-1, 3)
        ref = np.median(mid, axis=0)
        near = (np.linalg.norm(win - ref, axis=2) < 22.0).astype(np.uint8)
        n, labels = cv2.connectedComponents(near)
        own = labels[min(cy - y0, labels.shape[0] - 1), min(cx - x0, labels.shape[1] - 1)]
        ys, xs = np.nonzero(labels == own) if own else (np.array([]), np.array([]))
        r = float(np.sqrt(((xs + x0 - x) ** 2 + (ys + y0 - y) ** 2).max())) if len(xs) else 0.025 * fw
        r = min(r, 0.065 * fw) * 1.25 + 2.0
        cv2.circle(mask, (cx, cy), int(math.ceil(r)), 255, -1, cv2.LINE_8)
    return mask


def paint_out_beads(image: np.ndarray, markers: np.ndarray, face_width: float | None = None) -> np.ndarray:
    """A copy of a BGR image with the beads at ``markers`` (14, 2) painted out from the skin around."""
    mask = bead_mask(image, markers, face_width)
    fw = face_width if face_width is not None else _face_width(markers)
    return cv2.inpaint(image, mask, max(3.0, 0.02 * fw), cv2.INPAINT_TELEA)


def face_picture(image: np.ndarray, markers: np.ndarray, size: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """The morph's own face from a calibration frame: ``(rgb (size, size, 3) uint8, points (14, 2))``.

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8
        The camera frame, BGR.
    markers : ndarray, shape (14, 2)
        The bead centres in it, image pixels (x, y), marker order of docs/design.md.
    size : int
        Side of the square picture.

    Raises
    ------
    FacePictureError
        A marker is missing (NaN) or the face spans no width.
    """
    m = np.asarray(markers, float)
    if m.shape != (N_MARKERS, 2) or not np.isfinite(m).all():
        raise FacePictureError("a face picture needs all 14 bead centres (the calibration frame's)")
    fw = _face_width(m)
    if not fw > 4:
        raise FacePictureError(f"the beads span {fw:.1f} px across the brows: no face to make a picture of")
    clean = paint_out_beads(image, m, fw)
    # Upright: the forehead beads and the cheekbone beads level, on average.
    d = (m[1] - m[0]) + (m[9] - m[8])
    roll = math.atan2(d[1], d[0])
    cx = float(m[[0, 1, 8, 9], 0].mean())
    cy = float(m[[0, 1, 8, 9], 1].mean())
    c, s = math.cos(-roll), math.sin(-roll)
    up = (m - (cx, cy)) @ np.array([[c, s], [-s, c]])  # the points turned upright about the centre
    # A square from a face width above the forehead beads (the hair) down to 1.3 below the
    # bottom lip (the neck and shoulders), as wide, centred on the face.
    top = float(up[[0, 1], 1].mean()) - 1.0 * fw
    bottom = float(up[13, 1]) + 1.3 * fw
    side = bottom - top
    k = size / side
    # output = k (R(-roll) (p - centre) - (-side / 2, top)): one affine map, image to picture
    A = k * np.array([[c, -s], [s, c]])
    t = k * (-(A / k) @ np.array([cx, cy]) + np.array([side / 2, -top]))
    M = np.hstack([A, t[:, None]])
    out = cv2.warpAffine(
        clean,
        M,
        (size, size),
        flags=cv2.INTER_AREA if k < 1 else cv2.INTER_CUBIC,
        borderMode=cv2.BORDER_REPLICATE,
    )
    points = m @ A.T + t
    return cv2.cvtColor(out, cv2.COLOR_BGR2RGB), np.clip(points, 0.0, size)


def points_path(picture: str | Path) -> Path:
    """The points file that goes with a face picture: the same name, ``.json``."""
    p = Path(picture)
    return p.with_suffix(".json")


def points_document(points: np.ndarray, image_size: tuple[int, int]) -> dict:
    """A points file's content (docs/client.md's format)."""
    return {
        "format": POINTS_FORMAT,
        "version": POINTS_VERSION,
        "image_size": [int(image_size[0]), int(image_size[1])],
        "points": [[round(float(x), 2), round(float(y), 2)] for x, y in np.asarray(points, float)],
        "names": list(MARKER_NAMES),
    }


def write_points(path: str | Path, points: np.ndarray, image_size: tuple[int, int]) -> Path:
    """Write a points file atomically (a crash never leaves half a file; a link or a file of
    another user in the way is refused, facecast_common.safe_output: ValueError)."""
    from facecast_common.safe_output import write_atomic

    p = Path(path)
    write_atomic(p, json.dumps(points_document(points, image_size), indent=1) + "\n")
    return p


def write_face_picture(path: str | Path, rgb: np.ndarray, points: np.ndarray) -> tuple[Path, Path]:
    """Save a face picture (PNG) and its points beside it; returns both paths.

    Raises OSError (with its ``strerror``) when they cannot be written, ValueError when
    something of another user's or a link is in the way (facecast_common.safe_output).
    """
    from facecast_common.safe_output import write_atomic

    p = Path(path)
    if p.suffix.lower() != ".png":
        p = p.with_suffix(".png")
    ok, data = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(5, "the picture could not be encoded", str(p))
    write_atomic(p, data.tobytes())
    h, w = rgb.shape[:2]
    return p, write_points(points_path(p), points, (w, h))
