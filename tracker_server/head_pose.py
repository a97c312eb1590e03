"""Head pose relative to calibration from the four reference markers.

Weak perspective: the reference quad is treated as a plane facing the camera
at calibration. The least-squares affine map from the neutral quad (centred) to
the current one is ``scale * (top two rows of a rotation)``; its largest
singular value is the scale (the axis of the face that is not foreshortened),
its rotation part the roll, and the foreshortening of the face's horizontal and
vertical axes gives the magnitude of yaw and pitch. Weak perspective cannot
tell a left turn from a right one; the sign comes from the perspective terms of
the full homography (the side that turned towards the camera looks larger).
"""

from __future__ import annotations

import math


from protocol.frame import HeadPose
from protocol.layout import REFERENCE, REFERENCE_QUAD


def estimate(current, neutral, H_cal_to_cur=None) -> HeadPose:
    """Head pose of ``current`` against ``neutral`` (both (14, 2); reference rows used).

    ``x, y`` are the shift of the reference markers' centre, ``scale`` the ratio
    of the face's (unforeshortened) size to the calibration's. ``H_cal_to_cur``
    (3, 3), the calibration -> current homography, gives the signs of yaw and pitch.
    """
    idx = REFERENCE_QUAD
    c = [(float(neutral[i][0]), float(neutral[i][1])) for i in idx]
    p = [(float(current[i][0]), float(current[i][1])) for i in idx]
    cmx, cmy = sum(v[0] for v in c) / 4, sum(v[1] for v in c) / 4
    pmx, pmy = sum(v[0] for v in p) / 4, sum(v[1] for v in p) / 4
    # least squares 2x2 affine A with P = A C (centred): A = (P C^T)(C C^T)^-1
    sxx = sxy = syy = 0.0
    pxx = pxy = pyx = pyy = 0.0
    for (cx, cy), (px, py) in zip(c, p):
        cx -= cmx; cy -= cmy; px -= pmx; py -= pmy  # noqa: E702
        sxx += cx * cx; sxy += cx * cy; syy += cy * cy  # noqa: E702
        pxx += px * cx; pxy += px * cy; pyx += py * cx; pyy += py * cy  # noqa: E702
    det = sxx * syy - sxy * sxy
    if det <= 1e-12:
        return HeadPose(x=pmx - cmx, y=pmy - cmy)
    i00, i01, i11 = syy / det, -sxy / det, sxx / det
    a00, a01 = pxx * i00 + pxy * i01, pxx * i01 + pxy * i11
    a10, a11 = pyx * i00 + pyy * i01, pyx * i01 + pyy * i11
    roll = math.atan2(a10 - a01, a00 + a11)
    cr, sr = math.cos(roll), math.sin(roll)
    b00 = cr * a00 + sr * a10            # roll removed: R(-roll) @ A
    b11 = -sr * a01 + cr * a11
    # largest singular value of A: the scale of the axis that is not foreshortened
    e = (a00 * a00 + a01 * a01 + a10 * a10 + a11 * a11) / 2
    dd = a00 * a11 - a01 * a10
    s = math.sqrt(e + math.sqrt(max(0.0, e * e - dd * dd)))
    yaw = math.degrees(math.acos(min(1.0, abs(b00) / s)))
    pitch = math.degrees(math.acos(min(1.0, abs(b11) / s)))
    if H_cal_to_cur is not None:
        # perspective terms of the cal -> current map, in the roll-free frame
        G = H_cal_to_cur
        gx0, gy0 = G[2, 0] / G[2, 2], G[2, 1] / G[2, 2]
        gx = cr * gx0 + sr * gy0
        gy = -sr * gx0 + cr * gy0
        yaw = math.copysign(yaw, gx)
        pitch = math.copysign(pitch, gy)
    return HeadPose(yaw=yaw, pitch=pitch, roll=math.degrees(roll), x=pmx - cmx, y=pmy - cmy, scale=s)


# ----------------------------------------------------------------------------------
# 6-DoF pose from the head model (tracker_server.head_model)
# ----------------------------------------------------------------------------------

import cv2  # noqa: E402
import numpy as np  # noqa: E402

_REF = np.array(REFERENCE_QUAD)[[0, 1, 3, 2]]  # layout order m0 m1 m8 m9


def rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Rotation (3, 3) of the head since calibration, in the head frame (x image right, y
    down, z away from the camera; right-handed), angles in degrees:
    ``R = Rz(roll) @ Rx(pitch) @ Ry(-yaw)``.

    Positive yaw turns the nose towards the image right, positive pitch tilts the
    nose (chin) down, positive roll turns the face clockwise in the image.
    """
    y, p, r = (math.radians(v) for v in (yaw, pitch, roll))
    cy, sy = math.cos(y), math.sin(y)
    cp, sp = math.cos(p), math.sin(p)
    cr, sr = math.cos(r), math.sin(r)
    ry = np.array([[cy, 0, -sy], [0, 1, 0], [sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return rz @ rx @ ry


def angles(R) -> tuple[float, float, float]:
    """``(yaw, pitch, roll)`` degrees of a rotation made by :func:`rotation`."""
    pitch = math.asin(max(-1.0, min(1.0, float(R[2, 1]))))
    yaw = math.atan2(float(R[2, 0]), float(R[2, 2]))
    roll = math.atan2(-float(R[0, 1]), float(R[1, 1]))
    return math.degrees(yaw), math.degrees(pitch), math.degrees(roll)


class ModelPose:
    """Head pose since calibration from the reference beads and a head model.

    The pose is ``X_now = R (X - C) + C + t`` for a model point ``X`` (head
    frame), ``C`` the face centre. Each frame starts from the previous pose moved
    by its last change (constant velocity) and takes a few damped Gauss-Newton
    steps on the reprojection error of the measured reference beads (Jacobians
    from ``cv2.projectPoints``); a weak prior towards that start keeps the
    solution unique when only three beads are measured.

    Parameters
    ----------
    model : HeadModel
    """

    def __init__(self, model):
        self.set_model(model)
        self.reset()

    def set_model(self, model):
        """Use ``model`` from now on (a refined one), keeping the current motion."""
        t = None
        if getattr(self, "model", None) is not None:
            # the same motion; a new focal length scales the scene, and its motion with it
            t = (self.tvec - self.C) * (model.centre[2] / self.C[2])
        self.model = model
        self.K = model.camera.K
        self.C = model.centre
        self.obj = model.points[list(REFERENCE)] - self.C
        self._cal = model.camera.project(model.points[list(REFERENCE)]).mean(axis=0)
        if t is not None:
            self.tvec = self.C + t
            self.prev = None

    def reset(self):
        """Back to the calibration pose (identity)."""
        self.rvec = np.zeros(3)
        self.tvec = self.C.copy()
        self.prev = None
        self.fresh = False

    def estimate(self, ref_px, measured=None, iterations=3, commit=True):
        """Pose from the reference beads' image positions.

        Parameters
        ----------
        ref_px : ndarray, shape (4, 2)
            m0, m1, m8, m9 (undistorted) image positions.
        measured : ndarray of bool, shape (4,), optional
            False for a predicted bead (not used); at least three must be measured.
        commit : bool
            Keep the result as the current pose (False: only look).

        Returns
        -------
        R : ndarray (3, 3)
        t : ndarray (3,)
            Motion of the face centre since calibration, mm.
        rms : float
            Reprojection RMS of the measured beads, px.
        """
        m = np.ones(4, bool) if measured is None else np.asarray(measured, bool)
        if m.sum() < 3:
            raise ValueError("head pose needs at least three measured reference beads")
        if self.prev is None and self.fresh and m.all():
            # no recent pose (start, after a loss): a global solution to start from
            ok, rv, tv = cv2.solvePnP(self.obj, np.asarray(ref_px, float).reshape(-1, 1, 2),
                                      self.K, None, flags=cv2.SOLVEPNP_SQPNP)
            if ok:
                self.rvec, self.tvec = rv.ravel(), tv.ravel()
        if self.prev is not None:
            r0 = self.rvec + (self.rvec - self.prev[0])
            t0 = self.tvec + (self.tvec - self.prev[1])
        else:
            r0, t0 = self.rvec.copy(), self.tvec.copy()
        obj = self.obj[m]
        obs = np.asarray(ref_px, float)[m].reshape(-1)
        x = np.concatenate([r0, t0])
        start = x.copy()
        # prior towards the constant-velocity start, as squared px per unit: 3 degrees or
        # 5 mm cost a pixel with three beads (6 equations for 6 unknowns: the prior picks the
        # solution near the last one); with four only a trace of it, as damping
        W2 = np.array([400.0, 400.0, 400.0, 0.04, 0.04, 0.04]) * (1e-3 if m.all() else 1.0)
        for _ in range(iterations):
            img, J = cv2.projectPoints(obj, x[:3], x[3:], self.K, None)
            r = img.reshape(-1) - obs
            J = J[:, :6]
            A = J.T @ J
            A[np.diag_indices(6)] += W2
            g = J.T @ r + W2 * (x - start)
            dx = np.linalg.solve(A, -g)
            x = x + dx
            if np.abs(dx[:3]).max() < 1e-6:
                break
        img, _ = cv2.projectPoints(obj, x[:3], x[3:], self.K, None)
        rms = float(np.sqrt(np.mean((img.reshape(-1) - obs) ** 2)))
        R, _ = cv2.Rodrigues(x[:3])
        if commit:
            self.prev = (self.rvec, self.tvec)
            self.rvec, self.tvec = x[:3], x[3:]
            self.fresh = False
        return R, x[3:] - self.C, rms

    def lost(self):
        """A frame without a pose: no velocity across the gap."""
        self.prev = None

    def lost_track(self):
        """Tracking was lost: the next pose is solved afresh."""
        self.prev = None
        self.fresh = True

    def predict(self, R, t, which):
        """Image positions (k, 2) of model beads ``which`` under the pose (R, t)."""
        X = (self.model.points[which] - self.C) @ R.T + self.C + t
        return self.model.camera.project(X)

    def head_pose(self, R, t, ref_px=None, measured=None) -> HeadPose:
        """The :class:`protocol.HeadPose` of a pose: angles as :func:`angles`, ``x, y`` the
        image shift (px) of the reference beads' centroid (the measured beads ``ref_px``
        (4, 2), undistorted, where ``measured``; the model's prediction for the others),
        ``scale`` the calibration depth of the face centre over its current depth."""
        yaw, pitch, roll = angles(R)
        pts = self.predict(R, t, list(REFERENCE))
        if ref_px is not None:
            m = np.ones(4, bool) if measured is None else np.asarray(measured, bool)
            pts = np.where(m[:, None], ref_px, pts)
        now = pts.mean(axis=0)
        cal = self._cal
        scale = self.C[2] / (self.C[2] + t[2])
        return HeadPose(yaw, pitch, roll, float(now[0] - cal[0]), float(now[1] - cal[1]), float(scale))


class PoseSmoother:
    """Causal smoothing of the head pose without lag on steady motion.

    An alpha-beta (constant-velocity) filter per component: it follows a
    steadily turning head with no delay and only smooths the frame-to-frame
    trembling; ``alpha`` near 1 smooths little. A reset starts afresh.
    """

    def __init__(self, alpha=0.6, beta=0.2):
        self.alpha, self.beta = alpha, beta
        self.reset()

    def reset(self):
        self.x = None
        self.v = None

    def __call__(self, pose: HeadPose) -> HeadPose:
        z = np.array([pose.yaw, pose.pitch, pose.roll, pose.x, pose.y, pose.scale])
        if self.x is None:
            self.x, self.v = z, np.zeros(6)
            return pose
        pred = self.x + self.v
        r = z - pred
        self.x = pred + self.alpha * r
        self.v = self.v + self.beta * r
        return HeadPose(*map(float, self.x))
