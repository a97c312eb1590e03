"""Frame-to-frame tracking of the 14 labelled markers.

Per frame: the reference markers are searched first, each in a small region
around where their motion predicts them. If one is lost the frame is dropped
(the caller re-initialises after too many in a row). Their positions give the
rectifying homography, and the current head motion places the regions of the
eyebrows and the mouth around where their markers were (in rectified, head-free
coordinates) moved by the current head pose. Each region is sampled in passes
of increasing density that never revisit a pixel, until enough good matches are
found (finishing the pass). Markers are labelled within a feature by minimum
cost assignment against their expected positions; a lost expression marker is
predicted at its last rectified position (the expression it last showed) moved
by the current head motion.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from protocol.layout import N_MARKERS, REFERENCE, REFERENCE_QUAD
from protocol.layout import PERFORMER_NAMES as NAMES
from tracker_server.vision import kernels, rectification
from tracker_server.vision.calibration import Calibration
from tracker_server.vision.rectification import DegenerateQuad
from tracker_server.vision.search_regions import FEATURES, separate
from tracker_server.vision.segmentation import (
    MIN_STRENGTH,
    Blobs,
    ColourBounds,
    bead_radii,
    grow,
    quality,
    refine_centres,
    sample_pass,
)

REF = np.array(REFERENCE)
# Largest misfit of a reference marker to a similarity of the calibration's four, as a
# fraction of the forehead width, each fitted to the other three (a +/-25 degree turn
# gives up to 0.2)
MAX_REF_RESIDUAL = 0.3
# (a, b, axis, margin): in the calibration frame, b - a along axis stays above margin
# times its neutral value: brows left to right, mouth corners outside the lips, the top
# lip above the bottom lip
_ORDER_PAIRS = (
    (2, 3, 0, 0.35),
    (3, 4, 0, 0.35),
    (5, 6, 0, 0.35),
    (6, 7, 0, 0.35),
    (10, 12, 0, 0.2),
    (12, 11, 0, 0.2),
    (10, 13, 0, 0.2),
    (13, 11, 0, 0.2),
    (12, 13, 1, 0.4),
)
_PA, _PB, _PX = (np.array([p[i] for p in _ORDER_PAIRS]) for i in range(3))
_PM = np.array([p[3] for p in _ORDER_PAIRS])
_NONE = np.zeros(0, int)


def layout_residual(neutral, current) -> np.ndarray:
    """Misfit of each point (k,) to the least-squares similarity from ``neutral`` (k, 2) to
    ``current`` (k, 2) fitted to the other points (so one wrong point cannot hide by pulling
    the fit), in units of the mapped distance between the first two points."""
    zs = [complex(x, y) for x, y in neutral.tolist()]  # a handful of points: plain Python
    zd = [complex(x, y) for x, y in current.tolist()]
    k = len(zs)
    out = []
    for i in range(k):
        s_, d_ = zs[:i] + zs[i + 1 :], zd[:i] + zd[i + 1 :]
        ms, md = sum(s_) / (k - 1), sum(d_) / (k - 1)
        num = sum((s - ms).conjugate() * (d - md) for s, d in zip(s_, d_))
        den = sum(abs(s - ms) ** 2 for s in s_)
        a = num / den if den > 0 else 0j
        scale = max(abs(a) * abs(zs[0] - zs[1]), 1e-9)
        out.append(abs(a * (zs[i] - ms) + md - zd[i]) / scale)
    return np.array(out)


_BROW = [False] * 4 + [True, True, False]  # search-region order of FEATURES
_NEED = [len(ms) for _, ms in FEATURES]
_K4 = np.arange(4)
# expression markers in feature order, with their feature (search-region) index
_EXPR = np.array([m for _, ms in FEATURES[4:] for m in ms])
_EXPR_FEAT = np.array([f for f, (_, ms) in enumerate(FEATURES) if f >= 4 for _ in ms])
_SAME_FEAT = (_EXPR_FEAT[:, None] == _EXPR_FEAT[None, :]) & ~np.eye(len(_EXPR), dtype=bool)
_OTHER_FEAT = ~_SAME_FEAT
_EXPR_STARTS = np.cumsum([0] + [len(ms) for _, ms in FEATURES[4:]])[:-1]
# (feature, slot) of every marker, layout order
_SLOT_F = np.empty(N_MARKERS, int)
_SLOT_K = np.empty(N_MARKERS, int)
for _f, (_, _ms) in enumerate(FEATURES):
    for _k, _m in enumerate(_ms):
        _SLOT_F[_m], _SLOT_K[_m] = _f, _k
# (now, ahead) point rows of each feature, for one reduceat over all features
_ORDER = np.concatenate([np.r_[list(ms), [m + N_MARKERS for m in ms]] for _, ms in FEATURES])
_STARTS = np.cumsum([0] + [2 * len(ms) for _, ms in FEATURES])[:-1]
# what tracking a frame changes, which :meth:`MarkerTracker.snapshot` keeps
_STATE = (
    "last",
    "prev_ref",
    "last_rect",
    "prev_rect",
    "last_H",
    "last_Hinv",
    "last_pred",
    "prev_pred",
    "drops",
    "searched",
)

Rect = tuple[int, int, int, int]


@dataclass(frozen=True)
class RegionRequest:
    """The parts of the next frame the tracker will read, for a decoder that decodes only those.

    Attributes
    ----------
    areas : tuple of (x0, y0, x1, y1)
        Image px, clipped to the frame: the last frame's searched rectangles grown by how
        far region growing reads past a seed and by the head's recent motion. Empty when
        no search is known yet (decode the whole frame).
    """

    areas: tuple[Rect, ...]


@dataclass
class TrackResult:
    """One frame's tracking outcome.

    Attributes
    ----------
    status : str
        ``"tracked"`` or ``"dropped"``.
    markers : ndarray, shape (14, 2)
        Image positions, NaN where unknown.
    predicted : ndarray of bool, shape (14,)
    rectified : ndarray, shape (14, 2) or None
        Positions mapped into the calibration frame (head motion removed).
    H : ndarray, shape (3, 3) or None
        Current -> calibration homography.
    reason : str
    regions : list of (x0, y0, x1, y1)
        Search regions in FEATURES order (for debug drawing).
    """

    status: str
    markers: np.ndarray
    predicted: np.ndarray
    rectified: np.ndarray | None = None
    H: np.ndarray | None = None
    reason: str = ""
    regions: list = field(default_factory=list)


def pass_strides(min_extent: float) -> list[int]:
    """Strides from the coarsest that still hits every bead down to 1 (finest pass)."""
    s0 = 1
    while s0 * 2 <= max(1.0, 0.6 * min_extent):
        s0 *= 2
    out = []
    while s0 >= 1:
        out.append(s0)
        s0 //= 2
    return out


class MarkerTracker:
    """Tracks labelled markers from a calibration.

    Parameters
    ----------
    cal : Calibration
    bounds : ColourBounds
    size : (w, h)
    min_quality : float
    axis : ndarray (3,), optional
        Colour axis of the beads (:func:`segmentation.colour_axis`): measured
        centres are refined from the beads' own colour. None: threshold centroids.
    compiled : bool, optional
        Use the compiled kernels (:mod:`kernels`); None: whenever numba is there.
    """

    def __init__(
        self, cal: Calibration, bounds: ColourBounds, size, min_quality=0.25, axis=None, compiled=None
    ):
        self.cal = cal
        self.axis = None if axis is None else np.asarray(axis, np.float32)
        self.radii = bead_radii(cal.extent).astype(np.float32)  # px
        self.bounds = bounds
        self.size = tuple(size)
        self.min_quality = min_quality
        ext = cal.extent.max(axis=1)
        self._ref_jump = 0.5 * float(ext[REF].min())  # px off the predicted motion: check the layout
        self.diameter = ext  # (14,) bead size, px
        dmax = float(ext.max())
        self.step = max(1, int(math.ceil(dmax / 20.0)))
        self.strides = pass_strides(float(ext.min()))
        # a seed is the passing sample nearest its cluster's middle, so within about half a
        # stride of the bead's centre: the window holds the bead plus a stride and a margin
        self.window = int(math.ceil(dmax / self.step) + math.ceil(self.strides[0] / self.step) + 3) | 1
        # whole-image searches (re-acquisition) seed anywhere in a bead: twice its size
        self.search_window = int(2 * math.ceil(dmax / self.step) + 5) | 1
        self.maxima = np.nan_to_num(cal.metrics.maxima())  # (14, 2), 0 for reference markers
        self._half2 = np.concatenate([ext, ext])[:, None] / 2
        self._feature_diameter = np.array([ext[list(ms)].max() for _, ms in FEATURES[4:]])
        self._areas = np.array(
            [cal.area[m] for m in REFERENCE]
            + [float(np.median(cal.area[list(ms)])) for _, ms in FEATURES[4:]]
        )
        # per-frame constants of the calibration: search margins at slack 1, the layout gates
        self._ref_margin = 0.6 * ext[REF] + 3
        self._feat_margin = 0.5 * self._feature_diameter + 3
        self._replan_dev = 0.3 * float(self._feat_margin.min())
        self._neutral_expr = cal.neutral[_EXPR]
        self._far = 1.5 * self.maxima[_EXPR] + 2.0
        self._order_min = _PM * (cal.neutral[_PB, _PX] - cal.neutral[_PA, _PX])
        self.searched: list = []  # every rectangle searched in the last frame (partial decoding)
        # the compiled search and refinement (kernels.py), when numba is there
        self.compiled = kernels.AVAILABLE if compiled is None else compiled and kernels.AVAILABLE
        # the search's constants of this calibration (kernels.search's lattice)
        self._lattice = kernels.Lattice(
            np.array(self.strides, np.int64),
            kernels.pack_bounds(bounds),
            kernels.pack_bounds(bounds.growing),
            int(self.window),
            int(self.step),
            float(min_quality),
        )
        self._steady: kernels.SteadyConstants | None = None  # kernels.track_steady's, made on first use
        # the compiled kernels note whether they read a pixel outside ``decoded`` (the
        # rectangles of a frame decoded in part that are right; the whole image otherwise)
        self.whole = np.array([[0, 0, self.size[0], self.size[1]]], np.int64)
        self.decoded = self.whole
        self._outside = np.zeros(1, np.bool_)
        # optional ``f(markers (14, 2), k) -> (x, y) or None``: where lost reference bead k is
        # (the head model's prediction from the other three); None drops such frames
        self.predict_reference: Callable[[np.ndarray, int], np.ndarray | None] | None = None
        self.reset(cal.neutral)

    # -- what a frame decoded in part must hold --------------------------------------

    def reach(self) -> int:
        """Pixels beyond a searched rectangle that region growing may read."""
        return (self.window // 2 + 2) * self.step

    def usual_reach(self) -> int:
        """Pixels beyond a searched rectangle that region growing usually reads: a bead lies
        inside its region with a margin, so a window grown from its seed seldom reaches as
        far as one grown from a seed on the region's edge would. The compiled tracker says
        when a frame read beyond what was decoded (:attr:`read_outside`)."""
        return (self.window // 4 + 2) * self.step

    def region_request(self) -> RegionRequest:
        """Where the next frame will be read: where the last one was searched, grown by the
        reach of region growing and the head's recent motion. The compiled tracker checks
        each pixel window it reads against what was decoded, so the areas need only hold
        what it usually reads (:meth:`usual_reach`); the array version's must hold the
        farthest a window may reach (:meth:`reach`)."""
        speed = 0.0
        if self.prev_ref is not None:
            speed = float(np.abs(self.last[REF] - self.prev_ref).max())
        m = (self.usual_reach() if self.compiled else self.reach()) + 2 + 2 * speed
        w, h = self.size
        return RegionRequest(
            tuple(
                (max(0, int(x0 - m)), max(0, int(y0 - m)), min(w, int(x1 + m)), min(h, int(y1 + m)))
                for x0, y0, x1, y1 in self.searched
                if x1 > x0 and y1 > y0
            )
        )

    def track_decoded(self, image, valid: list[Rect]) -> TrackResult | None:
        """:meth:`track` on a frame whose pixels are right only inside the rectangles
        ``valid`` (x0, y0, x1, y1); None, with the state as it was, when tracking read
        beyond them (then track the whole frame: the result is always a full decode's)."""
        state = self.snapshot()
        checked = self.compiled
        if checked:  # the kernels check every read against what was decoded
            self.decoded = np.array(valid, np.int64).reshape(-1, 4)
        try:
            result = self.track(image)
        finally:
            if checked:
                self.decoded = self.whole
        if not self.read_outside if checked else self._covered(valid):
            return result
        self.restore(state)
        return None

    def _covered(self, valid: list[Rect]) -> bool:
        """Does ``valid`` hold every searched rectangle with the farthest region growing reads?"""
        w, h = self.size
        r = self.reach()
        for x0, y0, x1, y1 in self.searched:
            if x1 <= x0 or y1 <= y0:
                continue
            a0, b0, a1, b1 = max(0, x0 - r), max(0, y0 - r), min(w, x1 + r), min(h, y1 + r)
            if not any(v[0] <= a0 and v[1] <= b0 and a1 <= v[2] and b1 <= v[3] for v in valid):
                return False
        return True

    def snapshot(self) -> dict[str, Any]:
        """The state tracking a frame changes, for :meth:`restore`."""
        return {k: getattr(self, k) for k in _STATE}

    def restore(self, state: dict[str, Any]) -> None:
        """Go back to a :meth:`snapshot` (the frame since is as if never tracked)."""
        for k in _STATE:
            setattr(self, k, state[k])

    def reset(self, positions, H=None, predicted=None):
        """Restart from known image positions (14, 2) (calibration or re-acquisition);
        ``predicted`` (14,) marks positions that are estimates, not measurements."""
        self.last = np.array(positions, float)
        self.prev_ref = None
        if H is None:
            H = np.eye(3)
        self.last_rect = rectification.apply(H, self.last)
        pred = np.zeros(N_MARKERS, bool) if predicted is None else np.asarray(predicted, bool)
        self.last_rect[pred] = self.cal.neutral[pred]
        self.prev_rect = None
        self.last_H = H
        self.last_Hinv = rectification.invert(H)
        self.last_pred = pred
        self.prev_pred = pred
        self.drops = 0

    # -- searching -----------------------------------------------------------------

    def _search(self, image, rects, expected, need, areas, sigmas, brow):
        """Sampled search of several regions at once.

        Parameters
        ----------
        rects : list of [x0, y0, x1, y1]
        expected : ndarray, shape (n, k, 2)
            Where each region's markers are expected (unused slots far away).
        need : list of int
            Good matches wanted per region.
        areas, sigmas : list of float
            Expected bead area and distance tolerance per region.
        brow : list of bool
            Exclude found markers' whole horizontal extent from later passes.

        Returns
        -------
        blobs : Blobs
            Every candidate found.
        owner : ndarray (n,), int
            Region of each candidate.
        q : ndarray (n,)
            Quality of match, distance to the expected position included.
        """
        self.searched.extend(rects)
        if self.compiled:
            found = self._search_compiled(image, rects, expected, need, areas, sigmas, brow)
            if found is not None:
                return found
        n = len(rects)
        exp_pts = expected
        areas = np.asarray(areas, float)
        sigmas = np.asarray(sigmas, float)
        brow = np.asarray(brow, bool)
        need = np.asarray(need)
        blobs, own, q = Blobs.empty(), np.zeros(0, int), np.zeros(0)
        active = np.array(
            [i for i in range(n) if rects[i][2] > rects[i][0] and rects[i][3] > rects[i][1]], int
        )
        first = True
        minq = self.min_quality
        for s in self.strides:
            if len(q):
                count = np.bincount(own[q >= minq], minlength=n)
                act = active[count[active] < need[active]]
                if not len(act):
                    break
            else:
                act = active
            hits, o, _ = sample_pass(image, self.bounds, [rects[i] for i in act], s, first)
            first = False
            if not len(hits):
                continue
            o = act[o]
            if len(blobs):  # never seed inside what is found; brows: not in its columns either
                b = blobs.box
                hx, hy = hits[:, 0, None], hits[:, 1, None]
                inside = (
                    (hx >= b[:, 0])
                    & (hx < b[:, 2])
                    & (brow[own][None, :] | ((hy >= b[:, 1]) & (hy < b[:, 3])))
                    & (o[:, None] == own[None, :])
                ).any(axis=1)
                hits, o = hits[~inside], o[~inside]
                if not len(hits):
                    continue
            nb, sb = grow(image, self.bounds, hits, self.window, self.step)
            if not len(nb):
                continue
            bown = np.full(len(nb), -1)
            ok = sb >= 0
            bown[sb[ok]] = o[ok]
            keep = bown >= 0
            if len(blobs):  # the same bead reached again from a later pass
                c = nb.centre
                b = blobs.box
                keep &= ~(
                    (c[:, None, 0] >= b[:, 0])
                    & (c[:, None, 0] < b[:, 2])
                    & (c[:, None, 1] >= b[:, 1])
                    & (c[:, None, 1] < b[:, 3])
                ).any(axis=1)
            if not keep.all():
                nb, bown = nb.take(keep), bown[keep]
            if not len(nb):
                continue
            qn = quality(nb, areas[bown], min_area=1.0)
            d2 = ((nb.centre[:, None, :] - exp_pts[bown]) ** 2).sum(-1).min(axis=1)
            qn = qn * np.exp(-0.5 * d2 / sigmas[bown] ** 2)
            if len(q):
                blobs = Blobs.concat([blobs, nb])
                own = np.concatenate([own, bown])
                q = np.concatenate([q, qn])
            else:
                blobs, own, q = nb, bown, qn
        return blobs, own, q

    def _search_compiled(self, image, rects, expected, need, areas, sigmas, brow):
        """:meth:`_search` in one compiled call (:func:`kernels.search`); None when the
        regions hold more candidates than it keeps (the array version has no limit)."""
        n, centre, area, box, clipped, owner, q = kernels.search(
            kernels.frozen(np.ascontiguousarray(image)),
            np.array(rects, np.int64).reshape(-1, 4),
            np.asarray(expected, np.float64),
            np.asarray(need, np.int64),
            np.asarray(areas, np.float64),
            np.asarray(sigmas, np.float64),
            np.asarray(brow, np.bool_),
            self._lattice,
            self.decoded,
            self._outside,
        )
        if n < 0:
            self._outside[0] = True  # the array version's reads are not checked
            return None
        return Blobs(centre[:n], area[:n], box[:n], clipped[:n]), owner[:n], q[:n]

    # -- per frame -----------------------------------------------------------------

    def _plan(self, to_img, ref_at, speed, slack):
        """Search regions, expected positions and distance tolerances of the 7 features.

        ``to_img`` maps rectified (head-free) positions into this frame under the
        head motion assumed; ``ref_at`` (4, 2) is where the reference markers are expected.
        """
        rect_vel: float | np.ndarray = 0.0
        if self.prev_rect is not None:
            # no velocity from or to a prediction: it is not a measured movement
            rect_vel = np.where(
                (self.last_pred | self.prev_pred)[:, None], 0.0, self.last_rect - self.prev_rect
            )
        ahead = self.last_rect + rect_vel
        # where every marker was and where it is heading, moved by the head motion
        both = to_img(np.concatenate([self.last_rect, ahead]))
        now_img, ahead_img = both[:N_MARKERS], both[N_MARKERS:]  # views of both
        expect_img = ahead_img
        if self.last_pred.any():
            # a marker lost last frame may be anywhere its expression can take it
            lp = self.last_pred
            n = self.cal.neutral[lp]
            mx = self.maxima[lp]
            expect_img = ahead_img.copy()
            now_img[lp] = to_img(n - mx)
            ahead_img[lp] = to_img(n + mx)
        now_img[REF] = ref_at
        ahead_img[REF] = ref_at
        half = self._half2
        lo_f = np.minimum.reduceat((both - half)[_ORDER], _STARTS)
        hi_f = np.maximum.reduceat((both + half)[_ORDER], _STARTS)
        move = np.abs(ahead_img - now_img).max(axis=1)
        margin = np.empty(7)
        margin[:4] = self._ref_margin + speed
        margin[4:] = self._feat_margin
        if slack != 1.0:
            margin *= slack
        w, h = self.size
        lo_i = np.floor(lo_f - margin[:, None]).astype(int)
        hi_i = np.ceil(hi_f + margin[:, None]).astype(int) + 1
        rects = [
            [max(0, a), max(0, b), min(w, c), min(h, e)]
            for (a, b), (c, e) in zip(lo_i.tolist(), hi_i.tolist())
        ]
        src = expect_img
        src[REF] = ref_at
        expected = np.full((7, 4, 2), 1e9)  # (feature, slot, xy); unused slots far away
        expected[_SLOT_F, _SLOT_K] = src
        sigmas = np.empty(7)
        sigmas[:4] = margin[:4]
        sigmas[4:] = 2 * (self._feat_margin + np.maximum.reduceat(move[_EXPR], _EXPR_STARTS)) * slack
        return rects, expected, sigmas, ahead

    def track(self, image) -> TrackResult:
        """Find the 14 markers in the next frame, from where they were in the last.

        1. The head's motion is predicted from the reference markers' (m0, m1, m8,
           m9) own motion over the last two frames; each feature's search region is
           placed where that motion and the marker's own last movement put it.
        2. One batched, sampled search of all regions finds bead-coloured blobs. The
           reference markers are decided first (the best blob of each region); with
           one of them lost, :attr:`predict_reference` may place it from the other
           three, otherwise the frame is dropped. A reference bead that moved off
           the predicted motion must still fit the face's layout. Their homography
           onto the calibration's is the head motion of this frame (the features
           are searched again with it when the prediction was off).
        3. The expression markers take their regions' blobs by one assignment
           against where each should be, never a neighbour's bead, never one its
           expression cannot reach. With a colour axis the measured centres are
           refined to sub-pixel from the beads' own colour. A marker the layout
           rules out (beyond 1.5 times its range, or out of order with its
           feature's neighbours) is treated as lost: a lost expression marker is
           predicted at its last rectified position moved by the head motion.

        Parameters
        ----------
        image : ndarray, shape (h, w, 3), uint8 BGR
            The whole frame (only the search regions are read, so a partly decoded
            frame that is right inside :attr:`searched` gives the same result).

        Returns
        -------
        TrackResult
            ``status`` ``"tracked"``: ``markers`` (14, 2) image positions (x, y) px,
            ``predicted`` (14,) bool, ``rectified`` (14, 2) positions with the head
            motion removed (the calibration frame's px; reference markers at their
            neutral places), ``H`` (3, 3) current -> calibration homography,
            ``regions`` the search rectangles (x0, y0, x1, y1). ``"dropped"``:
            ``reason`` says why (a lost or misplaced reference marker, a degenerate
            reference quad), ``rectified`` and ``H`` are None, :attr:`drops` counts
            the consecutive drops (the search regions grow with them).
        """
        self.searched = []
        self._outside[0] = False
        if self.compiled and self.drops == 0 and self.prev_ref is not None:
            steady = self._track_steady(image)
            if steady is not None:
                return steady
        slack = 1.0 + self.drops
        last = self.last
        # 1. head motion predicted from the reference markers' own motion
        vel = np.zeros((4, 2)) if self.prev_ref is None else last[REF] - self.prev_ref
        pred_ref = last[REF] + vel
        speed = np.sqrt((vel * vel).sum(axis=1))
        shift = vel.sum(axis=0) / 4  # (the mean; np.mean costs microseconds more)
        Hinv_last = self.last_Hinv
        rects, expected, sigmas, ahead = self._plan(
            lambda p: rectification.apply(Hinv_last, p) + shift, pred_ref, speed, slack
        )
        rects = separate(rects)
        # 2. one batched search; the reference markers are decided first
        blobs, own, q = self._search(image, rects, expected, _NEED, self._areas, sigmas, _BROW)
        markers = np.full((N_MARKERS, 2), np.nan)
        good = q >= self.min_quality
        if len(q):
            Q = np.where(good & (own == _K4[:, None]), q, -1.0)  # (4, n) best per reference
            j = Q.argmax(axis=1)
            found = Q[_K4, j] >= 0
        else:
            j, found = np.zeros(4, int), np.zeros(4, bool)
        markers[REF[found]] = blobs.centre[j[found]]
        lost = REF[~found].tolist()
        ref_boxes = blobs.box[j].tolist() if len(q) else []
        predicted = np.zeros(N_MARKERS, bool)
        if len(lost) == 1 and self.predict_reference is not None:
            # one reference bead lost: the head model may place it from the other three
            guess = self.predict_reference(markers, lost[0])
            if guess is not None:
                markers[lost[0]] = guess
                predicted[lost[0]] = True
                lost = []
        if lost:
            return self._drop(
                markers,
                predicted,
                rects,
                "lost reference marker"
                + ("s " if len(lost) > 1 else " ")
                + ", ".join(f"m{m} ({NAMES[m]})" for m in lost),
            )
        dev = np.abs(markers[REF] - (last[REF] + shift)).max()
        if dev > self._ref_jump or self.prev_ref is None:
            # a reference bead not where the head's motion puts it: is it still the face's?
            off = layout_residual(self.cal.neutral[REF], markers[REF])
            if off.max() > MAX_REF_RESIDUAL:
                k = int(REF[off.argmax()])
                return self._drop(
                    markers,
                    predicted,
                    rects,
                    f"reference marker m{k} ({NAMES[k]}) is "
                    "out of the face's layout (a hand, a distractor or another bead?)",
                )
        try:
            H = rectification.homography(markers, self.cal.neutral)
        except DegenerateQuad as e:
            return self._drop(markers, predicted, rects, str(e))
        Hinv = rectification.invert(H)
        if dev > self._replan_dev:
            # the head did not move as predicted: search the features again where the
            # measured head motion puts them (the reference regions stay as searched)
            rx, expected, sx, ahead = self._plan(
                lambda p: rectification.apply(Hinv, p), markers[REF], speed, slack
            )
            # the reference beads are found: only their own boxes are off limits now
            rects = separate(ref_boxes + rx[4:], fixed=(0, 1, 2, 3))
            sigmas[4:] = sx[4:]
            keep = own < 4
            b2, o2, q2 = self._search(
                image, rects[4:], expected[4:], _NEED[4:], self._areas[4:], sigmas[4:], _BROW[4:]
            )
            blobs = Blobs.concat([blobs.take(keep), b2])
            own = np.concatenate([own[keep], o2 + 4])
            q = np.concatenate([q[keep], q2])
            good = q >= self.min_quality
        # 3. label the features' candidates against where their markers should be now
        sel = good & (own >= 4)
        if sel.any():
            cand, cown, logq = blobs.centre[sel], own[sel], np.log(q[sel])
            at = rectification.apply(Hinv, ahead[_EXPR])  # (10, 2)
            dist = np.sqrt(((at[:, None, :] - cand[None, :, :]) ** 2).sum(-1))  # (10, n)
            sig = sigmas[_EXPR_FEAT] / 2
            cost = dist / sig[:, None] - logq[None, :]
            mine = _EXPR_FEAT[:, None] == cown[None, :]
            # never take a neighbour's bead: a candidate must be nearer to this marker's
            # expected position than half the distance to the nearest other marker's
            sp = np.sqrt(((at[:, None, :] - at[None, :, :]) ** 2).sum(-1))
            sp[_OTHER_FEAT] = np.inf
            gate = np.minimum(3 * sig, 0.5 * sp.min(axis=1))
            ok = mine & (dist <= gate[:, None])
            lp = self.last_pred[_EXPR]
            if lp.any():
                # lost last frame: wherever its expression can take it, but never a bead
                # nearer to another marker's expected position than to its own
                wide = 1.2 * np.hypot(*self.maxima[_EXPR[lp]].T) + 2
                nearest = np.where(mine, dist, np.inf).argmin(axis=0)
                ok[lp] = (
                    mine[lp] & (dist[lp] <= wide[:, None]) & (nearest[None, :] == np.flatnonzero(lp)[:, None])
                )
            cost = np.where(ok, cost, 1e6)
            r, c = linear_sum_assignment(cost)
            keep = cost[r, c] < 1e6
            markers[_EXPR[r[keep]]] = cand[c[keep]]
        missing = np.flatnonzero(np.isnan(markers[:, 0]))
        if self.axis is not None:
            # sub-pixel centres from the beads' own colour, then the head motion again
            meas = np.flatnonzero(~np.isnan(markers[:, 0]))
            markers[meas] = refine_centres(
                image,
                markers[meas],
                self.radii[meas],
                self.axis,
                self.step,
                compiled=self.compiled,
                decoded=self.decoded,
                outside=self._outside,
            )
            try:  # the quad was checked before refinement moved it by a pixel at most
                H = rectification.homography(markers, self.cal.neutral, check=False)
                Hinv = rectification.invert(H)
            except DegenerateQuad:
                pass
        rectified = rectification.apply(H, markers)
        wrong = self._implausible(rectified)
        if len(wrong):
            # a bead where this marker cannot be, or out of order with its neighbours:
            # another bead, the lips or a distractor; lost rather than wrong
            markers[wrong] = np.nan
            missing = np.flatnonzero(np.isnan(markers[:, 0]))
        if len(missing):
            # a lost expression marker keeps its last rectified position (the expression it
            # last showed; a short loss is far more often a held smile than a return to
            # neutral), moved by the current head motion
            markers[missing] = rectification.apply(Hinv, self.last_rect[missing])
            predicted[missing] = True
        # (only the missing markers changed since, and they take their last rectified place)
        rectified[missing] = self.last_rect[missing]
        rectified[REF] = self.cal.neutral[REF]
        return self._tracked(markers, predicted, rectified, H, Hinv, rects)

    def _tracked(self, markers, predicted, rectified, H, Hinv, rects) -> TrackResult:
        """Keep a tracked frame's result as the state the next frame starts from."""
        self.prev_ref = self.last[REF]
        self.prev_rect = self.last_rect
        self.prev_pred = self.last_pred
        self.last = markers.copy()
        self.last_rect = rectified.copy()
        self.last_H = H
        self.last_Hinv = Hinv
        self.last_pred = predicted
        self.drops = 0
        return TrackResult("tracked", markers, predicted, rectified, H, "", rects)

    def _track_steady(self, image) -> TrackResult | None:
        """:meth:`track` in one compiled call (:func:`kernels.track_steady`) for a frame in
        which nothing unusual happens; None (nothing changed) for any other frame."""
        if self._steady is None:
            self._steady = self._steady_constants()
        geo, look, label, layout, refine_by = self._steady
        prev_ref, prev_rect = self.prev_ref, self.prev_rect
        assert prev_ref is not None, "a steady frame follows a tracked one"
        state = kernels.SteadyState(
            self.last,
            prev_ref,
            self.last_rect,
            prev_rect if prev_rect is not None else self.last_rect,
            prev_rect is not None,
            self.last_pred,
            self.prev_pred,
            np.ascontiguousarray(self.last_Hinv, np.float64),
        )
        status, markers, predicted, rectified, H, Hinv, rects, searched = kernels.track_steady(
            kernels.frozen(np.ascontiguousarray(image)),
            state,
            geo,
            look,
            label,
            layout,
            refine_by,
            self.decoded,
            self._outside,
        )
        if status != kernels.STEADY:
            return None
        self.searched = searched.tolist()
        return self._tracked(markers, predicted, rectified, H, Hinv, rects.tolist())

    @property
    def read_outside(self) -> bool:
        """Did tracking the last frame read a pixel outside :attr:`decoded`? (Known only with
        the compiled kernels, :attr:`compiled`.)"""
        return bool(self._outside[0])

    def _steady_constants(self) -> kernels.SteadyConstants:
        """The calibration's constants as :func:`kernels.track_steady` takes them."""
        i64 = np.int64
        geo = kernels.PlanGeometry(
            np.ascontiguousarray(self._half2[:, 0], np.float64),
            _ORDER.astype(i64),
            _STARTS.astype(i64),
            np.asarray(self._ref_margin, np.float64),
            np.asarray(self._feat_margin, np.float64),
            _SLOT_F.astype(i64),
            _SLOT_K.astype(i64),
            REF.astype(i64),
            _EXPR.astype(i64),
            _EXPR_STARTS.astype(i64),
        )
        look = kernels.Look(
            self._lattice,
            np.array(_NEED, i64),
            np.asarray(self._areas, np.float64),
            np.array(_BROW, np.bool_),
        )
        label = kernels.Labelling(
            np.ascontiguousarray(self.cal.neutral, np.float64),
            float(self._ref_jump),
            float(self._replan_dev),
            _EXPR_FEAT.astype(i64),
            np.ascontiguousarray(_OTHER_FEAT),
            np.array(REFERENCE_QUAD, i64),
            np.ascontiguousarray(self.maxima, np.float64),
        )
        layout = kernels.LayoutGates(
            np.ascontiguousarray(self._far, np.float64),
            np.ascontiguousarray(self._neutral_expr, np.float64),
            _PA.astype(i64),
            _PB.astype(i64),
            _PX.astype(i64),
            np.asarray(self._order_min, np.float64),
        )
        axis = self.axis
        refine_by = kernels.RefineBy(
            axis is not None,
            np.ascontiguousarray(self.radii, np.float32),
            axis if axis is not None else np.zeros(3, np.float32),
            int(MIN_STRENGTH),
        )
        return geo, look, label, layout, refine_by

    def _implausible(self, rect) -> np.ndarray:
        """Measured expression markers (indices) that the face's layout rules out.

        ``rect`` (14, 2): positions in the calibration frame (NaN: not measured). A
        marker is ruled out when it lies beyond 1.5 times its range of expression
        (plus 2 px) from its neutral position, or when it breaks the order of its
        feature (brow beads left to right, mouth corners outside the lips, top lip
        above the bottom lip) by more than the neutral layout allows, a lost
        neighbour counting at its neutral place; of an out-of-order measured pair,
        the one that moved more since the last frame goes.
        """
        n = self.cal.neutral
        far = (np.abs(rect[_EXPR] - self._neutral_expr) > self._far).any(axis=1)
        meas = ~np.isnan(rect[:, 0])
        at = np.where(meas[:, None], rect, n)  # a lost marker stands at its neutral place
        gap = at[_PB, _PX] - at[_PA, _PX]
        broken = (gap < self._order_min) & (meas[_PA] | meas[_PB])
        if not far.any() and not broken.any():
            return _NONE
        bad = set(_EXPR[far].tolist())
        for i in np.flatnonzero(broken).tolist():
            a, b = int(_PA[i]), int(_PB[i])
            if a in bad or b in bad:
                continue
            if meas[a] and meas[b]:
                moved = np.abs(rect[[a, b]] - self.last_rect[[a, b]]).sum(axis=1)
                bad.add((a, b)[int(moved.argmax())])
            else:
                bad.add(a if meas[a] else b)
        return np.array(sorted(bad), int)

    def _drop(self, markers, predicted, rects, reason):
        self.drops += 1
        self.prev_ref = None  # no reliable velocity across a gap
        self.prev_rect = None
        return TrackResult("dropped", markers, predicted, None, None, reason, list(rects))
