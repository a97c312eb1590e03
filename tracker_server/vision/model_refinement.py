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
# A key frame must be near neutral: no expression parameter beyond this (a tenth of the way
# to a broad smile's 0.6-1.0). A held expression would otherwise be learned as rigid shape.
EXPRESSION_LIMIT = 0.3
# The learned shape is taken only when it explains the key frames this much better than the
# average head (an F ratio, below): real faces are near the average, and what the average
# leaves unexplained on them is mostly expression, structured and not noise, so the usual
# few units of F are met by chance; a face far from the average turned through clear motion
# scores in the hundreds.
SELECTION_F = 50.0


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
        self,
        model: HeadModel,
        fps=30.0,
        *,
        spacing=0.5,
        min_turn=0.5,
        prior_mm=20.0,
        max_seconds=30.0,
        points=None,
        weights=None,
    ):
        # the beads the pose is solved from, and how much each one's x and y count there
        # (head_pose.POSE_POINTS, POSE_WEIGHTS): the adjustment sees the key frames as the
        # pose did, so the depths it learns are the ones that pose needs
        self.points = list(REF) if points is None else list(points)
        self.weights = np.ones((len(self.points), 2)) if weights is None else np.asarray(weights, float)
        self._pairs = _mirror_pairs(self.points)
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
        self.selection_f = 0.0  # the last stage's F ratio against the average head (SELECTION_F)
        self.done = False
        self.focal_scale = 1.0

    def add(self, markers, predicted, R, tvec):
        """Offer one tracked frame: undistorted ``markers`` (14, 2), ``predicted`` (14,),
        its pose (rotation matrix and translation as in ModelPose). Returns a refined model
        when this frame completed a stage (solved here, on the caller's thread), else None."""
        n = self.offer(markers, predicted, R, tvec)
        return None if n is None else self.solve(n)

    def offer(self, markers, predicted, R, tvec, centre=None, expression=0.0) -> int | None:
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
        if predicted[REF].any() or expression > EXPRESSION_LIMIT:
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
        idx = self.points
        px = image_points[idx]  # calibration positions (n, 2)
        d0 = average_depth[idx]  # prior depths
        obs = np.array([k[0][idx] for k in self._keys])  # (K, n, 2)
        # a bead predicted in a key frame does not count there (the reference beads never are)
        W = self.weights[None] * (~np.array([k[1][idx] for k in self._keys]))[..., None]
        obs = np.where(W > 0, obs, 0.0)
        # the focal length shows only in how turns foreshorten the face: learn it (when the
        # camera is not calibrated) once the key frames span a turn of FOCAL_SPAN degrees
        span = np.degrees(max(k[4] for k in self._keys))
        free_f = not base.calibrated_camera and span >= self.FOCAL_SPAN
        s0 = self.focal_scale
        ref = [idx.index(k) for k in REF]
        others = [i for i in range(len(idx)) if i not in ref]
        d_ref, R, T = self._start(base.rays[REF], d0[ref], np.ascontiguousarray(obs[:, ref]), s0)
        d = np.empty(len(idx))
        d[ref] = d_ref
        if self.solves:
            d[others] = self.model.depth[[idx[i] for i in others]]
        else:  # the other beads follow the reference beads' start as the average head does
            d[others] = d0[others] * s0 + (d_ref.mean() - d0[ref].mean() * s0)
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
                weights=W,
                pairs=self._pairs,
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
            weights=W,
            pairs=self._pairs,
        )
        # model selection: the learned shape must explain the key frames clearly better
        # than the average head does with the poses free. Real faces are near the average and
        # move a little, and what the average leaves unexplained there is mostly expression,
        # which a learned shape would only absorb as rigid; a face far from the average turned
        # through clear motion shows it at once.
        g_avg = np.concatenate([[np.log(s0)], d0 * s0])
        ga, Ra, Ta = adjust(
            base.camera,
            px,
            obs,
            g_avg,
            R,
            T,
            d0,
            prior_mm=0.05,
            focal_sigma=0.0,
            sigma_px=self.noise_px,
            iterations=12,
            weights=W,
            pairs=self._pairs,
        )
        rss_avg, used = _weighted_rss(base.camera, px, obs, ga, Ra, Ta, W)
        rss_new, _ = _weighted_rss(base.camera, px, obs, g, R, T, W)
        p = len(idx) - 1 + int(free_f)  # the shape's free numbers (the mean depth is held)
        dof = used - 6 * len(self._keys) - p
        f = ((rss_avg - rss_new) / p) / max(rss_new / max(dof, 1), 1e-12) if dof > 0 else 0.0
        self.selection_f = f
        if f < SELECTION_F:
            g, R, T = ga, Ra, Ta
            free_f = False
        self._solved = (R, T)
        s = float(np.exp(g[0]))
        scaled = base.with_focal_scale(s) if free_f else base
        depth = scaled.fitted()[1].copy()
        depth[idx] = g[1:]
        model = scaled.with_depths(depth)
        expr = self._expression_depths(model, R, T)
        solved = np.isin(EXPR, idx)  # beads the adjustment placed keep its depths
        depth[np.array(EXPR)[~solved]] = expr[~solved]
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


def _weighted_rss(cam, px, obs, g, R, T, W) -> tuple[float, int]:
    """Sum of squared weighted reprojection residuals (px^2) of beads at depths ``g[1:]``
    (focal scale ``exp(g[0])``) under key-frame poses (R, T), as :func:`adjust` counts
    them, and the number of residuals that count."""
    s = float(np.exp(g[0]))
    d = np.asarray(g[1:], float)
    fx, fy = cam.fx * s, cam.fy * s
    P = np.stack([(px[:, 0] - cam.cx) / fx * d, (px[:, 1] - cam.cy) / fy * d, d], axis=1)
    Y = np.einsum("kij,nj->kni", R, P) + T[:, None, :]
    uv = np.stack([fx * Y[..., 0] / Y[..., 2] + cam.cx, fy * Y[..., 1] / Y[..., 2] + cam.cy], -1)
    r = W * (uv - obs)
    return float((r**2).sum()), int((W > 0).sum())


_EXECUTOR: ThreadPoolExecutor | None = None
_EXECUTOR_LOCK = threading.Lock()


def _executor() -> ThreadPoolExecutor:
    """The process's one refinement thread (stages of every pipeline, solved in order)."""
    global _EXECUTOR
    with _EXECUTOR_LOCK:
        if _EXECUTOR is None:
            _EXECUTOR = ThreadPoolExecutor(max_workers=1, thread_name_prefix="facecast-refinement")
        return _EXECUTOR


# Seconds of tracked frames between a stage being handed over and its model being taken up:
# 2 frames at 30 fps, 67 ms, against a stage's 1-80 ms on one core (the last, longest stages
# come when the frames are far apart). A longer lag would make a late stage rarer still,
# but the key frames offered meanwhile are posed with the older model, and the learnt head
# then varies from one lag to the next: the synthetic turns' params are 0.28-0.29 of the
# homography floor with 1-2 frames, 1.30 with 3-6, 0.53 with 9 (scripts/eval_tracker.py).
REFINEMENT_LAG_S = 1 / 15


class BackgroundRefinement:
    """A :class:`Refiner` whose stages are solved off the tracking thread.

    Each tracked frame is offered as to :meth:`Refiner.add`; a stage that falls due is
    handed to the refinement thread and its model is taken up a fixed ``lag`` of tracked
    frames after the frame that handed its key frames over, so no frame waits for a bundle
    adjustment while it is tracked, and live and offline take up the same models at the
    same frames. Offline (``realtime`` False) the tracker waits for a stage at that frame
    if it is not solved yet, so the same video always gives the same output. Live
    (``realtime``) it never waits: the model is taken up at that frame if it is ready,
    and only a stage that is genuinely late (a starved CPU) is taken up at the first frame
    after it is ready, counted in :attr:`late` (the pipeline logs it), because from then on live and
    offline differ. The lag is ``REFINEMENT_LAG_S`` (2 frames at 30 fps).

    Parameters
    ----------
    refiner : Refiner
    fps : float
    realtime : bool
    lag_s : float
        Seconds of tracked frames between a stage falling due and its model being used
        (at least one frame).
    """

    def __init__(self, refiner: Refiner, fps=30.0, *, realtime=False, lag_s=REFINEMENT_LAG_S):
        self.refiner = refiner
        self.realtime = realtime
        self.lag = max(1, int(round(lag_s * fps)))
        self.frame = 0
        self.late = 0  # live stages not solved by their frame (taken up later than offline)
        self._pending: deque[tuple[int, Future]] = deque()
        self._late_due: int | None = None  # the due frame of the stage counted late

    @property
    def done(self) -> bool:
        """No key frames wanted and no stage left to take up."""
        return self.refiner.done and not self._pending

    @property
    def wants_frames(self) -> bool:
        """Key frames are still being taken (what :meth:`step`'s ``expression`` is for)."""
        return not self.refiner.done

    def step(self, markers, predicted, R, tvec, centre, expression=0.0) -> HeadModel | None:
        """Offer one tracked frame (as :meth:`Refiner.offer`); the refined model to use from
        this frame on, or None."""
        self.frame += 1
        if not self.refiner.done:
            n = self.refiner.offer(markers, predicted, R, tvec, centre, expression)
            if n is not None:
                self._pending.append((self.frame + self.lag, _executor().submit(self.refiner.solve, n)))
        model = None
        while self._pending:
            due, job = self._pending[0]
            if self.frame < due:
                break
            if self.realtime and not job.done():
                if self._late_due != due:
                    self._late_due = due
                    self.late += 1
                break
            self._pending.popleft()
            model = job.result()  # a stage that failed fails here, on the tracking thread
        return model


_MIRROR = {0: 1, 8: 9, 2: 7, 3: 6, 4: 5, 10: 11}


def _mirror_pairs(points):
    """Mirror pairs among ``points`` (bead indices), as index pairs into that list."""
    pos = {b: i for i, b in enumerate(points)}
    return tuple((pos[a], pos[b]) for a, b in _MIRROR.items() if a in pos and b in pos)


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
    weights=None,
    pairs=((0, 1), (2, 3)),
):
    """Bundle adjustment of n beads on their calibration rays and K rigid motions.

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
    px : ndarray (n, 2)
        Calibration image positions (undistorted), (x, y) px.
    obs : ndarray (K, n, 2)
        Key-frame image positions.
    g : ndarray (1 + n,)
        ``[log focal scale, depth of each bead]`` (mm, at that focal scale).
    R, T : ndarray (K, 3, 3), (K, 3)
        Key-frame poses, ``X_now = R X + T``.
    d0 : ndarray (n,)
        The average head's depths (at focal scale 1).
    weights : ndarray (n, 2) or (K, n, 2), optional
        How much each bead's x and y count (the pose's :data:`head_pose.POSE_WEIGHTS`;
        0 for a coordinate not used, such as a brow's height or a predicted bead);
        default 1 everywhere.
    pairs : sequence of (a, b)
        Mirror pairs among the n beads (the symmetry prior).

    Returns
    -------
    g, R, T
    """
    K, n = obs.shape[:2]
    W = np.broadcast_to(np.ones((n, 2)) if weights is None else np.asarray(weights, float), (K, n, 2))
    fx, fy = cam.fx, cam.fy
    rx = (px[:, 0] - cam.cx) / fx
    ry = (px[:, 1] - cam.cy) / fy
    shape0 = d0 - d0.mean()
    mean0 = d0.mean()
    w_shape = sigma_px / prior_mm
    w_mean = 100.0
    free_f = focal_sigma > 0
    w_focal = sigma_px / focal_sigma if free_f else 0.0
    C = np.eye(n) - 1.0 / n
    # faces are nearly mirror-symmetric: the left and right beads of a pair sit at about the
    # same depth (as in the average head), a prior that keeps noise from tilting the face
    Dsym = np.zeros((len(pairs), n))
    for k, (a, b) in enumerate(pairs):
        Dsym[k, a], Dsym[k, b] = 1.0, -1.0
    sym0 = Dsym @ d0
    w_sym = sigma_px / sym_mm
    s_in = np.exp(g[0])
    # internal unknowns: q = [log s, m (4)] with depth d = s m; T~ = (Tx, Ty, Tz / s)
    q = np.concatenate([[g[0]], g[1:] / s_in])
    Tt = T * np.array([1.0, 1.0, 1.0 / s_in])

    def evaluate(q, R, Tt):
        s = np.exp(q[0])
        m = q[1:]
        P = np.stack([rx * m, ry * m, s * m], axis=1)  # (n, 3)
        RP = np.einsum("kij,nj->kni", R, P)  # (K, n, 3)
        Y = RP + (Tt * (1.0, 1.0, s))[:, None, :]
        u = s * fx * Y[..., 0] / Y[..., 2] + cam.cx
        v = s * fy * Y[..., 1] / Y[..., 2] + cam.cy
        r = W * (np.stack([u, v], -1) - obs)  # (K, n, 2), weighted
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
        Jp = np.concatenate([-Jy @ _skew(c_rel), Jt], axis=-1)  # (K, n, 2, 6)
        Jg = np.zeros(Y.shape[:2] + (2, 1 + n))
        # log s: through P's z and T's z, and the explicit focal factor
        dY_ds = (
            np.stack([np.zeros(n), np.zeros(n), s * m], 1) @ R.transpose(0, 2, 1)
            + np.stack([np.zeros(K), np.zeros(K), s * Tt[:, 2]], 1)[:, None, :]
        )
        Jg[..., 0] = (Jy @ dY_ds[..., None])[..., 0]
        Jg[..., 0, 0] += s * fx * Y[..., 0] * iz
        Jg[..., 1, 0] += s * fy * Y[..., 1] * iz
        dP_dm = np.stack([rx, ry, np.full(n, s)], axis=1)  # dP_i / dm_i
        Jd = (Jy @ (dP_dm @ R.transpose(0, 2, 1))[..., None])[..., 0]  # (K, n, 2)
        for i in range(n):
            Jg[:, i, :, 1 + i] = Jd[:, i]
        Jp = Jp * W[..., None]  # the residuals are weighted, so are their derivatives
        Jg = Jg * W[..., None]
        a = np.abs(r)
        w = np.where(a <= huber_px, 1.0, huber_px / np.maximum(a, 1e-12))
        Jp2 = Jp.reshape(K, 2 * n, 6)
        Jg2 = Jg.reshape(K, 2 * n, 1 + n)
        r2 = r.reshape(K, 2 * n)
        w2 = w.reshape(K, 2 * n)
        Jpw = Jp2.transpose(0, 2, 1) * w2[:, None, :]  # (K, 6, 8)
        Jgw = Jg2.transpose(0, 2, 1) * w2[:, None, :]
        Hpp = Jpw @ Jp2
        Hpg = Jpw @ Jg2
        Hgg = (Jgw @ Jg2).sum(axis=0)
        bp = (Jpw @ r2[..., None])[..., 0]
        bg = (Jgw @ r2[..., None])[..., 0].sum(axis=0)
        Jpr = np.zeros((n + 2 + len(pairs), 1 + n))
        Jpr[:n, 1:] = w_shape * C
        Jpr[n, 1:] = w_mean / n
        Jpr[n + 1, 0] = w_focal
        Jpr[n + 2 :, 1:] = w_sym * Dsym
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
            Hgg_l = Hgg + lam * (np.diag(np.diag(Hgg)) + 1e-9 * np.eye(1 + n))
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
        Hgg, Hpg, Hpp, rss, nres = info
        S = Hgg - (Hpg.transpose(0, 2, 1) @ np.linalg.inv(Hpp + 1e-9 * np.eye(6)) @ Hpg).sum(axis=0)
        var = rss / max(1, nres - 6 * K - 1 - n)
        try:
            sig = float(np.sqrt(max(np.linalg.inv(S)[0, 0] * var, 0.0))) if free_f else 0.0
        except np.linalg.LinAlgError:
            sig = np.inf
        return np.concatenate([[q[0]], q[1:] * s]), R, Tt * (1.0, 1.0, s), sig
    return np.concatenate([[q[0]], q[1:] * s]), R, Tt * (1.0, 1.0, s)
