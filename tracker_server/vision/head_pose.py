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

import cv2
import numpy as np

from protocol.frame import HeadPose
from protocol.layout import REFERENCE, REFERENCE_QUAD
from tracker_server.vision import kernels
from tracker_server.vision.head_model import HeadModel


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
        cx -= cmx
        cy -= cmy
        px -= pmx
        py -= pmy  # noqa: E702
        sxx += cx * cx
        sxy += cx * cy
        syy += cy * cy  # noqa: E702
        pxx += px * cx
        pxy += px * cy
        pyx += py * cx
        pyy += py * cy  # noqa: E702
    det = sxx * syy - sxy * sxy
    if det <= 1e-12:
        return HeadPose(x=pmx - cmx, y=pmy - cmy)
    i00, i01, i11 = syy / det, -sxy / det, sxx / det
    a00, a01 = pxx * i00 + pxy * i01, pxx * i01 + pxy * i11
    a10, a11 = pyx * i00 + pyy * i01, pyx * i01 + pyy * i11
    roll = math.atan2(a10 - a01, a00 + a11)
    cr, sr = math.cos(roll), math.sin(roll)
    b00 = cr * a00 + sr * a10  # roll removed: R(-roll) @ A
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
# 6-DoF pose from the head model (tracker_server.vision.head_model)
# ----------------------------------------------------------------------------------

_W2_ALL = np.array([400.0, 400.0, 400.0, 0.04, 0.04, 0.04]) * 1e-3
_W2_THREE = np.array([400.0, 400.0, 400.0, 0.04, 0.04, 0.04])
_W2D_ALL = np.diag(_W2_ALL)
_W2D_THREE = np.diag(_W2_THREE)
BROWS = (2, 3, 4, 5, 6, 7)
# Each bead's image x and y count in the pose by 1 / their standard deviation (px). A bead
# centre is measured to a fraction of a pixel (SIGMA_BEAD, with room for the colour
# refinement's bias), but the skin under it moves with the expression (ModelPose.weights):
# the cheek raiser lifts the cheekbone beads by about a sixth of what the mouth corners move
# in a smile; frontalis lifts the forehead beads by about a third of what the brows move (its
# skin is tied down nearer the hairline); the inner brows move sideways in a frown. The brows
# count only sideways: they rise and fall with every expression, but sit 14-25 mm deeper at
# their outer ends than at the inner (head_model.AVERAGE_FACE), the strongest yaw cue the
# beads have.
SIGMA_BEAD = 0.5
_BROW_ROWS = list(BROWS)
_MOUTH_ROWS = [10, 11]
K_FOREHEAD = 0.33
K_CHEEK = 0.17
K_BROW_SIDE = 0.15
# The beads the refinement learns depths for, with their weights in a neutral key frame (it
# takes no key frame that holds an expression): the pose's points, so the depths it learns
# are the ones the pose needs.
POSE_POINTS = tuple(REFERENCE) + BROWS
POSE_WEIGHTS = np.array([[1 / SIGMA_BEAD, 1 / SIGMA_BEAD]] * 4 + [[1 / SIGMA_BEAD, 0.0]] * 6)
# The nose's anchors (rigid_texture): a patch of shading tells height far better than it
# tells side (a turn moves the light across the nose), so sideways they count for little;
# up and down about as a bead a third as precise.
TEXTURE_WEIGHTS = (0.2, 0.67)
# An anchor beside the eyes (rigid_texture.NEAR_EYES: the bridge, whose patch holds the inner
# eye corners) counts by 1 / (1 + (m / EYES_MOVED)^2), m how far the eyes have moved from
# their look at calibration (ModelPose.eyes_moved: the iris in half eye widths, or the lids'
# closing in openness): the lids' inner ends move with every glance and blink, and a glance
# of a tenth of the eye's half width (about a millimetre of iris) already moves them.
EYES_MOVED = 0.1
HUBER_PX = 1.5  # px: beyond it a residual counts linearly (a texture point that slipped)
_CONSTS = np.array([SIGMA_BEAD, K_FOREHEAD, K_CHEEK, K_BROW_SIDE, *TEXTURE_WEIGHTS, HUBER_PX])
_ALL4 = np.ones(4, np.bool_)
_NO_BROWS = (np.zeros((6, 2)), np.zeros(6, np.bool_))
_NO_TEXTURE = (np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, np.bool_), np.zeros(0))
_NO_EXPRESSION = np.zeros((0, 2))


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
    by its last change (averaged with the one before) and takes Gauss-Newton steps
    (analytic Jacobians; a turn is an increment about the face centre) on the
    reprojection error of the measured reference beads: one per frame while
    four beads are tracked (each frame goes on from the last, so the pose
    converges over frames as it moves), up to three otherwise. A weak prior
    towards the start keeps the solution unique when only three beads are
    measured.

    Parameters
    ----------
    model : HeadModel
    """

    extrapolate = True  # start from the last pose moved by its last change
    compiled = kernels.AVAILABLE  # each frame's solve in one compiled call (kernels.pose_frame)
    steps = 0  # Gauss-Newton steps taken so far (for the figures)
    R: np.ndarray  # (3, 3) the current rotation
    tvec: np.ndarray  # (3,) where the face centre is now, camera frame, mm
    C: np.ndarray  # (3,) the face centre at calibration, mm

    def __init__(self, model: HeadModel):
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
        cam = model.camera
        self._fc = (cam.fx, cam.fy, cam.cx, cam.cy)
        self._fca = np.array(self._fc, np.float64)
        self.C = model.centre
        self.obj = model.points[list(REFERENCE)] - self.C
        self.brows = model.points[list(BROWS)] - self.C
        self._beads = np.ascontiguousarray(np.concatenate([self.obj, self.brows]))
        self._cal = tuple(model.camera.project(model.points[list(REFERENCE)]).mean(axis=0).tolist())
        self._cz = float(self.C[2])
        if t is not None:
            self.tvec = self.C + t
            self.prev = None
            self._vel = None

    expression_px: np.ndarray | None = None  # (14, 2) each bead's last rectified offset, px
    eyes_moved = 0.0  # how far the eyes last looked and opened unlike at calibration (EYES_MOVED)

    def texture_gains(self, near_eyes, n: int) -> np.ndarray:
        """Each of ``n`` anchors' weight factor this frame (n,): 1, or for those ``near_eyes``
        (n,) bool, 1 / (1 + (:attr:`eyes_moved` / :data:`EYES_MOVED`)^2)."""
        g = np.ones(n)
        if near_eyes is not None and self.eyes_moved > 0.0:
            g[np.asarray(near_eyes, bool)] = 1.0 / (1.0 + (self.eyes_moved / EYES_MOVED) ** 2)
        return g

    def weights(self) -> tuple[np.ndarray, np.ndarray]:
        """How much the reference beads' (4, 2) and the brows' (6, 2) image x and y count
        in this frame's pose, as 1 / standard deviation (px^-1).

        A bead is measured to a fraction of a pixel, but the skin under it moves with the
        expression: the cheekbones rise with a smile by about a sixth of what the mouth
        corners move, the forehead with a brow raise by about a third of what the brows
        move, and the inner brows move sideways in a frown. So each standard deviation is
        the measurement's plus that share of how far the expression that drives it is from
        neutral (the last frame's rectified offsets, :attr:`expression_px`).
        """
        e = self.expression_px
        s0 = SIGMA_BEAD
        brow = mouth = 0.0
        if e is not None:
            b = np.abs(e[_BROW_ROWS, 1])
            b = b[np.isfinite(b)]
            c = np.hypot(e[_MOUTH_ROWS, 0], e[_MOUTH_ROWS, 1])
            c = c[np.isfinite(c)]
            brow = float(b.mean()) if len(b) else 0.0
            mouth = float(c.mean()) if len(c) else 0.0
        fore = s0 + K_FOREHEAD * brow
        cheek = s0 + K_CHEEK * mouth
        side = s0 + K_BROW_SIDE * brow
        rw = np.array([[1 / s0, 1 / fore], [1 / s0, 1 / fore], [1 / s0, 1 / cheek], [1 / s0, 1 / cheek]])
        bw = np.tile([1 / side, 0.0], (len(BROWS), 1))
        return rw, bw

    def reset(self):
        """Back to the calibration pose (identity)."""
        self.R = np.eye(3)
        self.tvec = self.C.copy()
        self.prev = None
        self._vel = None
        self.fresh = False

    def estimate(self, ref_px, measured=None, iterations=None, commit=True, texture=None, brows=None):
        """Pose from the reference beads' image positions.

        Parameters
        ----------
        ref_px : ndarray, shape (4, 2)
            m0, m1, m8, m9 (undistorted) image positions.
        measured : ndarray of bool, shape (4,), optional
            False for a predicted bead (not used); at least three must be measured.
        iterations : int, optional
            Gauss-Newton steps at most; default one while four beads are tracked from
            frame to frame (the start is within a fraction of a degree and the next frame
            goes on from here), three otherwise.
        commit : bool
            Keep the result as the current pose (False: only look).
        texture : tuple, optional
            ``(points (n, 3) head frame mm, image (n, 2) px undistorted[, found (n,) bool[,
            near_eyes (n,) bool]])`` of the nose's anchors
            (:mod:`tracker_server.vision.rigid_texture`) in this frame (those found, or all
            found), counted by :data:`TEXTURE_WEIGHTS`, those ``near_eyes`` less while the
            eyes have moved (:meth:`texture_gains`).
        brows : tuple, optional
            ``(image (6, 2) px undistorted, measured (6,) bool)`` of the brow beads m2-m7,
            whose sideways positions count too (:meth:`weights`); a row that is not finite
            is not used either.

        Returns
        -------
        R : ndarray (3, 3)
        t : ndarray (3,)
            Motion of the face centre since calibration, mm.
        rms : float
            Reprojection RMS of the points, each in units of its own standard deviation
            times a bead's (:data:`SIGMA_BEAD`), px.
        """
        if measured is None or measured.all():
            m, every = None, True
            obs = np.asarray(ref_px, float)
            obj = self.obj
        else:
            m = np.asarray(measured, bool)
            if m.sum() < 3:
                raise ValueError("head pose needs at least three measured reference beads")
            every = False
            obs = np.asarray(ref_px, float)[m]
            obj = self.obj[m]
        if self.prev is None and self.fresh and every:
            # no recent pose (start, after a loss): a global solution to start from
            ok, rv, tv = cv2.solvePnP(self.obj, obs.reshape(-1, 1, 2), self.K, None, flags=cv2.SOLVEPNP_SQPNP)
            if ok:
                self.R, self.tvec = cv2.Rodrigues(rv)[0], tv.ravel()
        if iterations is None:
            iterations = 1 if every and self.prev is not None else 3
        if self.prev is not None and self.extrapolate:
            # the last change, averaged with the one before: with a face model that is not
            # quite the performer's, Gauss-Newton overshoots along the face's flat direction
            # (a nod against a vertical shift) and a plain last-change extrapolation would
            # swing ever wider
            w, v = self.prev  # the last frame's change
            if self._vel is not None:
                w, v = 0.5 * (w + self._vel[0]), 0.5 * (v + self._vel[1])
            vel = (w, v)
            R = cv2.Rodrigues(w)[0] @ self.R
            T = self.tvec + v
        else:
            R, T = self.R, self.tvec
            vel = None
        if self.compiled:
            # the same arithmetic in one compiled call (kernels.pose_frame)
            if texture is None:
                tp, tq, tok, tg = _NO_TEXTURE
            else:
                tp, tq = texture[0], texture[1]
                tok = texture[2] if len(texture) > 2 else np.ones(len(tp), np.bool_)
                tg = self.texture_gains(texture[3] if len(texture) > 3 else None, len(tp))
            if brows is None:
                bq, bok = _NO_BROWS
            else:
                bq, bok = brows
            e = self.expression_px
            R, T, acc, k, wsum, count = kernels.pose_frame(
                R,
                T,
                self._beads,
                np.asarray(ref_px, np.float64),
                _ALL4 if m is None else m,
                np.asarray(bq, np.float64),
                np.asarray(bok, np.bool_),
                np.asarray(tp, np.float64),
                np.asarray(tq, np.float64),
                np.asarray(tok, np.bool_),
                tg,
                self.C,
                _NO_EXPRESSION if e is None else e,
                _CONSTS,
                self._fca,
                _W2_ALL if every else _W2_THREE,
                iterations,
            )
            self.steps += k
            rms = SIGMA_BEAD * math.sqrt(wsum / max(1, count))
            if commit:
                self.prev = (acc[:3], acc[3:]) if vel is None else (vel[0] + acc[:3], vel[1] + acc[3:])
                self.R, self.tvec = R, T
                self._vel = vel
                self.fresh = False
            return R, T - self.C, rms
        # every bead by how rigid it is this frame (weights): the reference beads, the brows'
        # sideways positions, the nose's anchors
        rw, bw = self.weights()
        wu = rw[:, 0] if every else rw[m, 0]
        wv = rw[:, 1] if every else rw[m, 1]
        if brows is not None:
            bq, bok = brows
            bok = np.asarray(bok, bool) & np.isfinite(bq).all(axis=1)
            if bok.any():
                obj = np.concatenate([obj, self.brows[bok]])
                obs = np.concatenate([obs, np.asarray(bq, float)[bok]])
                wu = np.concatenate([wu, bw[bok, 0]])
                wv = np.concatenate([wv, bw[bok, 1]])
        if texture is not None:
            tp, tq = np.asarray(texture[0], float), np.asarray(texture[1], float)
            tg = self.texture_gains(texture[3] if len(texture) > 3 else None, len(tp))
            if len(texture) > 2:
                tok = np.asarray(texture[2], bool)
                tp, tq, tg = tp[tok], tq[tok], tg[tok]
            obj = np.concatenate([obj, tp - self.C])
            obs = np.concatenate([obs, tq])
            wu = np.concatenate([wu, TEXTURE_WEIGHTS[0] * tg])
            wv = np.concatenate([wv, TEXTURE_WEIGHTS[1] * tg])
        weights = np.concatenate([wu, wv]) ** 2
        fx, fy, cx, cy = self._fc
        n = len(obj)
        J = np.zeros((2 * n, 6))  # (columns 4 of the u rows, 3 of the v rows: 0)
        ox, oy = obs[:, 0] - cx, obs[:, 1] - cy
        acc = np.zeros(6)
        # prior towards the constant-velocity start, as squared px per unit: 3 degrees or
        # 5 mm cost a pixel with three beads (6 equations for 6 unknowns: the prior picks the
        # solution near the last one); with four only a trace of it, as damping
        W2 = _W2_ALL if every else _W2_THREE
        W2d = _W2D_ALL if every else _W2D_THREE
        for _ in range(iterations):
            P = obj @ R.T  # turned about the face centre
            Y = P + T
            iz = 1.0 / Y[:, 2]
            a = fx * iz
            b = -a * Y[:, 0] * iz
            c = fy * iz
            d = -c * Y[:, 1] * iz
            r = np.concatenate((a * Y[:, 0] - ox, c * Y[:, 1] - oy))
            # Huber on the texture and beads alike (a texture point that slipped)
            ar = np.abs(r)
            wr = weights * np.where(ar <= HUBER_PX, 1.0, HUBER_PX / np.maximum(ar, 1e-12))
            px, py, pz = P[:, 0], P[:, 1], P[:, 2]
            # d(u, v) / d(turn, shift): a turn dw moves P by dw x P
            J[:n, 0] = b * py
            J[:n, 1] = a * pz - b * px
            J[:n, 2] = -a * py
            J[:n, 3] = a
            J[:n, 5] = b
            J[n:, 0] = -c * pz + d * py
            J[n:, 1] = -d * px
            J[n:, 2] = c * px
            J[n:, 4] = c
            J[n:, 5] = d
            Jw = J.T * wr
            A = Jw @ J + W2d
            ok, dx = cv2.solve(A, -(Jw @ r + W2 * acc)[:, None], flags=cv2.DECOMP_CHOLESKY)
            dx = dx.ravel()
            acc += dx
            R = cv2.Rodrigues(dx[:3])[0] @ R
            T = T + dx[3:]
            self.steps += 1
            if abs(dx[0]) + abs(dx[1]) + abs(dx[2]) < 1e-5 and abs(dx[3]) + abs(dx[4]) + abs(dx[5]) < 1e-3:
                break
        # at the solution (not at the last step's start: a quick turn starts far from it,
        # and one step a frame closes most of that): each residual in units of its own
        # standard deviation, times the beads' measurement one (px)
        Y = obj @ R.T + T
        r = np.concatenate((fx * Y[:, 0] / Y[:, 2] - ox, fy * Y[:, 1] / Y[:, 2] - oy))
        rms = SIGMA_BEAD * math.sqrt(float(weights @ (r * r)) / max(1, int((weights > 0).sum())))
        if commit:
            # this frame's change (small turns add up as rotation vectors)
            self.prev = (acc[:3], acc[3:]) if vel is None else (vel[0] + acc[:3], vel[1] + acc[3:])
            self.R, self.tvec = R, T
            self._vel = vel
            self.fresh = False
        return R, T - self.C, rms

    @property
    def rvec(self) -> np.ndarray:
        """The current rotation as a rotation vector (3,)."""
        return cv2.Rodrigues(self.R)[0].ravel()

    def lost(self):
        """A frame without a pose: no velocity across the gap."""
        self.prev = None
        self._vel = None

    def lost_track(self):
        """Tracking was lost: the next pose is solved afresh."""
        self.prev = None
        self._vel = None
        self.fresh = True

    def project_points(self, points) -> np.ndarray:
        """Image positions (n, 2) px (undistorted) of head-frame ``points`` (n, 3) mm under
        the current pose."""
        if self.compiled:
            return kernels.project(self.R, self.tvec, self.C, points, self._fca)
        return self.predict(self.R, self.tvec - self.C, None, points)

    def predict(self, R, t, which, points=None):
        """Image positions (k, 2) of model beads ``which`` under the pose (R, t) (or of
        head-frame ``points`` (k, 3), mm)."""
        P = self.model.points[which] if points is None else points
        X = (P - self.C) @ R.T + self.C + t
        return self.model.camera.project(X)

    def head_pose(self, R, t, ref_px=None, measured=None) -> HeadPose:
        """The :class:`protocol.HeadPose` of a pose: angles as :func:`angles`, ``x, y`` the
        image shift (px) of the reference beads' centroid (the measured beads ``ref_px``
        (4, 2), undistorted, where ``measured``; the model's prediction for the others),
        ``scale`` the calibration depth of the face centre over its current depth."""
        yaw, pitch, roll = angles(R)
        if ref_px is not None and (measured is None or measured.all()):
            (x0, y0), (x1, y1), (x2, y2), (x3, y3) = ref_px.tolist()
            now = ((x0 + x1 + x2 + x3) / 4, (y0 + y1 + y2 + y3) / 4)
        else:
            pts = self.predict(R, t, list(REFERENCE))
            if ref_px is not None:
                pts = np.where(np.asarray(measured, bool)[:, None], ref_px, pts)
            now = pts.mean(axis=0)
        cal = self._cal
        cz = self._cz
        scale = cz / (cz + float(t[2]))
        return HeadPose(yaw, pitch, roll, float(now[0] - cal[0]), float(now[1] - cal[1]), scale)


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
        self.x: tuple[float, ...] | list[float] | None = None  # yaw, pitch, roll, x, y, scale
        self.v: tuple[float, ...] | list[float] | None = None  # their change per frame

    def __call__(self, pose: HeadPose) -> HeadPose:
        z = (pose.yaw, pose.pitch, pose.roll, pose.x, pose.y, pose.scale)
        if self.x is None or self.v is None:
            self.x, self.v = z, (0.0,) * 6
            return pose
        a, b = self.alpha, self.beta
        x, v = [], []
        for zi, xi, vi in zip(z, self.x, self.v):  # six numbers: plain floats are quickest
            pred = xi + vi
            r = zi - pred
            x.append(pred + a * r)
            v.append(vi + b * r)
        self.x, self.v = x, v
        return HeadPose(*x)


class PoseQuality:
    """How far each frame's head pose can be trusted, 0..1, and when it cannot at all.

    - **Predicted reference beads.** A lost reference bead is placed from the other three
      (six equations for six unknowns: nothing checks the fit, and noise and expression
      are no longer averaged), so the longer it stays predicted, the less the pose says.
      The quality is at most 0.5 while one is predicted and falls to 0 when it has been
      predicted for ``max_predicted_s``; from then on the pose is *unsure*.
    - **Fit.** With four beads measured the pose leaves two equations over; their
      reprojection RMS, against ``fit_scale`` of the face width (an expression or a wrong
      bead that a rigid head cannot explain), lowers the quality as 1 / (1 + (rms / s)^2).
    - **Plausibility.** A yaw or pitch beyond ``max_turn`` degrees, or a roll beyond
      ``max_roll``, lies outside what tracking follows (the layout gates allow turns of
      about 25 degrees; calibration, 20): unsure. So is a turn faster than
      ``max_rate`` degrees a second from the last frame (a shake of the head peaks at
      about 300; a pose that jumps further has been pulled by a wrong bead).

    An unsure pose is sent flagged (and its quality 0) so that receivers hold the head
    still rather than follow a confident wrong angle.
    """

    UNSURE = 0.2  # below this the pose is flagged unsure

    def __init__(
        self,
        fps=30.0,
        *,
        max_predicted_s=0.5,
        fit_scale=0.015,
        max_turn=45.0,
        max_roll=60.0,
        max_rate=300.0,
    ):
        self.limit = max(1, int(round(max_predicted_s * fps)))
        self.max_step = max_rate / fps
        self.fit_scale = fit_scale
        self.max_turn, self.max_roll = max_turn, max_roll
        self.reset(1.0)

    def reset(self, face_width_px: float) -> None:
        """A new calibration, whose face is ``face_width_px`` wide."""
        self.face_width = max(float(face_width_px), 1.0)
        self.run = [0, 0, 0, 0]  # frames each reference bead has been predicted in a row
        self.last: tuple[float, float, float] | None = None  # the last frame's angles

    def lost(self) -> None:
        """A dropped frame: the beads that were predicted stay so (their run goes on)."""
        self.run = [r + 1 if r > 0 else 0 for r in self.run]
        self.last = None

    def __call__(self, pose: HeadPose, measured, rms_px: float) -> tuple[float, bool]:
        """``(quality, unsure)`` of this frame's ``pose``, with ``measured`` (4,) the
        reference beads measured (not predicted) and ``rms_px`` the fit's reprojection RMS."""
        # (four beads and three angles: plain Python is quicker than arrays here)
        m = [bool(v) for v in measured]
        self.run = run = [0 if mi else ri + 1 for mi, ri in zip(m, self.run)]
        worst = max(run)
        q = 1.0 if worst == 0 else 0.5 * max(0.0, 1.0 - worst / self.limit)
        if worst == 0 and math.isfinite(rms_px):
            q /= 1.0 + (rms_px / (self.fit_scale * self.face_width)) ** 2
        angles_now = (pose.yaw, pose.pitch, pose.roll)
        last = self.last
        step = 0.0 if last is None else max(abs(angles_now[k] - last[k]) for k in range(3))
        self.last = angles_now
        implausible = (
            not all(math.isfinite(v) for v in angles_now)
            or abs(pose.yaw) > self.max_turn
            or abs(pose.pitch) > self.max_turn
            or abs(pose.roll) > self.max_roll
            or step > self.max_step
        )
        unsure = implausible or worst >= self.limit or q < self.UNSURE
        return (0.0 if unsure else round(q, 3)), unsure
