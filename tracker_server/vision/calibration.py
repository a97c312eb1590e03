"""Calibration: find the 14 beads in the whole image and label them, or refuse.

:func:`calibrate` searches the whole image (every pass of the sampled search),
sets aside blobs far from the beads' size, labels the candidates with the
adult population's shape model (:mod:`tracker_server.vision.labelling`: any adult
face, turned and rolled, off-site beads, a mildly expressive neutral; never a
labelling it is not sure of), and checks that the beads lie on a face
(:mod:`tracker_server.vision.face_presence`). When it cannot, it says what is missing.

:func:`label_layout` labels against one template (the performer's own neutral
face): re-acquisition uses it, where the face is already known.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from protocol.layout import N_MARKERS, STANDARD_NEUTRAL, DegenerateFace, FaceMetrics
from tracker_server.vision.face_presence import face_present
from tracker_server.vision.labelling import describe_missing, label_face
from tracker_server.vision.segmentation import (
    Blobs,
    ColourBounds,
    consistent_sizes,
    dedupe,
    grow,
    quality,
    sample_pass,
)

TEMPLATE = STANDARD_NEUTRAL  # only its proportions matter

HYPOTHESIS_PAIRS = ((2, 7), (0, 1), (8, 9), (10, 11), (3, 6))
# Beads on one face differ in area by far less than this (reference beads may be larger).
BEAD_AREA_RATIO = 6.0
MAX_CANDIDATES = 48


class CalibrationFailed(Exception):
    """Calibration could not label the 14 markers; ``str()`` says why.

    ``partial`` holds the centres (k, 2) and box sizes (k, 2) of the markers that
    were labelled, when some were (colour calibration learns from them).
    """

    partial: tuple[np.ndarray, np.ndarray] | None = None


@dataclass(frozen=True)
class Labelling:
    """Candidates assigned to layout markers.

    Attributes
    ----------
    index : ndarray, shape (14,), int
        Candidate row per marker, -1 where none fits.
    n_candidates : int
    """

    index: np.ndarray
    n_candidates: int

    @property
    def complete(self) -> bool:
        return bool((self.index >= 0).all())

    def describe_missing(self) -> str:
        return describe_missing(self.index, self.n_candidates)


def _similarities(src_a, src_b, dst_a, dst_b):
    """Similarity transforms (as complex a*z + b) mapping src_a->dst_a, src_b->dst_b."""
    zs_a = src_a[0] + 1j * src_a[1]
    zs_b = src_b[0] + 1j * src_b[1]
    zd_a = dst_a[:, 0] + 1j * dst_a[:, 1]
    zd_b = dst_b[:, 0] + 1j * dst_b[:, 1]
    a = (zd_b - zd_a) / (zs_b - zs_a)
    b = zd_a - a * zs_a
    return a, b


def label_layout(
    points, template=TEMPLATE, *, max_roll_deg=40.0, scale_range=(0.0, np.inf), tol=0.12
) -> Labelling:
    """Assign candidate points to the 14 layout markers.

    Parameters
    ----------
    points : ndarray, shape (n, 2)
        Candidate bead centres ``(x, y)``.
    template : ndarray, shape (14, 2)
        Layout positions (the generic face, or a stored calibration).
    max_roll_deg : float
        Largest rotation of the face against the template considered.
    scale_range : (float, float)
        Allowed scale of the face against the template.
    tol : float
        Match distance as a fraction of the template's face width.
    """
    p = np.asarray(points, float)
    n = len(p)
    none = Labelling(np.full(N_MARKERS, -1), n)
    if n < 2:
        return none
    t = np.asarray(template, float)
    width = float(np.hypot(*(t[7] - t[2])))
    ii, jj = np.nonzero(~np.eye(n, dtype=bool))
    best: tuple[float, tuple[complex, complex] | None] = (-np.inf, None)
    zt = t[:, 0] + 1j * t[:, 1]
    zp = p[:, 0] + 1j * p[:, 1]
    for ta, tb in HYPOTHESIS_PAIRS:
        a, b = _similarities(t[ta], t[tb], p[ii], p[jj])
        ang = np.degrees(np.abs(np.angle(a)))
        sc = np.abs(a)
        ok = (ang <= max_roll_deg) & (sc >= scale_range[0]) & (sc <= scale_range[1])
        if not ok.any():
            continue
        a, b, sc = a[ok], b[ok], sc[ok]
        proj = a[:, None] * zt[None, :] + b[:, None]  # (h, 14)
        d = np.abs(proj[:, :, None] - zp[None, None, :])  # (h, 14, n)
        dmin = d.min(axis=2) / (sc[:, None] * width)
        inl = dmin < tol
        score = inl.sum(axis=1) - np.where(inl, dmin, tol).sum(axis=1) / tol * 0.5
        k = int(np.argmax(score))
        if score[k] > best[0]:
            best = (float(score[k]), (a[k], b[k]))
    if best[1] is None:
        return none
    a, b = best[1]
    proj = a * zt + b
    proj = np.stack([proj.real, proj.imag], axis=1)
    scale = abs(a) * width
    index = none.index
    for tol_i in (tol, tol * 0.8, tol * 0.6):
        index = _assign(proj, p, tol_i * scale)
        m = index >= 0
        if m.sum() < 4:
            break
        # affine refinement from the assigned markers
        A = np.hstack([t[m], np.ones((m.sum(), 1))])
        coef, *_ = np.linalg.lstsq(A, p[index[m]], rcond=None)
        proj = np.hstack([t, np.ones((N_MARKERS, 1))]) @ coef
    index = _assign(proj, p, tol * 0.6 * scale)
    return Labelling(index, n)


def _assign(proj, p, gate):
    d = np.linalg.norm(proj[:, None, :] - p[None, :, :], axis=2)
    cost = np.where(d < gate, d, 1e6)
    r, c = linear_sum_assignment(cost)
    index = np.full(N_MARKERS, -1)
    keep = cost[r, c] < 1e6
    index[r[keep]] = c[keep]
    return index


@dataclass(frozen=True)
class Calibration:
    """A neutral frame's labelled markers.

    Attributes
    ----------
    neutral : ndarray, shape (14, 2)
        Marker centres ``(x, y)``.
    area : ndarray, shape (14,)
        Bead areas in px (expected sizes for tracking).
    extent : ndarray, shape (14, 2)
        Bead bounding-box width and height, px.
    metrics : FaceMetrics
    """

    neutral: np.ndarray
    area: np.ndarray
    extent: np.ndarray
    metrics: FaceMetrics

    @classmethod
    def of_blobs(cls, chosen: Blobs) -> Calibration:
        """The calibration of 14 labelled blobs (layout order); raises CalibrationFailed when
        their metrics are degenerate."""
        try:
            metrics = FaceMetrics.from_neutral(chosen.centre)
        except DegenerateFace as e:
            raise CalibrationFailed(str(e)) from None
        return cls(chosen.centre.copy(), chosen.area.copy(), chosen.size().astype(float), metrics)


def search_image(
    image,
    bounds: ColourBounds,
    rect=None,
    *,
    strides=(8, 4, 2, 1),
    window=None,
    want=N_MARKERS,
    min_area=2.0,
    step=1,
    consistent=True,
):
    """Sampled search of a rectangle (whole image by default) for bead-like blobs.

    Passes get denser until ``want`` good blobs are found (the pass is finished).

    Returns
    -------
    Blobs
        Good candidates (quality > 0.25: round, filled, not too small or large),
        duplicates removed, and none far larger or smaller than the others (a patch
        of skin or lips in the bead colour, a speck of noise).
    """
    h, w = image.shape[:2]
    if rect is None:
        rect = (0, 0, w, h)
    if window is None:
        window = int(max(15, round(min(w, h) * 0.08))) | 1
    max_area = (window * step * 0.45) ** 2
    found = Blobs.empty()
    first = True
    for s in strides:
        hits, _, _ = sample_pass(image, bounds, [rect], s, first)
        first = False
        if len(found) and len(hits):
            b = found.box
            inside = (
                (hits[:, None, 0] >= b[None, :, 0] - 1)
                & (hits[:, None, 0] <= b[None, :, 2])
                & (hits[:, None, 1] >= b[None, :, 1] - 1)
                & (hits[:, None, 1] <= b[None, :, 3])
            ).any(1)
            hits = hits[~inside]
        if len(hits):
            blobs, _ = grow(image, bounds, hits, window, step)
            if blobs.clipped.any():  # regrow from the centre; still clipped means too large
                c = blobs.clipped
                again, _ = grow(
                    image, bounds, np.round(blobs.centre[c]).astype(int).clip(0, [w - 1, h - 1]), window, step
                )
                again = again.take(~again.clipped)
                blobs = Blobs.concat([blobs.take(~c), again])
            found = dedupe(Blobs.concat([found, blobs]))
        q = quality(found, min_area=min_area, max_area=max_area)
        found = found.take(q > 0.25)
        if len(found) >= want:
            break
    return found.take(consistent_sizes(found)) if consistent else found


def _label_candidates(cands, model):
    """Label blobs; a labelled blob far from the labelled beads' median size is set aside and
    the rest labelled again. Returns (labelling, rows of ``cands`` labelled, cands)."""
    if len(cands) > MAX_CANDIDATES:
        # a crowded scene (a bead-coloured pattern): label the roundest, fullest blobs
        cands = cands.take(np.sort(np.argsort(-quality(cands))[:MAX_CANDIDATES]))
    keep = np.arange(len(cands))
    radii = np.sqrt(cands.area / np.pi)
    lab = label_face(cands.centre, radii, model=model)
    for _ in range(3):
        idx = lab.index if lab.confident or lab.partial is None else lab.partial
        ok = idx >= 0
        if ok.sum() < 4:
            break
        area = cands.area[keep[idx[ok]]].astype(float)
        med = float(np.median(area))
        odd = (area < med / BEAD_AREA_RATIO) | (area > med * BEAD_AREA_RATIO)
        if not odd.any():
            break
        keep = np.delete(keep, idx[ok][odd])
        lab = label_face(cands.centre[keep], radii[keep], model=model)
    return lab, keep, cands


def calibrate(image, bounds: ColourBounds, *, model=None, require_face: bool = True) -> Calibration:
    """Find the 14 beads of a face in the whole image and label them, or refuse.

    The labelling is a fit of the adult population's shape model
    (:func:`tracker_server.vision.labelling.label_face`): any adult face, turned up to
    20 degrees, rolled up to 30, with a relaxed or mildly expressive face. It
    never returns a labelling it is not sure of. A candidate far smaller or
    larger than the other labelled beads is not a bead: it is set aside and the
    rest labelled again. With ``require_face`` the labelled beads must lie on a
    face (:func:`tracker_server.vision.face_presence.face_present`: skin between
    them, or a face the Haar cascade finds): no calibration on a cartoon, a
    poster or an empty room.

    Raises
    ------
    CalibrationFailed
        With a message naming what is missing or ambiguous, e.g. ``"found 12 of
        14 markers; none near your mouth corners"``.
    """
    # Every pass, down to stride 1: stopping at the first pass with 14 blobs would let
    # bead-coloured things found early crowd out beads found later.
    # Growing windows of 12 % of the image's shorter side: a face that fills a small frame
    # has beads of a sixth of the window's area and more.
    h, w = image.shape[:2]
    window = int(max(15, round(min(w, h) * 0.12))) | 1
    found = search_image(image, bounds, want=10 * N_MARKERS, window=window, consistent=False)
    if len(found) < 3:
        raise CalibrationFailed(
            f"found {len(found)} of {N_MARKERS} markers; check the bead colour bounds "
            f"(hsv_low {list(bounds.low)}, hsv_high {list(bounds.high)}) and the lighting"
        )
    return label_blobs(image, found, model=model, require_face=require_face)


def label_blobs(image, found: Blobs, *, model=None, require_face: bool = True) -> Calibration:
    """Label bead candidates found in ``image`` as the 14 markers of a face, or refuse
    (the second half of :func:`calibrate`; whoever found the candidates).

    Raises
    ------
    CalibrationFailed
    """
    # First without blobs far from the median blob's size (patches of skin or lips, specks);
    # if that fails, with all: a bead-coloured shirt's fragments can outnumber the beads
    # and move the median, and the labelled beads' own sizes are checked below anyway.
    consistent = found.take(consistent_sizes(found))
    tries = [consistent, found] if len(consistent) < len(found) else [found]
    for cands in tries:
        lab, keep, cands = _label_candidates(cands, model)
        if lab.confident:
            break
    if not lab.confident:
        err = CalibrationFailed(lab.reason)
        if lab.partial is not None:
            rows = keep[lab.partial[lab.partial >= 0]]
            err.partial = (cands.centre[rows], cands.size()[rows].astype(float))
        raise err
    chosen = cands.take(keep[lab.index])
    if require_face:
        present, why = face_present(image, chosen.centre)
        if not present:
            raise CalibrationFailed(why)
    return Calibration.of_blobs(chosen)
