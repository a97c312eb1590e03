"""Labelling bead candidates as the 14 markers of a human face, or refusing to.

A point-distribution shape model of the adult population: the mean shape
``mu`` (14, 2) and the covariance of what is left after an affine alignment
(proportions, depth parallax under yaw and pitch, a mildly expressive neutral,
beads stuck on off their sites), learned from faces drawn by
:mod:`tracker_server.vision.anthropometry`. Labelling is a constrained fit of this
model to the candidates:

1. **Hypotheses.** Every ordered pair of candidates proposes a similarity for
   one of six symmetric marker pairs (brow tails, brow heads, brow middles,
   foreheads, cheekbones, mouth corners); the pair's left member must lie on
   the image left (roll within +/-``max_roll``). Under each, every marker has a
   population gate (the 99.9 % spread of that marker when faces are aligned on
   that pair); hypotheses are ranked by how many markers find a candidate.
2. **Fit.** The best few are refined: one-to-one assignment (Hungarian) on the
   markers' Mahalanobis distances, an affine fit of the model to the assigned
   candidates, again, until the labelling is stable.
3. **Confidence.** A complete labelling is accepted only if the affine keeps
   handedness (a positive determinant: a mirrored face is not a face), its
   rotation and anisotropy are within the population's, left-right and
   top-bottom order hold (left brow outer, middle, inner, then right inner,
   middle, outer; foreheads above brows above cheekbones above the mouth; top
   lip above bottom lip), and the whole shape's Mahalanobis distance is within
   the population's range. And it must be unambiguous: every other complete
   labelling (other hypotheses, and every labelling that gives one marker a
   different candidate) must fit worse by at least ``MARGIN``. Otherwise the
   answer is a refusal that says what is missing or what is ambiguous.

Coordinates are image ``(x, y)`` px; the model lives in units of the brow-outer
width with y down.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from protocol.layout import N_MARKERS, PERFORMER_GROUPS, PERFORMER_NAMES
from tracker_server.vision import anthropometry

ANCHORS = ((2, 7), (4, 5), (3, 6), (0, 1), (8, 9), (10, 11))
MODEL_SEED = 20011
MODEL_FACES = 10000
D2_QUANTILE = 0.999  # accepted whole-shape distance: this quantile of the population
D2_SLACK = 1.1
OUTLIER_QUANTILE = 0.995  # faces of the population that pass the leave-one/two-out tests
OUTLIER_SLACK = 1.0
MAX_INSIDE = 2  # other blobs allowed among a face's beads
MARGIN = 8.0  # d^2 by which the best labelling must beat any other (likelihood ratio e^4)
# Beads of a symmetric pair differ in radius by less than this; the brow-outer width is
# this many bead radii (population 17-40; blur and small beads widen it).
PAIR_SIZE_RATIO = 1.8
FACE_IN_RADII = (10.0, 80.0)
GATE_WIDE = 60.0  # the same, for completing a labelling that misses a few markers
GATE = 16.0  # per-marker Mahalanobis^2 for assignment (chi^2, 2 dof: p = 3e-4)
MEASUREMENT_PX = 0.6  # centroid noise of a detected bead, px
N_REFINE = 12  # distinct hypotheses refined
# What messages call each bead: the performer's own left and right (protocol.layout).
NAMES = tuple(f"bead at {name}" for name in PERFORMER_NAMES)
# (a, b): marker a lies left of marker b / above marker b, in the aligned model frame.
LEFT_OF = ((2, 3), (3, 4), (4, 5), (5, 6), (6, 7), (0, 1), (8, 9), (10, 12), (12, 11), (10, 13), (13, 11))
ABOVE = (
    (0, 3),
    (1, 6),
    (0, 8),
    (1, 9),
    (2, 8),
    (7, 9),
    (4, 12),
    (5, 12),
    (8, 10),
    (9, 11),
    (12, 13),
    (3, 12),
    (6, 12),
)


def _affine_fit(src, dst, w=None):
    """Least-squares affine (2, 3) with dst ~ A @ [src, 1]; src, dst (..., k, 2)."""
    M = np.concatenate([src, np.ones(src.shape[:-1] + (1,))], -1)
    if w is not None:
        M = M * w[..., None]
        dst = dst * w[..., None]
    MtM = np.swapaxes(M, -1, -2) @ M
    Mty = np.swapaxes(M, -1, -2) @ dst
    try:
        return np.swapaxes(np.linalg.solve(MtM, Mty), -1, -2)
    except np.linalg.LinAlgError:
        # points on one line (a row of dots on a shirt, one blob twice): the least-norm fit,
        # which fits no face and is refused like any other
        return np.swapaxes(np.linalg.pinv(MtM) @ Mty, -1, -2)


def _apply(A, p):
    return p @ A[..., :2].swapaxes(-1, -2) + A[..., None, :, 2]


@dataclass(frozen=True)
class ShapeModel:
    """The population's mean shape and spread (see the module docstring).

    Attributes
    ----------
    mean : ndarray, shape (14, 2)
    cov : ndarray, shape (28, 28)
        Covariance of the affine-aligned residual (x0, y0, x1, ...).
    d2_max : float
        Largest accepted whole-shape Mahalanobis distance.
    anisotropy_max : float
        Largest accepted log ratio of the alignment's singular values.
    loo_max : ndarray, shape (14,)
        Largest accepted leave-one-out distance per marker (see :func:`_leave_one_out`).
    l2o_max : ndarray, shape (91,)
        The same per pair of markers (:func:`_leave_two_out`).
    structure : ndarray, shape (2, k, 2)
        Lower and upper bounds of :func:`_structure` for the ``TRIPLES``.
    gates : dict
        Per anchor pair: per-marker gate radius (14,), model units.
    """

    mean: np.ndarray
    cov: np.ndarray
    d2_max: float
    anisotropy_max: float
    loo_max: np.ndarray
    l2o_max: np.ndarray
    structure: np.ndarray
    gates: dict = field(repr=False)

    @classmethod
    def learn(cls, faces_2d: np.ndarray) -> ShapeModel:
        """Learn from projected faces (n, 14, 2) (any scale, roll and position)."""
        X = np.asarray(faces_2d, float)
        mu = X[0] - X[0].mean(0)
        for _ in range(4):  # generalised affine Procrustes
            A = _affine_fit(X, np.broadcast_to(mu, X.shape))
            Y = _apply(A, X)
            mu = Y.mean(0)
            # keep the mean in brow-outer units: tails at (-0.5, 0) and (0.5, 0)
            S = _similarity_to(mu[[2, 7]], np.array([[-0.5, 0.0], [0.5, 0.0]]))
            mu = _apply(S, mu)
        A = _affine_fit(X, np.broadcast_to(mu, X.shape))
        R = (_apply(A, X) - mu).reshape(len(X), -1)
        cov = np.cov(R, rowvar=False)
        # thresholds at the measurement noise of a 100 px face (as label_face adds it)
        icov = np.linalg.inv(cov + np.eye(2 * N_MARKERS) * (1e-5 + 0.006**2))
        d2 = np.einsum("ni,ij,nj->n", R, icov, R)
        sv = np.linalg.svd(A[:, :, :2], compute_uv=False)
        aniso = np.log(sv[:, 0] / sv[:, 1])
        # leave-one-out: each marker against where the other 13 say it should be
        loo = _leave_one_out(R, icov)
        l2o = _leave_two_out(R, icov)
        gates = {}
        for a, b in ANCHORS:
            S = _similarity_batch(X[:, [a, b]], mu[[a, b]])
            d = np.linalg.norm(_apply(S, X) - mu, axis=-1)
            gates[(a, b)] = np.quantile(d, 0.999, axis=0) * 1.25 + 0.02
        st = _structure(X)
        lo, hi = st.min(0), st.max(0)
        structure = np.stack([lo - 0.15 * (hi - lo), hi + 0.15 * (hi - lo)])
        # One family of outlier tests: each marker's and pair's distance in units of its own
        # 99 % quantile, the largest of them allowed what 99.8 % of faces need.
        q1, q2 = np.quantile(loo, 0.99, axis=0), np.quantile(l2o, 0.99, axis=0)
        z = np.maximum((loo / q1).max(1), (l2o / q2).max(1))
        zmax = float(np.quantile(z, OUTLIER_QUANTILE)) * OUTLIER_SLACK
        return cls(
            mu,
            cov,
            float(np.quantile(d2, D2_QUANTILE) * D2_SLACK),
            float(aniso.max() * 1.1),
            q1 * zmax,
            q2 * zmax,
            structure,
            gates,
        )

    def icov(self, noise: float) -> np.ndarray:
        """Inverse covariance with isotropic measurement ``noise`` (model units) added."""
        return np.linalg.inv(self.cov + np.eye(2 * N_MARKERS) * (1e-5 + noise * noise))


def _leave_one_out(r, lam):
    """Each marker's squared Mahalanobis distance from its conditional mean given the others.

    For a Gaussian residual with precision ``lam`` the conditional of block k given the rest
    has precision ``lam_kk`` and its residual is ``lam_kk^-1 (lam r)_k``, so the distance is
    ``(lam r)_k^T lam_kk^-1 (lam r)_k``. One wrong marker among right ones stands out here
    far more than in the whole-shape distance.

    r : (..., 28) residuals; returns (..., 14).
    """
    u = (r @ lam).reshape(r.shape[:-1] + (N_MARKERS, 2))
    blocks = np.stack([lam[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] for k in range(N_MARKERS)])
    return np.einsum("...ki,kij,...kj->...k", u, np.linalg.inv(blocks), u)


# Local structure: marker c in the frame of the segment a -> b (along, across), each within
# the population's range. Similarity-invariant, so no fit can hide a bead in the wrong place.
TRIPLES = (
    (2, 4, 3),
    (7, 5, 6),
    (10, 11, 12),
    (10, 11, 13),
    (2, 3, 0),
    (7, 6, 1),
    (2, 10, 8),
    (7, 11, 9),
    (8, 9, 10),
    (8, 9, 11),
    (4, 5, 12),
    (12, 13, 10),
    (12, 13, 11),
    (3, 6, 0),
    (3, 6, 1),
)
_TA, _TB, _TC = (np.array(t) for t in zip(*TRIPLES))


def _structure(x):
    """(along, across) of each triple's c on a -> b, for shapes (..., 14, 2) -> (..., k, 2)."""
    a, b, c = x[..., _TA, :], x[..., _TB, :], x[..., _TC, :]
    ab, ac = b - a, c - a
    n2 = (ab**2).sum(-1)
    along = (ab * ac).sum(-1) / n2
    across = (ab[..., 0] * ac[..., 1] - ab[..., 1] * ac[..., 0]) / n2
    return np.stack([along, across], -1)


_PAIRS = np.array([(a, b) for a in range(N_MARKERS) for b in range(a + 1, N_MARKERS)])
_PAIR_DIMS = np.stack([2 * _PAIRS[:, 0], 2 * _PAIRS[:, 0] + 1, 2 * _PAIRS[:, 1], 2 * _PAIRS[:, 1] + 1], 1)


def _leave_two_out(r, lam):
    """As :func:`_leave_one_out` for every pair of markers (two wrong markers that shift
    together, e.g. a stray blob taking one label and pushing a bead to its neighbour's).

    r : (..., 28); returns (..., 91) in the order of ``_PAIRS``.
    """
    u = r @ lam
    uu = u[..., _PAIR_DIMS]  # (..., 91, 4)
    blocks = lam[_PAIR_DIMS[:, :, None], _PAIR_DIMS[:, None, :]]  # (91, 4, 4)
    return np.einsum("...pi,pij,...pj->...p", uu, np.linalg.inv(blocks), uu)


def _similarity_to(src2, dst2):
    """Similarity (2, 3) mapping the two points src2 onto dst2."""
    return _similarity_batch(src2[None], dst2)[0]


def _similarity_batch(src2, dst2):
    """Similarities (n, 2, 3) mapping point pairs src2 onto dst2, each (n, 2, 2) or (2, 2)."""
    src2, dst2 = np.asarray(src2, float), np.asarray(dst2, float)
    zs = src2[..., 0] + 1j * src2[..., 1]
    zd = dst2[..., 0] + 1j * dst2[..., 1]
    a = (zd[..., 1] - zd[..., 0]) / (zs[..., 1] - zs[..., 0])
    b = zd[..., 0] - a * zs[..., 0]
    a, b = np.broadcast_arrays(np.atleast_1d(a), np.atleast_1d(b))
    A = np.empty((len(a), 2, 3))
    A[:, 0, 0], A[:, 0, 1], A[:, 0, 2] = a.real, -a.imag, b.real
    A[:, 1, 0], A[:, 1, 1], A[:, 1, 2] = a.imag, a.real, b.imag
    return A


@lru_cache(maxsize=1)
def population_model() -> ShapeModel:
    """The shape model of adult faces (learned once, deterministically)."""
    rng = np.random.default_rng(MODEL_SEED)
    faces = anthropometry.sample(rng, MODEL_FACES, anthropometry.PoseRange(22.0, 22.0, 30.0))
    return ShapeModel.learn(anthropometry.project(faces))


@dataclass(frozen=True)
class FaceLabelling:
    """The answer of :func:`label_face`.

    Attributes
    ----------
    index : ndarray, shape (14,), int
        Candidate row per marker, -1 where none; all -1 when refused as ambiguous
        or implausible.
    n_candidates : int
    confident : bool
        True only for a complete labelling that passed every test.
    reason : str
        Why not confident ("" when confident).
    d2 : float
        Whole-shape Mahalanobis distance of the labelling (inf when incomplete).
    margin : float
        d^2 of the best other complete labelling minus ``d2`` (inf when none).
    partial : ndarray, shape (14,), int
        Best partial labelling (for messages and colour learning), -1 where none.
    """

    index: np.ndarray
    n_candidates: int
    confident: bool
    reason: str
    d2: float = np.inf
    margin: float = np.inf
    partial: np.ndarray | None = None

    @property
    def complete(self) -> bool:
        return self.confident


def describe_missing(index, n_candidates) -> str:
    """``"found 11 of 14 markers; none near your mouth corners"`` for a partial labelling."""
    missing = set(np.flatnonzero(np.asarray(index) < 0).tolist())
    found = N_MARKERS - len(missing)
    parts = []
    for members, name in PERFORMER_GROUPS:
        gone = [m for m in members if m in missing]
        if len(gone) == len(members):
            parts.append(f"none near {name}")
        elif gone:
            parts.append("no bead at " + " or ".join(PERFORMER_NAMES[m] for m in gone))
    extra = n_candidates - found
    msg = f"found {found} of {N_MARKERS} markers"
    if parts:
        msg += "; " + ", ".join(parts)
    if extra > 0:
        msg += f" ({extra} other bead-coloured blob{'s' if extra > 1 else ''} ignored)"
    return msg


class _Fit:
    """One refined hypothesis."""

    __slots__ = ("index", "A", "d2", "cost")

    def __init__(self, index, A, d2, cost):
        self.index, self.A, self.d2, self.cost = index, A, d2, cost


def label_face(
    points,
    radii=None,
    *,
    model: ShapeModel | None = None,
    max_roll_deg: float = 45.0,
    min_face_px: float = 20.0,
    measurement_px: float = MEASUREMENT_PX,
) -> FaceLabelling:
    """Label candidate bead centres as the 14 markers of an adult face, or refuse.

    Parameters
    ----------
    points : ndarray, shape (n, 2)
        Candidate centres ``(x, y)``, px.
    radii : ndarray, shape (n,), optional
        Candidate radii, px. When given, a pair of candidates anchors a hypothesis only if
        the two are of a size and the face they imply is 10-80 bead radii wide.
    model : ShapeModel, optional
        Default: :func:`population_model`.
    max_roll_deg : float
        Largest in-plane rotation of the face considered.
    min_face_px : float
        Smallest brow-outer width considered, px.
    measurement_px : float
        Centroid noise of the candidates, px.

    Returns
    -------
    FaceLabelling
        ``confident`` only when complete, plausible and unambiguous.
    """
    m = model or population_model()
    p = np.asarray(points, float).reshape(-1, 2)
    n = len(p)
    empty = np.full(N_MARKERS, -1)
    if n < 2 or not np.isfinite(p).all():
        return FaceLabelling(empty, n, False, describe_missing(empty, n), partial=empty)
    rad = None if radii is None else np.asarray(radii, float).reshape(-1)
    hyps = _hypotheses(p, m, max_roll_deg, min_face_px, rad)
    fits = []
    seen = set()
    starts = set()
    for A0, gate in hyps:
        q = _apply(A0, p)
        start, _ = _assign(np.linalg.norm(q[None] - m.mean[:, None], axis=-1) / gate[:, None], 1.0)
        skey = tuple(start.tolist())
        if skey in starts:
            continue
        starts.add(skey)
        if len(starts) > N_REFINE:
            break
        f = _refine(p, m, A0, gate, measurement_px)
        key = tuple(f.index.tolist())
        if key in seen:
            continue
        seen.add(key)
        fits.append(f)
    if not fits:
        return FaceLabelling(empty, n, False, describe_missing(empty, n), partial=empty)
    complete = [f for f in fits if (f.index >= 0).all()]
    partial = max(fits, key=lambda f: ((f.index >= 0).sum(), -f.cost)).index
    if not complete:
        return FaceLabelling(empty, n, False, describe_missing(partial, n), partial=partial)
    best = min(complete, key=lambda f: f.d2)
    why = _implausible(p, m, best, max_roll_deg) or _crowded(p, best.index)
    if why:
        return FaceLabelling(empty, n, False, why, d2=best.d2, partial=best.index)
    # Ambiguity: other hypotheses' complete labellings, and every labelling one swap or one
    # substitution away (the search also moves to any of them that fits better).
    best, rival = _local_search(p, m, best, measurement_px, max_roll_deg)
    key = tuple(best.index.tolist())
    others = [
        f.d2 for f in complete if tuple(f.index.tolist()) != key and not _implausible(p, m, f, max_roll_deg)
    ]
    others.append(rival)
    margin = min(others) - best.d2
    if margin < MARGIN:
        return FaceLabelling(
            empty,
            n,
            False,
            "ambiguous: more than one way to label the beads fits a face "
            f"({n - N_MARKERS} bead-coloured blob{'s' if n - N_MARKERS != 1 else ''} "
            "besides the 14 beads); move bead-coloured things out of view",
            d2=best.d2,
            margin=margin,
            partial=best.index,
        )
    return FaceLabelling(best.index.copy(), n, True, "", d2=best.d2, margin=margin, partial=best.index)


def _hypotheses(p, m: ShapeModel, max_roll_deg, min_face_px, radii=None):
    """Initial similarities (model -> image) with their gates, best first."""
    n = len(p)
    ii, jj = np.nonzero(~np.eye(n, dtype=bool))
    out = []
    mu = m.mean
    tree = cKDTree(p)
    for a, b in ANCHORS:
        d_model = mu[b] - mu[a]
        v = p[jj] - p[ii]
        # roll: the pair's direction against the model's
        ang = np.degrees(np.arctan2(v[:, 1], v[:, 0]) - np.arctan2(d_model[1], d_model[0]))
        ang = (ang + 180) % 360 - 180
        scale = np.hypot(v[:, 0], v[:, 1]) / np.hypot(*d_model)
        ok = (np.abs(ang) <= max_roll_deg + 10) & (scale >= min_face_px)
        if radii is not None:
            ri, rj = radii[ii], radii[jj]
            rm = 0.5 * (ri + rj)
            ok &= (
                (np.maximum(ri, rj) <= PAIR_SIZE_RATIO * np.minimum(ri, rj))
                & (scale >= FACE_IN_RADII[0] * rm)
                & (scale <= FACE_IN_RADII[1] * rm)
            )
        if not ok.any():
            continue
        pair = np.stack([p[ii[ok]], p[jj[ok]]], 1)
        T = _similarity_batch(mu[[a, b]], pair)  # model -> image
        pred = _apply(T, mu[None])  # (h, 14, 2)
        dist, _ = tree.query(pred.reshape(-1, 2))  # nearest candidate, px
        g = m.gates[(a, b)]
        rmin = dist.reshape(len(pair), N_MARKERS) / scale[ok][:, None] / g[None, :]
        inl = rmin < 1
        score = inl.sum(1) - 0.5 * np.where(inl, rmin, 1).sum(1)
        top = np.argsort(-score)[:N_REFINE]
        S = _similarity_batch(pair[top], mu[[a, b]])  # image -> model
        out.append([(S[k], g) for k in range(len(top))])
    # round-robin over the anchor pairs: each pair's best hypotheses get refined
    return [h for rank in itertools.zip_longest(*out) for h in rank if h is not None]


def _assign(cost, gate):
    c = np.where(cost < gate, cost, 1e6)
    r, k = linear_sum_assignment(c)
    idx = np.full(N_MARKERS, -1)
    keep = c[r, k] < 1e6
    idx[r[keep]] = k[keep]
    return idx, float(c[r[keep], k[keep]].sum())


def _marginals(m: ShapeModel, noise):
    key = ("marginal", id(m), round(noise, 4))
    v = _ICOV.get(key)
    if v is None:
        if len(_ICOV) > 256:
            _ICOV.clear()
        v = _ICOV[key] = _marginals_of(m, round(noise, 4))
    return v


def _marginals_of(m: ShapeModel, noise):
    C = m.cov + np.eye(2 * N_MARKERS) * (1e-5 + noise * noise)
    blocks = np.stack([C[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] for k in range(N_MARKERS)])
    return np.linalg.inv(blocks)


def _refine(p, m: ShapeModel, S, gate, measurement_px) -> _Fit:
    """Assign and fit from an initial image -> model similarity ``S``."""
    mu = m.mean
    q = _apply(S, p)
    d = np.linalg.norm(q[None] - mu[:, None], axis=-1) / gate[:, None]
    idx, cost = _assign(d, 1.0)
    A = S
    prev = None
    for _ in range(4):
        ok = idx >= 0
        if ok.sum() < 4:
            break
        A = _affine_fit(p[idx[ok]], mu[ok])  # image -> model
        scale = np.sqrt(abs(np.linalg.det(A[:, :2])))
        noise = measurement_px * scale
        Minv = _marginals(m, noise)
        r = _apply(A, p)[None] - mu[:, None]  # (14, n, 2)
        d2 = np.einsum("kni,kij,knj->kn", r, Minv, r)
        idx, cost = _assign(d2, GATE)
        key = tuple(idx.tolist())
        if key == prev:
            if not (idx >= 0).all():
                # an unusual face: let the missing markers look further (the whole-shape
                # test and the ambiguity margin still decide)
                wide, wcost = _assign(d2, GATE_WIDE)
                if (wide >= 0).all():
                    idx, cost = wide, wcost
            break
        prev = key
    return _Fit(idx, A, _shape_d2(p, m, idx, measurement_px), cost)


def _shape_d2(p, m: ShapeModel, idx, measurement_px):
    if (idx < 0).any():
        return np.inf
    A = _affine_fit(p[idx], m.mean)
    scale = np.sqrt(abs(np.linalg.det(A[:, :2])))
    r = (_apply(A, p[idx]) - m.mean).ravel()
    return float(r @ _icov_cached(m, round(measurement_px * scale, 4)) @ r)


_ICOV: dict = {}


def _icov_cached(m: ShapeModel, noise):
    key = (id(m), noise)
    v = _ICOV.get(key)
    if v is None:
        if len(_ICOV) > 256:
            _ICOV.clear()
        v = _ICOV[key] = m.icov(noise)
    return v


def _implausible(p, m: ShapeModel, f: _Fit, max_roll_deg) -> str:
    """Why a complete labelling is not a face ("" if it is)."""
    idx = f.index
    if not np.isfinite(f.d2) or f.d2 > m.d2_max:
        return (
            "the beads do not form a face (the 14 found fit no adult face's proportions); "
            "face the camera with a relaxed face"
        )
    Af = _affine_fit(p[idx], m.mean)
    noise = MEASUREMENT_PX * np.sqrt(abs(np.linalg.det(Af[:, :2])))
    r = (_apply(Af, p[idx]) - m.mean).ravel()
    loo = _leave_one_out(r, _icov_cached(m, round(noise, 4)))
    worst = int(np.argmax(loo / m.loo_max))
    if loo[worst] > m.loo_max[worst]:
        return (
            f"the {NAMES[worst]} is not where the other beads put it; is that bead "
            "missing and something bead-coloured near it?"
        )
    l2o = _leave_two_out(r, _icov_cached(m, round(noise, 4)))
    worst = int(np.argmax(l2o / m.l2o_max))
    if l2o[worst] > m.l2o_max[worst]:
        a, b = _PAIRS[worst]
        return (
            f"the {NAMES[a]} and the {NAMES[b]} are not where the other beads put them; "
            "is a bead missing and something bead-coloured near it?"
        )
    st = _structure(p[idx])
    bad = np.flatnonzero(((st < m.structure[0]) | (st > m.structure[1])).any(-1))
    if len(bad):
        a, b, c = TRIPLES[bad[0]]
        return (
            f"the beads are not in a face's order (the {NAMES[c]} is out of place against "
            f"the {NAMES[a]} and the {NAMES[b]})"
        )
    A = _affine_fit(m.mean, p[idx])  # model -> image
    L = A[:, :2]
    if np.linalg.det(L) <= 0:
        return "the beads form a mirrored face"
    u, s, vt = np.linalg.svd(L)
    if np.log(s[0] / s[1]) > m.anisotropy_max:
        return "the face is turned too far from the camera; face the camera"
    R = u @ vt
    roll = np.degrees(np.arctan2(R[1, 0], R[0, 0]))
    if abs(roll) > max_roll_deg:
        return f"the head is tilted {abs(roll):.0f} degrees; hold it upright"
    q = _apply(_affine_fit(p[idx], m.mean), p[idx])
    for a, b in LEFT_OF:
        if q[a, 0] >= q[b, 0]:
            return f"the beads are not in a face's order (the {NAMES[a]} is not image-left of the {NAMES[b]})"
    for a, b in ABOVE:
        if q[a, 1] >= q[b, 1]:
            return f"the beads are not in a face's order (the {NAMES[a]} is not above the {NAMES[b]})"
    return ""


def _crowded(p, idx) -> str:
    """A face has no more than ``MAX_INSIDE`` other bead-coloured blobs between its beads; a
    labelling picked out of a crowd of blobs (a dotted pattern) is a guess."""
    others = np.setdiff1d(np.arange(len(p)), idx)
    if len(others) <= MAX_INSIDE:
        return ""
    hull = cv2.convexHull(p[idx].astype(np.float32))
    inside = sum(cv2.pointPolygonTest(hull, (float(x), float(y)), False) >= 0 for x, y in p[others])
    if inside > MAX_INSIDE:
        return (
            f"{inside} other bead-coloured blobs lie among the beads; the beads cannot be told "
            "apart from them (move bead-coloured things away from the face)"
        )
    return ""


def _neighbours(idx, n):
    """Labellings (k, 14) one step from ``idx``: two markers swapped, or one marker given
    another candidate (one not used by ``idx``)."""
    out = []
    for a in range(N_MARKERS):
        for b in range(a + 1, N_MARKERS):
            j = idx.copy()
            j[a], j[b] = idx[b], idx[a]
            out.append(j)
    free = np.setdiff1d(np.arange(n), idx)
    for a in range(N_MARKERS):
        for c in free:
            j = idx.copy()
            j[a] = c
            out.append(j)
    return np.array(out)


def _batch_d2(p, m: ShapeModel, idx, icov):
    src = p[idx]  # (k, 14, 2)
    A = _affine_fit(src, np.broadcast_to(m.mean, src.shape))
    r = (_apply(A, src) - m.mean).reshape(len(idx), -1)
    return np.einsum("ki,ij,kj->k", r, icov, r)


def _local_search(p, m: ShapeModel, best: _Fit, measurement_px, max_roll_deg):
    """Improve ``best`` by single swaps and substitutions while the fit gets better; return
    the final fit and the d^2 of its best plausible neighbour (inf if none)."""
    n = len(p)
    A = _affine_fit(p[best.index], m.mean)
    icov = _icov_cached(m, round(measurement_px * np.sqrt(abs(np.linalg.det(A[:, :2]))), 4))
    for _ in range(6):
        nb = _neighbours(best.index, n)
        d2 = _batch_d2(p, m, nb, icov)
        improved = False
        rival = np.inf
        for k in np.argsort(d2):
            if d2[k] >= best.d2 + MARGIN:
                break
            f = _Fit(nb[k], best.A, float(d2[k]), 0.0)
            if _implausible(p, m, f, max_roll_deg):
                continue
            if d2[k] < best.d2:
                best = _Fit(nb[k], _affine_fit(p[nb[k]], m.mean), _shape_d2(p, m, nb[k], measurement_px), 0.0)
                improved = True
            else:
                rival = float(d2[k])
            break
        if not improved:
            return best, rival
    return best, rival
