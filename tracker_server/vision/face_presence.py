"""Is there a face under the beads? A plausibility gate for calibration.

Fourteen bead-coloured blobs in a face's arrangement on a poster, a cartoon or
the sky are not a performer. Before a labelling is accepted, the skin between
the beads is looked at: the forehead, the glabella, both cheeks below the
cheekbones and the bridge of the nose. A face passes when most of these
patches are skin-like (human skin of every tone has a red-orange hue and a
moderate saturation under ordinary light). Under strongly coloured light skin
may fail that test, so a frontal face found by OpenCV's Haar cascade around the
beads also passes; the cascade alone would not do, as it misses faces rolled or
turned by more than about 15 degrees.
"""

from __future__ import annotations

import cv2
import numpy as np

# OpenCV HSV (H 0..179): skin hues wrap through red.
SKIN_HUE = (158, 30)  # H >= 158 or H <= 30
SKIN_S = (18, 215)
SKIN_V_MIN = 40
MIN_SKIN_PATCHES = 3  # of 5


def patch_centres(markers) -> np.ndarray:
    """Skin sample points (5, 2) between the labelled markers (14, 2), image ``(x, y)``."""
    m = np.asarray(markers, float)
    brows = 0.5 * (m[4] + m[5])
    cheeks = 0.5 * (m[8] + m[9])
    return np.array(
        [
            0.5 * (m[0] + m[1]) * 0.6 + brows * 0.4,  # forehead
            0.5 * (0.5 * (m[0] + m[1]) + brows) * 0.3 + brows * 0.7,  # glabella
            0.5 * (m[8] + m[10]),  # left cheek
            0.5 * (m[9] + m[11]),  # right cheek
            0.5 * (brows + cheeks),  # bridge of the nose
        ]
    )


def skin_patches(image, markers) -> np.ndarray:
    """Which of the :func:`patch_centres` patches are skin-like, (5,) bool.

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8 BGR
    markers : ndarray, shape (14, 2)
    """
    m = np.asarray(markers, float)
    h, w = image.shape[:2]
    r = int(max(1, round(0.03 * abs(m[7, 0] - m[2, 0]))))
    out = np.zeros(5, bool)
    for k, (x, y) in enumerate(patch_centres(m)):
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        x0, x1 = int(max(0, x - r)), int(min(w, x + r + 1))
        y0, y1 = int(max(0, y - r)), int(min(h, y + r + 1))
        if x1 <= x0 or y1 <= y0:
            continue
        hsv = cv2.cvtColor(np.ascontiguousarray(image[y0:y1, x0:x1]), cv2.COLOR_BGR2HSV).reshape(-1, 3)
        hh, ss, vv = (np.median(hsv[:, i]) for i in range(3))
        hue_ok = hh >= SKIN_HUE[0] or hh <= SKIN_HUE[1]
        out[k] = bool(hue_ok and SKIN_S[0] <= ss <= SKIN_S[1] and vv >= SKIN_V_MIN)
    return out


def haar_face_near(image, markers) -> bool:
    """True if OpenCV's frontal-face cascade finds a face overlapping the beads' box."""
    cascade = face_cascade()
    if cascade is None:
        return False
    m = np.asarray(markers, float)
    h, w = image.shape[:2]
    x0, y0 = m.min(0)
    x1, y1 = m.max(0)
    fw = x1 - x0
    # a region around the beads, 2x their box, scaled to about 160 px wide
    rx0, ry0 = int(max(0, x0 - 0.5 * fw)), int(max(0, y0 - 0.6 * fw))
    rx1, ry1 = int(min(w, x1 + 0.5 * fw)), int(min(h, y1 + 0.6 * fw))
    roi = image[ry0:ry1, rx0:rx1]
    if roi.size == 0:
        return False
    k = max(1.0, roi.shape[1] / 160.0)
    small = cv2.resize(roi, (max(1, int(roi.shape[1] / k)), max(1, int(roi.shape[0] / k))))
    gray = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
    faces = cascade.detectMultiScale(gray, 1.1, 3, minSize=(max(12, int(0.5 * fw / k)),) * 2)
    return len(faces) > 0


def face_present(image, markers) -> tuple[bool, str]:
    """Whether a face lies under the labelled markers, and if not, why."""
    skin = skin_patches(image, markers)
    if skin.sum() >= MIN_SKIN_PATCHES:
        return True, ""
    if haar_face_near(image, markers):
        return True, ""
    return False, (
        f"the beads are not on a face (skin under {int(skin.sum())} of {len(skin)} "
        "sample points and no face found); face the camera"
    )


_CASCADE = None


def face_cascade():
    """OpenCV's frontal-face Haar cascade, loaded once; None where the wheel lacks it."""
    global _CASCADE
    if _CASCADE is None:
        # cv2.data is set up by the opencv wheel's own __init__ and missing from its type stubs
        path = cv2.data.haarcascades + "haarcascade_frontalface_default.xml"  # type: ignore[attr-defined]
        c = cv2.CascadeClassifier(path)
        _CASCADE = c if not c.empty() else False
    return _CASCADE or None


def find_face(image) -> tuple[int, int, int, int] | None:
    """Largest frontal face (x0, y0, x1, y1), or None (detected on a <= 320 px wide copy)."""
    cascade = face_cascade()
    if cascade is None:
        return None
    h, w = image.shape[:2]
    k = max(1, int(np.ceil(w / 320)))
    gray = cv2.cvtColor(image[::k, ::k], cv2.COLOR_BGR2GRAY)
    faces = cascade.detectMultiScale(gray, 1.15, 4, minSize=(24, 24))
    if len(faces) == 0:
        return None
    x, y, fw, fh = max(faces, key=lambda f: f[2] * f[3])
    return int(x * k), int(y * k), int((x + fw) * k), int((y + fh) * k)
