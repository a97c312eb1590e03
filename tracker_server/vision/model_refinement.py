"""Learning the performer's bead depths from the first seconds of natural head motion.

The average head (:mod:`tracker_server.vision.head_model`) gets the layout right but
not this performer's depths, and a depth error of 10 mm moves a bead's
rectified position by several pixels once the head turns 25 degrees. So while
the performer moves their head after calibration, key frames are kept (all
four reference beads measured, turned at least ``min_turn`` from the
calibration pose and ``spacing`` from every key frame so far, both raised with
the measured trembling of the reference beads so that noise makes no key
frames), and a small bundle adjustment (:func:`adjust`) solves for the four
reference beads' depths along their calibration rays, the focal length (when
the camera is not calibrated and the turns pin it down) and every key frame's
rigid motion, minimising reprojection error plus weak priors: depths near the
average head (a nod of a few degrees hardly tells a deep face from a shallow
one), left and right beads at about the same depth. The mean reference depth
is held fixed: scaling a whole scene and its motions looks the same to a
camera, so only the face's shape is learned, not its distance.

With the key frames' poses, each expression bead's depth along its
calibration ray is then chosen so that, rectified with that depth, the bead
stays nearest its own typical position across the key frames (a robust fit:
expressions come and go, head motion is unrelated to them, and a wrong depth
shows as a drift that follows the head's turn). Mirror pairs share one
correction.

Solving is repeated, each time on more key frames, at :attr:`Refiner.STAGES`
key frames (and never after ``max_seconds``): 1-80 ms each.
"""

from __future__ import annotations

import math
import threading
import warnings
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from protocol.layout import EXPRESSION, REFERENCE
from tracker_server.vision.head_model import HeadModel

REF = list(REFERENCE)
EXPR = list(EXPRESSION)


def _rodrigues(r):
    """Rotation matrices (k, 3, 3) of rotation vectors (k, 3)."""
    th = np.linalg.norm(r, axis=1)
    safe = np.where(th < 1e-12, 1.0, th)
    k = r / safe[:, None]
    Kx = np.zeros((len(r), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2] = -k[:, 2], k[:, 1]
    Kx[:, 1, 0], Kx[:, 1, 2] = k[:, 2], -k[:, 0]
    Kx[:, 2, 0], Kx[:, 2, 1] = -k[:, 1], k[:, 0]
    s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    return np.eye(3)[None] + s * Kx + (1 - c) * (Kx @ Kx)


class Refiner:
    """Collects key frames after calibration and refines a :class:`HeadModel` from them.

    Parameters
    ----------
    model : HeadModel
        The average head fitted to the calibration frame.
    fps : float
    spacing : float
        Degrees between the first key frames (a tenth more with every key frame, so the
        later ones spread over the wider turns).
    min_turn : float
        Degrees from the calibration pose before a frame can be a key frame.
    prior_mm : float
        Spread of the depth prior around the average head.
    max_seconds : float
        Stop learning this long after calibration.
    """

    STAGES = (4, 6, 8, 10, 13, 16, 20, 24, 32, 40)
    FOCAL_SPAN = 12.0
    FOCAL_SIGMA = 0.03  # largest standard deviation of log focal scale accepted

    def __init__(
        self, model: HeadModel, fps=30.0, *, spacing=0.5, min_turn=0.5, prior_mm=20.0, max_seconds=30.0
    ):
        self.base = model
        self.model = model
        self.fps = fps
        self.spacing = np.radians(spacing)
        self.min_turn = np.radians(min_turn)
        self.noise_px = 0.5
        self._recent: list = []
        self._Rk = np.empty((self.STAGES[-1], 3, 3))
        self._Rk9 = self._Rk.reshape(-1, 9)
        image_points, _ = model.fitted()
        self._width = float(np.linalg.norm(image_points[8] - image_points[9]))
        self._jitter2 = 0.5**2  # px^2: start wary; it settles within a second or two
        self.prior_mm = prior_mm
        self.max_frames = int(max_seconds * fps)
        self.frames = 0
        # key frames: markers (14, 2), predicted (14,), R (3, 3), T (3,), turn from calibration (rad)
        self.keys: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]] = []
        self._keys = self.keys  # the key frames of the stage being solved
        self.solves = 0
        self.done = False
        self.focal_scale = 1.0

    def add(self, markers, predicted, R, tvec):
        """Offer one tracked frame: undistorted ``markers`` (14, 2), ``predicted`` (14,),
        its pose (rotation matrix and translation as in ModelPose). Returns a refined model
        when this frame completed a stage (solved here, on the caller's thread), else None."""
        n = self.offer(markers, predicted, R, tvec)
        return None if n is None else self.solve(n)

    def offer(self, markers, predicted, R, tvec, centre=None) -> int | None:
        """Offer one tracked frame as :meth:`add` does, without solving: the number of key
        frames a stage is due on (give it to :meth:`solve`, on any thread), else None.
        ``centre`` (3,) is the face centre of the model the pose was made with (default:
        this refiner's current model's)."""
        if self.done:
            return None
        self.frames += 1
        if self.frames > self.max_frames:
            self.done = True
            return None
        ref = markers[REF]
        if predicted[REF].any():
            self._recent = []
            return None
        # the measurement's trembling, from the reference beads' second differences (a moving
        # head hardly accelerates in a frame), as the turn it would fake: key frames must stand
        # out from it. A turn moves the beads by about a fifth of the face width per radian
        # (their depths differ by about that fraction of it).
        rec = self._recent
        rec.append(ref.ravel())
        if len(rec) > 3:
            del rec[0]
        if len(rec) == 3:
            d2 = rec[2] - 2 * rec[1] + rec[0]
            self._jitter2 = 0.95 * self._jitter2 + 0.05 * float(d2 @ d2) / 48.0
        jitter = math.sqrt(self._jitter2) / (0.2 * self._width)
        # (the first key frames close together for an early model, later ones wider apart)
        spacing = max(self.spacing * (1 + len(self.keys) / 10), 2 * jitter)
        min_turn = max(self.min_turn, 3 * jitter)
        # angles between rotations: acos((trace(R^T Rk) - 1) / 2)
        turn = math.acos(min(1.0, max(-1.0, (float(R.trace()) - 1) / 2)))
        if turn < min_turn:
            return None  # near the calibration pose: mostly measurement noise
        if self.keys:
            tr = self._Rk9[: len(self.keys)] @ R.ravel()
            if (tr.max() - 1) / 2 > math.cos(spacing):  # nearer a key frame than the spacing
                return None
        c = self.model.centre if centre is None else np.asarray(centre, float)
        T = np.asarray(tvec, float) - R @ c  # X_now = R X + T
        self._Rk[len(self.keys)] = R
        self.keys.append((np.array(markers, float), np.array(predicted, bool), R.copy(), T, turn))
        n = len(self.keys)
        if n in self.STAGES:
            if n == self.STAGES[-1]:
                self.done = True
            return n
        return None

    # ------------------------------------------------------------------------------

    def solve(self, n: int | None = None) -> HeadModel:
        """Bundle adjustment over the first ``n`` key frames (default: all); the refined
        model, also kept as :attr:`model`. Stages must be solved in order (each starts from
        the last); the key frames offered meanwhile are left for the next stage."""
        self._keys = self.keys[: len(self.keys) if n is None else n]
        self.model = self._solve()
        return self.model

    def _solve(self) -> HeadModel:
        base = self.base
        image_points, average_depth = base.fitted()
        px = image_points[REF]  # calibration positions (4, 2)
        d0 = average_depth[REF]  # prior depths
        obs = np.array([k[0][REF] for k in self._keys])  # (K, 4, 2)
        # the focal length shows only in how turns foreshorten the face: learn it (when the
        # camera is not calibrated) once the key frames span a turn of FOCAL_SPAN degrees
        span = np.degrees(max(k[4] for k in self._keys))
        free_f = not base.calibrated_camera and span >= self.FOCAL_SPAN
        s0 = self.focal_scale
        d, R, T = self._start(base.rays[REF], d0, obs, s0)
        g = np.concatenate([[np.log(s0)], d])
        if free_f:
            # how well would the key frames pin the focal length down (linearised at the
            # start)? If not well, keep the one we had
            sig = adjust(
                base.camera,
                px,
                obs,
                g,
                R,
                T,
                d0,
                prior_mm=self.prior_mm,
                focal_sigma=0.4,
                sigma_px=self.noise_px,
                iterations=0,
                return_sigma=True,
            )[3]
            free_f = sig <= self.FOCAL_SIGMA
        # later stages start from the last solution: fewer steps keep each stage short (the
        # focal length, along its shallow valley, needs more)
        g, R, T = adjust(
            base.camera,
            px,
            obs,
            g,
            R,
            T,
            d0,
            prior_mm=self.prior_mm,
            focal_sigma=0.4 if free_f else 0.0,
            sigma_px=self.noise_px,
            iterations=30 if self.solves == 0 or free_f else 12,
        )
        self._solved = (R, T)
        s = float(np.exp(g[0]))
        scaled = base.with_focal_scale(s) if free_f else base
        depth = scaled.fitted()[1].copy()
        depth[REF] = g[1:]
        model = scaled.with_depths(depth)
        depth[EXPR] = self._expression_depths(model, R, T)
        self.solves += 1
        self.focal_scale = s
        return scaled.with_depths(depth)

    def _start(self, rays, d0, obs, s):
        """Starting depths (4,) and key-frame poses (R (K, 3, 3), T (K, 3); ``X_now = R X + T``).

        The forehead beads' depth relative to the cheekbones' decides the sign of the
        parallax a turn causes, and faces differ in it by centimetres; started on the wrong
        side, the adjustment stays there. So forehead-to-cheekbone offsets from -30 to +30 mm
        around the average are each tried with a global four-point pose per key frame
        (SQPnP), next to the current model with its poses, and the lowest reprojection error
        wins, counted in units of the measurement noise plus the prior.
        """
        import cv2

        cam = self.base.camera
        Kc = cam.K.copy()
        Kc[0, 0] *= s
        Kc[1, 1] *= s
        r = rays.copy()
        r[:, :2] /= s
        fits = []
        if self.solves:
            # the current model: the last solve's poses for its key frames, and the tracked
            # poses (made with the current model) for the key frames since
            Rs = [k[2] for k in self._keys]
            Ts = [k[3] for k in self._keys]
            n = len(self._solved[0])
            Rs[:n], Ts[:n] = list(self._solved[0]), list(self._solved[1])
            d = self.model.depth[REF]
            P = r * d[:, None]
            Y = np.einsum("kij,nj->kni", np.array(Rs), P) + np.array(Ts)[:, None, :]
            img = np.stack(
                [Kc[0, 0] * Y[..., 0] / Y[..., 2] + Kc[0, 2], Kc[1, 1] * Y[..., 1] / Y[..., 2] + Kc[1, 2]], -1
            )
            e = ((img - obs) ** 2).sum(axis=(1, 2))
            fits.append((float(e.sum()), float(np.median(e)), d, Rs, Ts))
            offsets: tuple[float, ...] | np.ndarray = (-30.0, 30.0)
        else:
            offsets = np.arange(-30.0, 31.0, 7.5)
        cands = [d0 * s + np.array([-0.5, -0.5, 0.5, 0.5]) * off for off in offsets]
        for d in cands:
            P = r * d[:, None]
            Rs, Ts = [], []
            for o in obs:
                ok, rv, tv = cv2.solvePnP(P, o.reshape(-1, 1, 2), Kc, None, flags=cv2.SOLVEPNP_SQPNP)
                if not ok:
                    break
                Rs.append(cv2.Rodrigues(rv)[0])
                Ts.append(tv.ravel())
            if len(Rs) == len(obs):
                Y = np.einsum("kij,nj->kni", np.array(Rs), P) + np.array(Ts)[:, None, :]
                img = np.stack(
                    [
                        Kc[0, 0] * Y[..., 0] / Y[..., 2] + Kc[0, 2],
                        Kc[1, 1] * Y[..., 1] / Y[..., 2] + Kc[1, 2],
                    ],
                    -1,
                )
                e = ((img - obs) ** 2).sum(axis=(1, 2))
                fits.append((float(e.sum()), float(np.median(e)), d, Rs, Ts))
        # in units of the measurement noise (each key frame leaves 2 of its 8 residuals to the
        # shape): a hypothesis far from the average must explain the key frames clearly
        # better, not just fit their noise
        noise2 = max(min(f[1] for f in fits) / 2, 0.3**2)
        self.noise_px = float(np.sqrt(noise2))
        best = min(
            fits,
            key=lambda f: (
                f[0] / noise2
                + float(((((f[2] - f[2].mean()) - (d0 - d0.mean())) / self.prior_mm) ** 2).sum())
            ),
        )
        return best[2], np.array(best[3]), np.array(best[4])

    def _expression_depths(self, model, R, T):
        """Depth of each expression bead (along its calibration ray) that keeps it, rectified,
        nearest its neutral position over the key frames (robust: Cauchy weights)."""
        cam = model.camera
        obs = np.array([k[0][EXPR] for k in self._keys])  # (K, 10, 2)
        pred = np.array([k[1][EXPR] for k in self._keys])
        rays = model.rays[EXPR]  # (10, 3)
        nrm = model.normals[EXPR]
        neutral = cam.project(model.points[EXPR])  # (10, 2)
        base = model.fitted()[1][EXPR]
        offsets = np.arange(-30.0, 30.5, 1.0)  # mm along the ray
        d = base[None, :] + offsets[:, None]  # (m, 10)
        X = rays[None] * d[..., None]  # (m, 10, 3)
        # current rays of the observations
        q = np.concatenate(
            [
                (obs[..., 0:1] - cam.cx) / cam.fx,
                (obs[..., 1:2] - cam.cy) / cam.fy,
                np.ones(obs.shape[:2] + (1,)),
            ],
            axis=-1,
        )  # (K, 10, 3)
        # in the head frame: camera centre o_k = -R^T T, ray direction R^T q
        o = -np.einsum("kji,kj->ki", R, T)  # (K, 3)
        qd = np.einsum("kji,knj->kni", R, q)  # (K, 10, 3)
        # plane through X (m, 10) with normal nrm (10): o + s qd with n.(o + s qd - X) = 0
        num = (nrm[None] * X).sum(-1)[None] - (o @ nrm.T)[:, None, :]  # (K, m, 10)
        den = (qd * nrm[None]).sum(-1)[:, None, :]  # (K, 1, 10)
        s = num / den
        Y = o[:, None, None, :] + s[..., None] * qd[:, None, :, :]  # (K, m, 10, 3)
        img = np.stack(
            [cam.fx * Y[..., 0] / Y[..., 2] + cam.cx, cam.fy * Y[..., 1] / Y[..., 2] + cam.cy], axis=-1
        )
        e = np.where(pred[:, None, :, None], np.nan, img - neutral[None, None])  # (K, m, 10, 2)
        # an expression held through the key frames is not parallax: only how the rectified
        # position varies with the head's turn speaks for a depth (the key frames of the first
        # seconds may well all turn one way)
        # A bead predicted in every key frame has no evidence: its medians are NaN, its cost
        # below is the offset prior alone, and numpy's warning about it is not the user's news.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            e = e - np.nanmedian(e, axis=0, keepdims=True)
            e2 = (e**2).sum(-1)  # (K, m, 10)
            # robust cost: Cauchy with a scale of a third of the bead's typical motion (px)
            c2 = np.nanmedian(e2[:, len(offsets) // 2], axis=0) + 1.0  # (10,)
        cost = np.nansum(np.log1p(e2 / c2[None, None]), axis=0)  # (m, 10)
        cost += (offsets[:, None] / 10.0) ** 2 * 0.5  # expression beads: within ~10 mm
        # mirror pairs (brows, mouth corners) share one correction of the average depth: a
        # face is nearly symmetric, and the pair's evidence is twice a bead's
        for a, b in _PAIRS:
            cost[:, a] = cost[:, b] = cost[:, a] + cost[:, b]
        j = np.argmin(cost, axis=0)
        # parabola through the best grid point and its neighbours
        jj = np.clip(j, 1, len(offsets) - 2)
        cols = np.arange(len(j))
        c0, c1, c2_ = cost[jj - 1, cols], cost[jj, cols], cost[jj + 1, cols]
        den2 = c0 - 2 * c1 + c2_
        frac = np.where(den2 > 1e-12, 0.5 * (c0 - c2_) / np.where(den2 > 1e-12, den2, 1), 0.0)
        return base + offsets[jj] + np.clip(frac, -1, 1)


_EXECUTOR: ThreadPoolExecutor | None = None
_EXECUTOR_LOCK = threading.Lock()


def _executor() -> ThreadPoolExecutor:
    """The process's one refinement thread (stages of every pipeline, solved in order)."""
    global _EXECUTOR
    with _EXECUTOR_LOCK:
        if _EXECUTOR is None:
            _EXECUTOR = ThreadPoolExecutor(max_workers=1, thread_name_prefix="facecast-refinement")
        return _EXECUTOR


class BackgroundRefinement:
    """A :class:`Refiner` whose stages are solved off the tracking thread.

    Each tracked frame is offered as to :meth:`Refiner.add`; a stage that falls due is
    handed to the refinement thread and its model is taken up ``lag`` tracked frames
    later (by default the next one), so no frame waits for a bundle adjustment while it
    is tracked. Offline (``realtime`` False) the tracker waits for a stage at that frame
    if it is not solved yet, so the same video always takes up the same models at the
    same frames; live (``realtime``), it takes the model up at the first frame after that
    at which it is ready, never waiting. A stage costs 1-80 ms: live takes up the early
    stages at the same frame as offline, a late one a frame or two later. A longer lag
    would make them agree more often, but the pose is measured to be worse for every
    frame a model waits (turns 1.04/0.95 degrees RMS with 0.1 s against 0.97/0.91 with
    the next frame; more on the real clips, docs/tracker.md).

    Parameters
    ----------
    refiner : Refiner
    fps : float
    realtime : bool
    lag_s : float
        Seconds of tracked frames between a stage falling due and its model being used
        (at least one frame).
    """

    def __init__(self, refiner: Refiner, fps=30.0, *, realtime=False, lag_s=0.0):
        self.refiner = refiner
        self.realtime = realtime
        self.lag = max(1, int(round(lag_s * fps)))
        self.frame = 0
        self._pending: deque[tuple[int, Future]] = deque()

    @property
    def done(self) -> bool:
        """No key frames wanted and no stage left to take up."""
        return self.refiner.done and not self._pending

    def step(self, markers, predicted, R, tvec, centre) -> HeadModel | None:
        """Offer one tracked frame (as :meth:`Refiner.offer`); the refined model to use from
        this frame on, or None."""
        self.frame += 1
        if not self.refiner.done:
            n = self.refiner.offer(markers, predicted, R, tvec, centre)
            if n is not None:
                self._pending.append((self.frame + self.lag, _executor().submit(self.refiner.solve, n)))
        model = None
        while self._pending:
            due, job = self._pending[0]
            if self.frame < due or (self.realtime and not job.done()):
                break
            self._pending.popleft()
            model = job.result()  # a stage that failed fails here, on the tracking thread
        return model


# mirror pairs among the expression beads, as indices into EXPRESSION (m2-m7, m3-m6, m4-m5,
# m10-m11)
_PAIRS = [(EXPR.index(a), EXPR.index(b)) for a, b in ((2, 7), (3, 6), (4, 5), (10, 11))]


def _skew(v):
    """Cross-product matrices (..., 3, 3) of vectors (..., 3)."""
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], -1),
            np.stack([v[..., 2], z, -v[..., 0]], -1),
            np.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


def adjust(
    cam,
    px,
    obs,
    g,
    R,
    T,
    d0,
    *,
    prior_mm=20.0,
    focal_sigma=0.4,
    sigma_px=0.5,
    iterations=30,
    huber_px=2.0,
    return_sigma=False,
    sym_mm=3.0,
):
    """Bundle adjustment of four beads on their calibration rays and K rigid motions.

    Levenberg-Marquardt with the key frames' poses eliminated (Schur complement:
    each pose touches only its own frame's residuals), Huber-weighted
    reprojection errors, and priors: the beads' depths relative to each other
    near the average head (``prior_mm``), left and right beads at nearly the same
    depth (``sym_mm``), their mean depth fixed (in mm of a face of average size),
    the focal length's log-scale near the starting
    intrinsics' (``focal_sigma``; 0 holds it fixed).

    A longer focal length with the face proportionally further away looks the
    same until the head turns (a dolly zoom), so internally depths and the
    translations' z are divided by the focal scale ``s``: in those units a change of
    ``s`` alone leaves a frontal face's image unchanged and the solver is not
    left crawling along that valley. Rotation increments turn about the face
    centre, which a turn leaves in place.

    Parameters
    ----------
    cam : Camera
        The starting intrinsics (focal length scaled by ``exp(g[0])``).
    px : ndarray (4, 2)
        Calibration image positions (undistorted).
    obs : ndarray (K, 4, 2)
        Key-frame image positions.
    g : ndarray (5,)
        ``[log focal scale, depth of m0, m1, m8, m9]`` (mm, at that focal scale).
    R, T : ndarray (K, 3, 3), (K, 3)
        Key-frame poses, ``X_now = R X + T``.
    d0 : ndarray (4,)
        The average head's depths (at focal scale 1).

    Returns
    -------
    g, R, T
    """
    K = len(obs)
    fx, fy = cam.fx, cam.fy
    rx = (px[:, 0] - cam.cx) / fx
    ry = (px[:, 1] - cam.cy) / fy
    shape0 = d0 - d0.mean()
    mean0 = d0.mean()
    w_shape = sigma_px / prior_mm
    w_mean = 100.0
    free_f = focal_sigma > 0
    w_focal = sigma_px / focal_sigma if free_f else 0.0
    C = np.eye(4) - 0.25
    # faces are nearly mirror-symmetric: the left and right beads of a pair sit at about the
    # same depth (as in the average head), a prior that keeps noise from tilting the face
    Dsym = np.array([[1.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, -1.0]])
    sym0 = Dsym @ d0
    w_sym = sigma_px / sym_mm
    s_in = np.exp(g[0])
    # internal unknowns: q = [log s, m (4)] with depth d = s m; T~ = (Tx, Ty, Tz / s)
    q = np.concatenate([[g[0]], g[1:] / s_in])
    Tt = T * np.array([1.0, 1.0, 1.0 / s_in])

    def evaluate(q, R, Tt):
        s = np.exp(q[0])
        m = q[1:]
        P = np.stack([rx * m, ry * m, s * m], axis=1)  # (4, 3)
        RP = np.einsum("kij,nj->kni", R, P)  # (K, 4, 3)
        Y = RP + (Tt * (1.0, 1.0, s))[:, None, :]
        u = s * fx * Y[..., 0] / Y[..., 2] + cam.cx
        v = s * fy * Y[..., 1] / Y[..., 2] + cam.cy
        r = np.stack([u, v], -1) - obs  # (K, 4, 2)
        prior = np.concatenate(
            [
                w_shape * (C @ m - shape0),
                [w_mean * (m.mean() - mean0), w_focal * q[0]],
                w_sym * (Dsym @ m - sym0),
            ]
        )
        return s, m, P, RP, Y, r, prior

    def cost(r, prior):
        a = np.abs(r)
        rho = np.where(a <= huber_px, 0.5 * a * a, huber_px * (a - 0.5 * huber_px))
        return float(rho.sum() + 0.5 * (prior**2).sum())

    s, m, P, RP, Y, r, prior = evaluate(q, R, Tt)
    c = cost(r, prior)
    lam = 1e-3
    for _ in range(max(iterations, 1)):
        iz = 1.0 / Y[..., 2]
        Jy = np.zeros(Y.shape[:2] + (2, 3))  # d(u, v) / dY
        Jy[..., 0, 0] = s * fx * iz
        Jy[..., 0, 2] = -s * fx * Y[..., 0] * iz * iz
        Jy[..., 1, 1] = s * fy * iz
        Jy[..., 1, 2] = -s * fy * Y[..., 1] * iz * iz
        centre = P.mean(axis=0)
        c_rel = RP - (R @ centre)[:, None, :]
        Jt = Jy.copy()
        Jt[..., 2] *= s  # dY / dTz~ = s
        Jp = np.concatenate([-Jy @ _skew(c_rel), Jt], axis=-1)  # (K, 4, 2, 6)
        Jg = np.zeros(Y.shape[:2] + (2, 5))
        # log s: through P's z and T's z, and the explicit focal factor
        dY_ds = (
            np.stack([np.zeros(4), np.zeros(4), s * m], 1) @ R.transpose(0, 2, 1)
            + np.stack([np.zeros(K), np.zeros(K), s * Tt[:, 2]], 1)[:, None, :]
        )
        Jg[..., 0] = (Jy @ dY_ds[..., None])[..., 0]
        Jg[..., 0, 0] += s * fx * Y[..., 0] * iz
        Jg[..., 1, 0] += s * fy * Y[..., 1] * iz
        dP_dm = np.stack([rx, ry, np.full(4, s)], axis=1)  # dP_n / dm_n
        Jd = (Jy @ (dP_dm @ R.transpose(0, 2, 1))[..., None])[..., 0]  # (K, 4, 2)
        for n in range(4):
            Jg[:, n, :, 1 + n] = Jd[:, n]
        a = np.abs(r)
        w = np.where(a <= huber_px, 1.0, huber_px / np.maximum(a, 1e-12))
        Jp2 = Jp.reshape(K, 8, 6)
        Jg2 = Jg.reshape(K, 8, 5)
        r2 = r.reshape(K, 8)
        w2 = w.reshape(K, 8)
        Jpw = Jp2.transpose(0, 2, 1) * w2[:, None, :]  # (K, 6, 8)
        Jgw = Jg2.transpose(0, 2, 1) * w2[:, None, :]
        Hpp = Jpw @ Jp2
        Hpg = Jpw @ Jg2
        Hgg = (Jgw @ Jg2).sum(axis=0)
        bp = (Jpw @ r2[..., None])[..., 0]
        bg = (Jgw @ r2[..., None])[..., 0].sum(axis=0)
        Jpr = np.zeros((8, 5))
        Jpr[:4, 1:] = w_shape * C
        Jpr[4, 1:] = w_mean / 4
        Jpr[5, 0] = w_focal
        Jpr[6:, 1:] = w_sym * Dsym
        if not free_f:  # the focal length held: its row and column drop out
            Jg2 = Jg2.copy()
            Jg2[..., 0] = 0.0
            Hpg[..., 0] = 0.0
        Hgg = Hgg + Jpr.T @ Jpr
        bg = bg + Jpr.T @ prior
        if not free_f:
            Hgg[0, :] = Hgg[:, 0] = 0.0
            Hgg[0, 0] = 1.0
            bg[0] = 0.0
        info = (Hgg, Hpg, Hpp, float((w2 * r2 * r2).sum()), r2.size)
        if iterations == 0:
            break
        while True:
            Hpp_l = Hpp + lam * (np.einsum("kaa->ka", Hpp)[..., None] * np.eye(6) + 1e-9 * np.eye(6))
            Hgg_l = Hgg + lam * (np.diag(np.diag(Hgg)) + 1e-9 * np.eye(5))
            inv = np.linalg.inv(Hpp_l)  # (K, 6, 6)
            HgpI = Hpg.transpose(0, 2, 1) @ inv  # (K, 5, 6)
            S = Hgg_l - (HgpI @ Hpg).sum(axis=0)
            rhs = -bg + (HgpI @ bp[..., None])[..., 0].sum(axis=0)
            dg = np.linalg.solve(S, rhs)
            dp = -(inv @ (bp + Hpg @ dg)[..., None])[..., 0]
            q_n = q + dg
            dR = _rodrigues(dp[:, :3])
            Rc = R @ centre
            R_n = dR @ R
            # the centre stays put under the turn; the shift is in T~ units (z divided by s)
            Tt_n = Tt + dp[:, 3:] + (Rc - (dR @ Rc[..., None])[..., 0]) / (1.0, 1.0, s)
            ev = evaluate(q_n, R_n, Tt_n)
            c_n = cost(ev[5], ev[6])
            if np.isfinite(c_n) and c_n <= c:
                break
            lam *= 10.0
            if lam > 1e8:
                ev = None
                break
        if ev is None:
            break
        q, R, Tt = q_n, R_n, Tt_n
        s, m, P, RP, Y, r, prior = ev
        done = c - c_n < 1e-6 * max(c, 1.0)
        c = c_n
        lam = max(lam / 10.0, 1e-7)
        if done:
            break
    s = np.exp(q[0])
    if return_sigma:
        # standard deviation of the log focal scale: the Schur complement's inverse, times
        # the residuals' variance
        Hgg, Hpg, Hpp, rss, n = info
        S = Hgg - (Hpg.transpose(0, 2, 1) @ np.linalg.inv(Hpp + 1e-9 * np.eye(6)) @ Hpg).sum(axis=0)
        var = rss / max(1, n - 6 * K - 5)
        try:
            sig = float(np.sqrt(max(np.linalg.inv(S)[0, 0] * var, 0.0))) if free_f else 0.0
        except np.linalg.LinAlgError:
            sig = np.inf
        return np.concatenate([[q[0]], q[1:] * s]), R, Tt * (1.0, 1.0, s), sig
    return np.concatenate([[q[0]], q[1:] * s]), R, Tt * (1.0, 1.0, s)
