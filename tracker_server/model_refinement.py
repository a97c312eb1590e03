"""Learning the performer's bead depths from the first seconds of natural head motion.

The average head (:mod:`tracker_server.head_model`) gets the layout right but
not this performer's depths, and a depth error of 10 mm moves a bead's
rectified position by several pixels once the head turns 25 degrees. So while
the performer moves their head naturally after calibration, key frames are
kept (all four reference beads measured, a rotation at least
:attr:`Refiner.spacing` degrees from every key frame so far), and a small
bundle adjustment (``scipy.optimize.least_squares``) solves for the four
reference beads' depths along their calibration rays and every key frame's
rigid motion, minimising reprojection error plus a weak prior pulling the
depths towards the average head (it settles what small motions cannot: a
nod of a few degrees hardly tells a deep face from a shallow one). The mean
reference depth is held fixed: scaling a whole scene and its motions looks
the same to a camera, so only the face's shape is learned, not its distance.

With the key frames' poses, each expression bead's depth along its
calibration ray is then chosen so that, rectified with that depth, the bead
stays nearest its neutral position across the key frames (a robust fit:
expressions come and go, head motion is unrelated to them, and a wrong depth
shows as a drift that follows the head's rotation).

Solving is repeated, each time on more key frames, at 8, 14, 24 and 40 key
frames (and never after :attr:`Refiner.max_seconds`): a few milliseconds each,
on a handful of frames.
"""

from __future__ import annotations

import numpy as np

from protocol.layout import EXPRESSION, REFERENCE

from .head_model import HeadModel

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
        Degrees between key frames.
    prior_mm : float
        Spread of the depth prior around the average head.
    max_seconds : float
        Stop learning this long after calibration.
    """

    STAGES = (8, 14, 24, 40)

    def __init__(self, model: HeadModel, fps=30.0, *, spacing=1.5, prior_mm=20.0, max_seconds=30.0):
        self.base = model
        self.model = model
        self.fps = fps
        self.spacing = np.radians(spacing)
        self.prior_mm = prior_mm
        self.max_frames = int(max_seconds * fps)
        self.frames = 0
        self.keys: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.solves = 0
        self.done = False

    def add(self, markers, predicted, rvec, tvec):
        """Offer one tracked frame: undistorted ``markers`` (14, 2), ``predicted`` (14,),
        its pose (rotation vector, translation as in ModelPose). Returns a refined model when
        this frame completed a stage, else None."""
        if self.done:
            return None
        self.frames += 1
        if self.frames > self.max_frames:
            self.done = True
            return None
        if predicted[REF].any() or not np.isfinite(markers[REF]).all():
            return None
        rv = np.asarray(rvec, float)
        if self.keys:
            R = _rodrigues(rv[None])[0]
            Rk = _rodrigues(np.array([k[2] for k in self.keys]))
            # angle between rotations: acos((trace(R^T Rk) - 1) / 2)
            tr = np.einsum("ij,kij->k", R, Rk)
            ang = np.arccos(np.clip((tr - 1) / 2, -1, 1))
            if ang.min() < self.spacing:
                return None
        elif np.linalg.norm(rv) < self.spacing:
            return None
        self.keys.append((np.array(markers, float), np.array(predicted, bool), rv.copy(),
                          np.array(tvec, float)))
        n = len(self.keys)
        if n in self.STAGES:
            self.model = self.solve()
            if n == self.STAGES[-1]:
                self.done = True
            return self.model
        return None

    # ------------------------------------------------------------------------------

    def solve(self) -> HeadModel:
        """Bundle adjustment over the key frames; the refined model."""
        from scipy.optimize import least_squares
        from scipy.sparse import lil_matrix

        base = self.base
        cam = base.camera
        rays = base.rays[REF]                         # (4, 3)
        d0 = base.average_depth[REF]                  # prior depths
        obs = np.array([k[0][REF] for k in self.keys])        # (K, 4, 2)
        K = len(self.keys)
        x0 = self._start(rays, d0, obs)
        sigma_px = 0.5
        w_prior = sigma_px / self.prior_mm
        mean0 = d0.mean()

        def residuals(x):
            d = x[:4]
            P = rays * d[:, None]                     # (4, 3)
            poses = x[4:].reshape(K, 6)
            R = _rodrigues(poses[:, :3])
            X = np.einsum("kij,nj->kni", R, P) + poses[:, None, 3:]
            u = cam.fx * X[..., 0] / X[..., 2] + cam.cx
            v = cam.fy * X[..., 1] / X[..., 2] + cam.cy
            r = np.stack([u, v], axis=-1) - obs
            return np.concatenate([r.ravel(), w_prior * (d - d0), [100.0 * (d.mean() - mean0)]])

        n_res = K * 8 + 5
        S = lil_matrix((n_res, 4 + 6 * K), dtype=int)
        for k in range(K):
            S[k * 8:(k + 1) * 8, :4] = 1
            S[k * 8:(k + 1) * 8, 4 + 6 * k: 10 + 6 * k] = 1
        S[K * 8:, :4] = 1
        sol = least_squares(residuals, x0, jac_sparsity=S, method="trf", x_scale="jac",
                            loss="soft_l1", f_scale=2.0, max_nfev=30)
        d = sol.x[:4]
        poses = sol.x[4:].reshape(K, 6)
        depth = base.average_depth.copy()
        depth[REF] = d
        model = base.with_depths(depth)
        depth[EXPR] = self._expression_depths(model, poses)
        self.solves += 1
        return base.with_depths(depth)

    def _start(self, rays, d0, obs):
        """Starting point of the adjustment: depths and key-frame poses (camera-origin form,
        ``X_now = R X + T``) of the best of several depth hypotheses.

        The forehead beads' depth relative to the cheekbones' decides the sign of the
        parallax a turn causes, and faces differ in it by centimetres; started on the wrong
        side, the adjustment stays there. So forehead-to-cheekbone offsets from -30 to +30 mm
        around the average (and the current model) are each tried with a global
        four-point pose per key frame (SQPnP), and the lowest reprojection error wins.
        """
        import cv2
        cam = self.base.camera
        Kc = cam.K
        cands = [d0 + np.array([-0.5, -0.5, 0.5, 0.5]) * off for off in np.arange(-30.0, 31.0, 7.5)]
        cands.append(self.model.depth[REF])
        best = None
        for d in cands:
            P = rays * d[:, None]
            poses, err = [], 0.0
            for o in obs:
                ok, rv, tv = cv2.solvePnP(P, o.reshape(-1, 1, 2), Kc, None, flags=cv2.SOLVEPNP_SQPNP)
                if not ok:
                    err = np.inf
                    break
                img, _ = cv2.projectPoints(P, rv, tv, Kc, None)
                err += float(((img.reshape(-1, 2) - o) ** 2).sum())
                poses.append(np.concatenate([rv.ravel(), tv.ravel()]))
            err += ((d - d0) / self.prior_mm).__pow__(2).sum() * 0.25
            if best is None or err < best[0]:
                best = (err, d, poses)
        return np.concatenate([best[1]] + best[2])

    def _expression_depths(self, model, poses):
        """Depth of each expression bead (along its calibration ray) that keeps it, rectified,
        nearest its neutral position over the key frames (robust: Cauchy weights)."""
        cam = model.camera
        R = _rodrigues(poses[:, :3])                  # (K, 3, 3)
        T = poses[:, 3:]                              # (K, 3)
        obs = np.array([k[0][EXPR] for k in self.keys])       # (K, 10, 2)
        pred = np.array([k[1][EXPR] for k in self.keys])
        rays = model.rays[EXPR]                       # (10, 3)
        nrm = model.normals[EXPR]
        neutral = cam.project(model.points[EXPR])     # (10, 2)
        base = model.average_depth[EXPR]
        offsets = np.arange(-40.0, 40.5, 1.0)         # mm along the ray
        d = base[None, :] + offsets[:, None]          # (m, 10)
        X = rays[None] * d[..., None]                 # (m, 10, 3)
        # current rays of the observations
        q = np.concatenate([(obs[..., 0:1] - cam.cx) / cam.fx, (obs[..., 1:2] - cam.cy) / cam.fy,
                            np.ones(obs.shape[:2] + (1,))], axis=-1)        # (K, 10, 3)
        # in the head frame: camera centre o_k = -R^T T, ray direction R^T q
        o = -np.einsum("kji,kj->ki", R, T)                                  # (K, 3)
        qd = np.einsum("kji,knj->kni", R, q)                                # (K, 10, 3)
        # plane through X (m, 10) with normal nrm (10): o + s qd with n.(o + s qd - X) = 0
        num = (nrm[None] * X).sum(-1)[None] - (o @ nrm.T)[:, None, :]       # (K, m, 10)
        den = (qd * nrm[None]).sum(-1)[:, None, :]                          # (K, 1, 10)
        s = num / den
        Y = o[:, None, None, :] + s[..., None] * qd[:, None, :, :]           # (K, m, 10, 3)
        img = np.stack([cam.fx * Y[..., 0] / Y[..., 2] + cam.cx,
                        cam.fy * Y[..., 1] / Y[..., 2] + cam.cy], axis=-1)
        e2 = ((img - neutral[None, None]) ** 2).sum(-1)                     # (K, m, 10)
        e2 = np.where(pred[:, None, :], np.nan, e2)
        # robust cost: Cauchy with a scale of a third of the bead's typical motion (px)
        c2 = np.nanmedian(e2[:, len(offsets) // 2], axis=0) + 1.0            # (10,)
        cost = np.nansum(np.log1p(e2 / c2[None, None]), axis=0)            # (m, 10)
        cost += (offsets[:, None] / self.prior_mm) ** 2 * 0.5
        j = np.argmin(cost, axis=0)
        # parabola through the best grid point and its neighbours
        jj = np.clip(j, 1, len(offsets) - 2)
        cols = np.arange(len(j))
        c0, c1, c2_ = cost[jj - 1, cols], cost[jj, cols], cost[jj + 1, cols]
        den2 = c0 - 2 * c1 + c2_
        frac = np.where(den2 > 1e-12, 0.5 * (c0 - c2_) / np.where(den2 > 1e-12, den2, 1), 0.0)
        return base + offsets[jj] + np.clip(frac, -1, 1)
