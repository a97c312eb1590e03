"""Rectification: the homography that maps the current reference quad onto the calibration quad.

The four reference beads (forehead and cheekbones) hardly move with expression,
so the homography between their current and neutral positions removes the rigid
head motion from every other marker. A quad that is folded, collapsed or far
too small or large would give a garbage homography: it is reported as
:class:`DegenerateQuad` and the frame is dropped instead.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from protocol.layout import N_MARKERS, REFERENCE_QUAD
from tracker_server.vision import kernels


class DegenerateQuad(ValueError):
    """The reference quad cannot define a homography; the message says why."""


_NEXT = [1, 2, 3, 0]
_QUAD = np.array(REFERENCE_QUAD)


def quad_area(q) -> float:
    """Signed area of a quad (4, 2) (shoelace formula)."""
    n = q[_NEXT]
    return 0.5 * float((q[:, 0] * n[:, 1] - q[:, 1] * n[:, 0]).sum())


def check_quad(quad, reference) -> None:
    """Raise DegenerateQuad unless ``quad`` is a convex quad wound like ``reference``.

    Parameters
    ----------
    quad, reference : ndarray, shape (4, 2)
        Corners in REFERENCE_QUAD order.
    """
    q = np.asarray(quad, float).tolist()  # four points: plain floats are quickest
    if not all(math.isfinite(v) for p in q for v in p):
        raise DegenerateQuad("reference quad has unknown corners")
    r = np.asarray(reference, float).tolist()
    ref_area = 0.5 * sum(r[i][0] * r[(i + 1) % 4][1] - r[i][1] * r[(i + 1) % 4][0] for i in range(4))
    e = [(q[(i + 1) % 4][0] - q[i][0], q[(i + 1) % 4][1] - q[i][1]) for i in range(4)]
    area = 0.5 * sum(q[i][0] * q[(i + 1) % 4][1] - q[i][1] * q[(i + 1) % 4][0] for i in range(4))
    turns = [e[i][0] * e[(i + 1) % 4][1] - e[i][1] * e[(i + 1) % 4][0] for i in range(4)]
    sign = 1.0 if ref_area > 0 else -1.0
    if area * sign <= 0 or any(t * sign <= 0 for t in turns):
        raise DegenerateQuad("reference quad is folded or concave (markers crossed over)")
    ratio = abs(area) / abs(ref_area)
    if not 0.1 <= ratio <= 10.0:
        raise DegenerateQuad(f"reference quad area is {ratio:.2f} times the calibration's")
    sides = [dx * dx + dy * dy for dx, dy in e]
    if min(sides) < 0.0064 * max(sides):
        raise DegenerateQuad("reference quad has collapsed sides")


def homography(current, neutral, check=True) -> np.ndarray:
    """Homography (3, 3) mapping current reference positions onto their neutral ones.

    Parameters
    ----------
    current, neutral : ndarray, shape (14, 2)
        Full-layout positions; only the reference rows are used.
    check : bool
        Check the quad (:func:`check_quad`); False only for a quad already checked
        and since moved by a fraction of a pixel.

    Raises
    ------
    DegenerateQuad
    """
    src = np.asarray(current, float)[_QUAD]
    dst = np.asarray(neutral, float)[_QUAD]
    if check:
        check_quad(src, dst)
    H = cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32))
    if not math.isfinite(H.sum()):
        raise DegenerateQuad("reference quad gives a singular homography")
    return H


def invert(H) -> np.ndarray:
    """Inverse of a homography (3, 3) (the calibration -> current map)."""
    ok, inv = cv2.invert(H)
    return inv


def apply(H, points) -> np.ndarray:
    """Map points (n, 2) through the homography H (3, 3); NaN rows stay NaN."""
    h = np.asarray(points, float) @ H[:, :2].T + H[:, 2]
    return h[:, :2] / h[:, 2:]


def model_rectify(model, R, t, points, compiled: bool | None = None) -> np.ndarray:
    """Rectification in 3-D: where each bead would be seen from the calibration view.

    The ray through the bead's (undistorted) image position is cut with the plane
    the bead slides in (through its model point, perpendicular to its skin
    normal, both moved by the head pose), and the cut is moved back by the
    inverse pose and projected with the calibration camera. A frontal, unmoved
    head maps every point onto itself.

    Parameters
    ----------
    model : tracker_server.vision.head_model.HeadModel
    R : ndarray, shape (3, 3)
    t : ndarray, shape (3,)
        Pose since calibration: ``X_now = R (X - C) + C + t``, ``C = model.centre``.
    points : ndarray, shape (n, 2) with n = 14
        Image positions (x, y) px, layout order; NaN rows stay NaN.
    compiled : bool, optional
        One compiled call (:func:`kernels.model_rectify`) for a camera without
        distortion; None: whenever numba is there.

    Returns
    -------
    ndarray, shape (14, 2)
    """
    cam = model.camera
    C = model.centre
    if compiled is None:
        compiled = kernels.AVAILABLE
    if not cam.distortion and compiled:  # the usual camera: one compiled call
        fc = np.array((cam.fx, cam.fy, cam.cx, cam.cy))
        return kernels.model_rectify(
            model.turned, np.asarray(C, np.float64), np.ascontiguousarray(R, np.float64),
            np.asarray(t, np.float64), np.ascontiguousarray(points, np.float64), fc,
        )  # fmt: skip
    Ct = C + t
    p = cam.undistort(points) if cam.distortion else points
    f = np.array((cam.fx, cam.fy))
    c = np.array((cam.cx, cam.cy))
    # rays (x, y, 1) through the image points
    ray = np.ones((len(p), 3))
    ray[:, :2] = (p - c) / f
    Xn = model.turned @ R.T  # beads (about C) and normals, turned
    n = Xn[N_MARKERS:]
    X = Xn[:N_MARKERS] + Ct
    with np.errstate(invalid="ignore", divide="ignore"):
        lam = (n * X).sum(axis=1) / (n * ray).sum(axis=1)
    back = (ray * lam[:, None] - Ct) @ R + C
    if cam.distortion:
        return _project(cam, back)
    return f * back[:, :2] * (1.0 / back[:, 2:]) + c


def _project(cam, X):
    """Image points (n, 2) of camera-frame points X (n, 3), through the camera's distortion."""
    if not cam.distortion:
        return cam.project(X)
    ok = np.isfinite(X).all(axis=1)
    out = np.full((len(X), 2), np.nan)
    if ok.any():
        img, _ = cv2.projectPoints(X[ok], np.zeros(3), np.zeros(3), cam.K, np.array(cam.distortion))
        out[ok] = img.reshape(-1, 2)
    return out
