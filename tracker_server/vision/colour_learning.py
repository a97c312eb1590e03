"""Warm beads: finding beads whose colour sits next to skin and lips, and learning it.

Red, orange and pink beads share their hue with skin, lips and red hair; one
HSV box drawn wide enough to take in every bead merges the mouth beads with
red lips and the forehead beads with a copper fringe, and one drawn tight
enough to exclude them is not known before the beads are. So calibration with
such a colour does not start from one box:

1. **Hue.** The configured bounds give the hue; without them (``auto_colour``)
   the hues of small, saturated spots (:func:`bead_hues`: saturation above its
   own opening at bead scale, so broad skin, lips and clothes fall away).
2. **Candidates at every saturation and chroma** (:func:`level_candidates`).
   The pixels of that hue are thresholded at a ladder of saturation levels, and
   of chroma (S x V / 255: dark brows and shadows are saturated but dull). A
   bead is a sticker of one colour with a sharp rim: at some level it is a
   round region of its own, however saturated the lips around it, and lower
   down it grows into them. Going down the ladder each region keeps its largest
   round, bead-sized form, and is measured again at half its own contrast
   (:func:`remeasure`: JPEG smears a bead's rim).
3. **Does it stand out?** (:func:`stands_out`). A candidate is kept only if
   some box around its own pixels' colour passes little of the ring just
   outside it, and it is clearly more colourful than that ring: a piece of
   lipstick, a curl of red hair or a JPEG block of skin cut out by a threshold
   is not separated from what surrounds it, a bead is.
4. **One colour.** The 14 beads are one sticker colour: candidates of other
   hues and saturations (:func:`colour_family`) are set aside
   (:func:`warm_candidates` is steps 2-4).
5. **Label** with the population's shape model
   (:func:`tracker_server.vision.calibration.label_blobs`, never a labelling it
   is not sure of).
6. **Learn the box** from the 14 beads against the skin, brows, lips and hair
   around them and the skin measured between them
   (:func:`tracker_server.vision.colour_calibration.tighten`: hue, saturation
   and value floors together), the tightest under which tracking still sees
   every bead whole (:func:`tracker_server.vision.colour_policy.confirm`).
7. **Check each bead** (:func:`check_beads`): every labelled bead, lip beads
   first, is the colour of the others and stands out from what surrounds it. A
   calibration that fails any of these waits: a wrong face is worse than none.

Steps 5-7 are :func:`tracker_server.vision.colour_policy.warm_calibration`.
When the colour cannot be told from this performer's skin or lips, the
refusal says so and recommends green or blue beads.

Image coordinates are ``(x, y)`` px; colours are OpenCV HSV (H 0..179, S and V
0..255) unless said otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from protocol.layout import N_MARKERS, PERFORMER_NAMES
from tracker_server.vision.segmentation import Blobs, ColourBounds

# Hues of skin, lips and red hair (OpenCV H: wraps through 0): bead colours whose
# hue range reaches into these need the careful calibration of this module.
SKIN_HUES = (158, 30)
# Saturation levels of the candidate ladder (highest first when walked), and chroma levels
# (chroma = S * V / 255, the RGB max - min: a bead is far more colourful than skin and
# lips even where their saturation is alike, as dark skin and red lips are in HSV).
LEVELS = tuple(range(90, 250, 15))
CHROMA_LEVELS = tuple(range(40, 235, 15))
HUE_WINDOW = 12  # +/- hue steps of the candidates' hue gate
MIN_V = 40  # darker pixels have no reliable hue or saturation
MIN_AREA = 5.0  # px: a bead of 1.3 px radius
MIN_ROUND = 0.6  # width/height of a candidate's box
MIN_FILL = 0.55  # a disc fills 0.785 of its box; pixelated small discs less
SPECULAR = (220, 120)  # V at least, S at most: a highlight
GROW_LIMIT = 3.0  # a region may grow to this many times its area down one level and stay the bead
RING_PASS = 0.1  # most a bead's best box may pass of the ring just outside it
# Chroma (S * V / 255) by which a bead is more colourful than the ring around it where that
# ring has its hue, at least, and as a share of its own chroma (JPEG's blocks and skin's
# mottle make patches a few steps above their surroundings; chroma, as dark brows and
# shadows have a high saturation and little colour; a share, as a dim room dims both)
MIN_CONTRAST = (6.0, 0.2)
FAMILY_HUE = 7  # beads of one sticker colour differ in hue by less (shading, JPEG)
FAMILY_SAT = 55  # and in saturation by less (shaded, small, blurred beads are duller)
# A labelled bead's saturation lies this near the 14 beads' median (the synthetic
# population's faces: 8 at most in 95 % of them, 20 through JPEG); a duller blob is
# something else taken for a bead.
BEAD_SAT = 35


def near_skin(bounds: ColourBounds) -> bool:
    """True when the bounds' hue range reaches the hues of skin, lips or red hair."""
    lo, hi = bounds.low[0], bounds.high[0]
    hues = np.arange(180)
    inside = ((hues >= lo) | (hues <= hi)) if lo > hi else ((hues >= lo) & (hues <= hi))
    skin = (hues >= SKIN_HUES[0]) | (hues <= SKIN_HUES[1])
    return bool((inside & skin).any())


def hue_centre(bounds: ColourBounds) -> int:
    """The middle hue of a (possibly wrapping) hue range."""
    lo, hi = bounds.low[0], bounds.high[0]
    width = (hi - lo) % 180
    return int(round(lo + width / 2)) % 180


def hue_distance(h, h0) -> np.ndarray:
    """Circular distance (int) of hues ``h`` (any shape) from ``h0``, in hue steps."""
    d = np.abs(np.asarray(h, np.int16) - np.asarray(h0, np.int16)) % 180
    return np.minimum(d, 180 - d)


def working_copy(image) -> tuple[np.ndarray, int]:
    """The frame at a size where beads are still several pixels across but the ladder is
    cheap: halved (repeatedly) while wider than 960 px; returns (copy, factor)."""
    k = 1
    img = np.ascontiguousarray(image)
    while img.shape[1] > 960:
        img = cv2.pyrDown(img)
        k *= 2
    return img, k


def bead_hues(hsv, n: int = 3) -> list[int]:
    """Hues of the ``n`` strongest peaks of small, saturated spots in an HSV frame.

    A pixel counts by how far its saturation rises above the saturation's grey
    opening at bead scale (a white top-hat): broad skin, lips, walls and
    clothes fall away and the beads, small and more saturated than what is
    around them, remain (dark pixels, V < :data:`MIN_V`, are left out).

    Parameters
    ----------
    hsv : ndarray, shape (h, w, 3), uint8 (OpenCV HSV)
    n : int

    Returns
    -------
    list of int
        Hues, strongest first (fewer if the frame has few such spots).
    """
    h, w = hsv.shape[:2]
    s = np.ascontiguousarray(hsv[..., 1])
    k = int(max(5, round(0.03 * max(h, w)))) | 1
    top = cv2.subtract(s, cv2.morphologyEx(s, cv2.MORPH_OPEN, np.ones((k, k), np.uint8)))
    ok = (top >= 30) & (s >= 100) & (hsv[..., 2] >= MIN_V)
    if ok.sum() < 10:
        return []
    hist = np.bincount(hsv[..., 0][ok], weights=top[ok].astype(float), minlength=180)[:180]
    g = np.exp(-0.5 * (np.arange(-4, 5) / 2.0) ** 2)
    sm = np.convolve(np.concatenate([hist[-4:], hist, hist[:4]]), g, mode="same")[4:-4]
    out: list[int] = []
    for _ in range(n):
        p = int(np.argmax(sm))
        if sm[p] <= 0.02 * sm.sum() + 1e-9:
            break
        out.append(p)
        sm[hue_distance(np.arange(180), p) <= 15] = 0
    return out


@dataclass
class Candidates:
    """Bead candidates of one hue over the saturation (or chroma) ladder.

    Attributes
    ----------
    blobs : Blobs
        Centroid, area, box of each candidate's region at its chosen level (image px).
    level : ndarray, shape (n,), int
        The saturation (or chroma) level of that region.
    """

    blobs: Blobs
    level: np.ndarray

    def __len__(self):
        return len(self.level)


def level_candidates(hsv, hue: int, *, window: int = HUE_WINDOW, chroma: bool = False) -> Candidates:
    """Round, bead-sized regions of ``hue`` at a ladder of saturation (or chroma) levels.

    Walking the ladder (:data:`LEVELS`, or :data:`CHROMA_LEVELS`) from the most saturated
    level down, a region of the current level that holds one region kept so far
    replaces it while it stays round and bead-sized and grows by no more than
    :data:`GROW_LIMIT` (the bead growing to its rim); one that is not round, or
    grows more, has merged with something else, and the region kept is final.
    A region holding several kept ones replaces them only if it is a full disc
    and none but one of them is a good part of it (a bead in pieces); two beads
    that touch stay two. Regions holding nothing kept start new candidates.

    Parameters
    ----------
    hsv : ndarray, shape (h, w, 3), uint8 (OpenCV HSV)
    hue : int
        Centre of the hue gate (+/- ``window``).
    chroma : bool
        Threshold the chroma (S * V / 255) instead of the saturation.

    Returns
    -------
    Candidates
    """
    hh, ww = hsv.shape[:2]
    max_area = np.pi * (0.06 * min(hh, ww)) ** 2
    gate = (hue_distance(hsv[..., 0], hue) <= window) & (hsv[..., 2] >= MIN_V)
    if chroma:
        value = cv2.multiply(hsv[..., 1], hsv[..., 2], scale=1.0 / 255)
    else:
        value = hsv[..., 1]
    sat = np.where(gate, value, 0).astype(np.uint8)
    # a specular highlight is white: it takes the value of what it lies in (a closing: the
    # bead's inside a bead, the skin's on a shiny nose; pale skin beside a bead is not
    # inside it and keeps its own), so that it neither bites into a bead nor splits it
    spec = (hsv[..., 2] >= SPECULAR[0]) & (hsv[..., 1] <= SPECULAR[1])
    if spec.any():
        sat[spec] = cv2.morphologyEx(sat, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))[spec]
    levels = CHROMA_LEVELS if chroma else LEVELS
    kernel = np.ones((3, 3), np.uint8)
    # per kept region: centre (2), area, box (4), level; done: merged, final; gone: absorbed
    keep: list[list] = []
    done: list[bool] = []
    gone: list[bool] = []
    for t in levels[::-1]:
        mask = cv2.morphologyEx(cv2.compare(sat, t, cv2.CMP_GE), cv2.MORPH_CLOSE, kernel)  # type: ignore[call-overload]  # a scalar operand, which OpenCV takes and its stubs do not list
        # 16-bit labels (three times as fast) whenever they cannot run out: no more regions
        # than set pixels, nor than one per 2x2 block
        small = cv2.countNonZero(mask) < 65535 or ((hh + 1) // 2) * ((ww + 1) // 2) < 65535
        n, lab, st, cen = cv2.connectedComponentsWithStats(
            mask, connectivity=8, ltype=cv2.CV_16U if small else cv2.CV_32S
        )
        if n <= 1:
            continue
        x, y, bw, bh, a = (st[:, i] for i in range(5))
        ratio = np.minimum(bw, bh) / np.maximum(np.maximum(bw, bh), 1)
        fill = a / np.maximum(bw * bh, 1)
        good = (ratio >= MIN_ROUND) & (fill >= MIN_FILL) & (a >= MIN_AREA) & (a <= max_area)
        owners: dict[int, list[int]] = {}
        for j, row in enumerate(keep):
            if not gone[j]:
                owners.setdefault(int(lab[int(round(row[1])), int(round(row[0]))]), []).append(j)
        for r in owners:
            if r == 0:
                continue
            inside = owners[r]
            if any(done[j] for j in inside):
                for j in inside:
                    done[j] = True
                continue
            total = sum(keep[j][2] for j in inside)
            # several kept regions in one: the pieces of one bead (a disc again, no piece a
            # good part of it), or two beads that touch (left apart, final)
            pieces = len(inside) == 1 or (
                fill[r] >= 0.65 and sum(keep[j][2] >= 0.25 * a[r] for j in inside) <= 1
            )
            if good[r] and pieces and a[r] <= GROW_LIMIT * max(total, MIN_AREA):
                keep[inside[0]] = [
                    cen[r, 0],
                    cen[r, 1],
                    float(a[r]),
                    x[r],
                    y[r],
                    x[r] + bw[r],
                    y[r] + bh[r],
                    t,
                ]
                for j in inside[1:]:
                    gone[j] = True
            else:
                for j in inside:
                    done[j] = True
        fresh = np.flatnonzero(good)
        fresh = fresh[(fresh > 0) & ~np.isin(fresh, list(owners))]
        for r in fresh.tolist():
            keep.append([cen[r, 0], cen[r, 1], float(a[r]), x[r], y[r], x[r] + bw[r], y[r] + bh[r], t])
            done.append(False)
            gone.append(False)
    rows = np.array([k for k, g in zip(keep, gone) if not g], float).reshape(-1, 8)
    blobs = Blobs(rows[:, :2].copy(), rows[:, 2].copy(), rows[:, 3:7].astype(int), np.zeros(len(rows), bool))
    return Candidates(blobs, rows[:, 7].astype(int))


def remeasure(hsv, hue: int, blobs: Blobs, chroma: bool = False, window: int = HUE_WINDOW) -> Blobs:
    """Each candidate's region again at half its own contrast: the pixels of its hue whose
    saturation (or chroma) is above halfway between its inside's and its ring's.

    The ladder's levels are the same for every bead; a bead whose rim is smeared into
    what surrounds it (JPEG's half-resolution colour) keeps only the core its level
    left, far smaller than the bead. Halfway between bead and surroundings is the
    bead's own edge; where that joins the bead to the lips beside it, 0.65 and 0.8
    of the way to the bead's value are tried. A region that reaches its window's
    edge, or is not round, at all three keeps the ladder's.
    """
    if not len(blobs):
        return blobs
    hh, ww = hsv.shape[:2]
    centre, area, box = blobs.centre.copy(), blobs.area.copy(), blobs.box.copy()
    r_max = 0.05 * min(hh, ww) + 2
    for k in range(len(blobs)):
        # a core far smaller than its bead sets its ring on the bead itself: measure again
        # from each answer while the region grows
        for _ in range(3):
            got = _half_contrast(hsv, hue, centre[k], area[k], chroma, window, r_max)
            if got is None:
                break
            grew = got[1] > 1.2 * area[k]
            centre[k], area[k], box[k] = got
            if not grew:
                break
    return Blobs(centre, area, box, blobs.clipped.copy())


def _half_contrast(hsv, hue, c, a, chroma, window, r_max):
    """One :func:`remeasure` step for a region of area ``a`` at ``c``: (centre, area, box)
    or None when there is nothing to measure or the region reaches its window's edge."""
    hh, ww = hsv.shape[:2]
    r0 = min(float(np.sqrt(a / np.pi)), r_max)
    R = int(np.ceil(2 * r0 + 6))
    cx, cy = float(c[0]), float(c[1])
    xi, yi = int(round(cx)), int(round(cy))
    x0, x1, y0, y1 = max(0, xi - R), min(ww, xi + R + 1), max(0, yi - R), min(hh, yi + R + 1)
    if not (x0 <= xi < x1 and y0 <= yi < y1):
        return None
    patch = hsv[y0:y1, x0:x1].astype(np.int32)
    val = patch[..., 1] * patch[..., 2] // 255 if chroma else patch[..., 1]
    ok = (hue_distance(patch[..., 0], hue) <= window) & (patch[..., 2] >= MIN_V)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    d = np.hypot(xx - cx, yy - cy)
    inside = val[ok & (d <= max(0.6 * r0, 1.0))]
    annulus = (d >= r0 + 2) & (d <= r0 + 5)
    ring = val[annulus] * ok[annulus]
    if len(inside) < 3 or len(ring) < 3:
        return None
    lo, hi = float(np.median(ring)), float(np.median(inside))
    # halfway first; where that joins the bead to the lips beside it, nearer the bead's own
    for share in (0.5, 0.65, 0.8):
        mask = (ok & (val >= lo + share * (hi - lo))).astype(np.uint8)
        _, lab, st, cen = cv2.connectedComponentsWithStats(mask, connectivity=8)
        j = int(lab[yi - y0, xi - x0])
        if j == 0:
            return None
        bx, by, bw, bh, area = (int(v) for v in st[j])
        if bx == 0 or by == 0 or bx + bw >= x1 - x0 or by + bh >= y1 - y0:
            continue  # reaches the window's edge: merged with its surroundings
        if min(bw, bh) < MIN_ROUND * max(bw, bh) or area < MIN_FILL * bw * bh:
            continue  # not round: two beads that touch, or a bead and something else
        return (x0 + cen[j, 0], y0 + cen[j, 1]), float(area), (x0 + bx, y0 + by, x0 + bx + bw, y0 + by + bh)
    return None


def _disc_pixels(hsv, centre, r_in, r0, r1, others=None):
    """HSV pixels (int) within ``r_in`` of ``centre`` and in the ring ``r0..r1`` around it
    (without the discs ``others`` (k, 3) of (x, y, radius))."""
    h, w = hsv.shape[:2]
    x, y = float(centre[0]), float(centre[1])
    R = int(np.ceil(r1)) + 1
    xi, yi = int(round(x)), int(round(y))
    x0, x1, y0, y1 = max(0, xi - R), min(w, xi + R + 1), max(0, yi - R), min(h, yi + R + 1)
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 3), int), np.zeros((0, 3), int)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    d = np.hypot(xx - x, yy - y)
    ring = (d >= r0) & (d <= r1)
    if others is not None and len(others):
        for ox, oy, orad in others:
            ring &= (xx - ox) ** 2 + (yy - oy) ** 2 > (orad + 2) ** 2
    patch = hsv[y0:y1, x0:x1].astype(int)
    return patch[d <= r_in], patch[ring]


def bead_colour(inner) -> tuple[int, float, float]:
    """Circular mean hue, median S and V of a bead's inner HSV pixels (highlights out)."""
    p = inner[inner[:, 1] >= 40] if (inner[:, 1] >= 40).sum() >= 3 else inner
    if len(p) == 0:
        return 0, 0.0, 0.0
    ang = p[:, 0] * (np.pi / 90)
    hue = int(round(np.angle(np.exp(1j * ang).mean()) * 90 / np.pi)) % 180
    return hue, float(np.median(p[:, 1])), float(np.median(p[:, 2]))


def ring_pass(inner, ring) -> float:
    """The least fraction of ``ring`` that any box around the bead's own ``inner`` colour
    passes while keeping most of the bead: its hue range (5-95 % +/-3) with saturation
    and value floors at the bead's 10th, 20th or 30th percentile (value x 0.9). A
    candidate of the ring's own hue whose median chroma is not :data:`MIN_CONTRAST`
    above the ring's median passes it all (1.0)."""
    if len(ring) == 0:
        return 0.0
    p = inner[inner[:, 1] >= 40]
    if len(p) < 3:
        return 1.0
    hue, _, _ = bead_colour(p)
    rel = np.sort((p[:, 0] - hue + 90) % 180 - 90)
    q = np.array([0.05, 0.1, 0.2, 0.3, 0.95]) * (len(p) - 1)
    lo, hi = rel[int(q[0])] - 3, rel[int(np.ceil(q[4]))] + 3
    rr = (ring[:, 0] - hue + 90) % 180 - 90
    hue_ok = (rr >= lo) & (rr <= hi)
    s = np.sort(p[:, 1])[q[1:4].astype(int)]
    v = 0.9 * np.sort(p[:, 2])[q[1:4].astype(int)]
    rs, rv = ring[hue_ok, 1], ring[hue_ok, 2]
    if len(rs) == 0:
        return 0.0
    chroma = float(np.median(p[:, 1] * p[:, 2])) / 255
    if hue_ok.mean() > 0.3 and chroma - float(np.median(rs * rv)) / 255 < max(
        MIN_CONTRAST[0], MIN_CONTRAST[1] * chroma
    ):
        return 1.0  # of the ring's hue and hardly more colourful: a patch of it, not a bead
    passed = (rs[None, None, :] >= s[:, None, None]) & (rv[None, None, :] >= v[None, :, None])
    return float(passed.sum(axis=2).min()) / len(ring)


def stands_out(hsv, blobs: Blobs) -> tuple[np.ndarray, np.ndarray]:
    """Which candidates stand out from the ring just outside them, and their colours.

    The ring is 2 to 5 px beyond each candidate's radius (from its area), without
    other candidates' discs; a candidate stands out when :func:`ring_pass` is at
    most :data:`RING_PASS`.

    Returns
    -------
    ok : ndarray of bool, shape (n,)
    colour : ndarray, shape (n, 3)
        Hue, S and V of each candidate (:func:`bead_colour`).
    """
    n = len(blobs)
    ok = np.zeros(n, bool)
    colour = np.zeros((n, 3))
    r = np.sqrt(blobs.area / np.pi)
    discs = np.column_stack([blobs.centre, r])
    reach = np.abs(blobs.centre[:, None] - blobs.centre[None]).max(axis=2) < (r[:, None] + r[None] + 8)
    np.fill_diagonal(reach, False)
    for k in range(n):
        inner, ring = _disc_pixels(
            hsv, blobs.centre[k], max(0.6 * r[k], 1.0), r[k] + 2, r[k] + 5, discs[reach[k]]
        )
        if len(inner) == 0:
            continue
        colour[k] = bead_colour(inner)
        ok[k] = ring_pass(inner, ring) <= RING_PASS
    return ok, colour


def colour_family(colour) -> np.ndarray:
    """bool (n,): the candidates of the commonest colour (hue within :data:`FAMILY_HUE`,
    saturation within :data:`FAMILY_SAT` of the candidate with the most such neighbours)."""
    c = np.asarray(colour, float).reshape(-1, 3)
    if len(c) == 0:
        return np.zeros(0, bool)
    near = (hue_distance(c[:, None, 0].astype(int), c[None, :, 0].astype(int)) <= FAMILY_HUE) & (
        np.abs(c[:, None, 1] - c[None, :, 1]) <= FAMILY_SAT
    )
    return near[int(np.argmax(near.sum(axis=1)))]


def warm_candidates(hsv, hue: int) -> Blobs:
    """Bead candidates of ``hue`` that stand out from their surroundings, of one colour:
    the regions of both ladders (saturation and chroma) that stand out
    (:func:`stands_out`), one per place (the larger where two overlap), of the
    commonest colour (:func:`colour_family`)."""
    parts, colours = [], []
    for chroma in (False, True):
        cands = remeasure(hsv, hue, level_candidates(hsv, hue, chroma=chroma).blobs, chroma)
        ok, colour = stands_out(hsv, cands)
        parts.append(cands.take(ok))
        colours.append(colour[ok])
    blobs = Blobs.concat(parts)
    if not len(blobs):
        return blobs
    colour = np.concatenate(colours)
    keep = _one_per_place(blobs)
    blobs, colour = blobs.take(keep), colour[keep]
    return blobs.take(colour_family(colour))


def _one_per_place(blobs: Blobs) -> np.ndarray:
    """Indices of the blobs to keep where several cover one place: a blob whose centre lies
    in a larger blob's box goes."""
    c, b, a = blobs.centre, blobs.box, blobs.area
    inside = (
        (c[:, None, 0] >= b[None, :, 0] - 0.5)
        & (c[:, None, 0] <= b[None, :, 2] - 0.5)
        & (c[:, None, 1] >= b[None, :, 1] - 0.5)
        & (c[:, None, 1] <= b[None, :, 3] - 0.5)
    )
    n = len(a)
    bigger = (a[None, :] > a[:, None]) | (
        (a[None, :] == a[:, None]) & (np.arange(n)[None, :] < np.arange(n)[:, None])
    )
    return np.flatnonzero(~(inside & bigger).any(axis=1))


# -- checking a labelled face ---------------------------------------------------------


def bead_colours(image, neutral, radii) -> np.ndarray:
    """Hue, S and V (:func:`bead_colour`) of each bead, (n, 3), from its inner pixels."""
    hsv = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2HSV)
    out = np.zeros((len(neutral), 3))
    for k, (c, r) in enumerate(zip(np.asarray(neutral, float), np.asarray(radii, float))):
        inner, _ = _disc_pixels(hsv, c, max(0.6 * r, 1.0), r + 2, r + 5)
        if len(inner):
            out[k] = bead_colour(inner)
    return out


def check_beads(image, neutral, radii) -> str:
    """Why the labelled beads are not to be trusted ("" when they are).

    Each of the 14 must be the colour of the others (hue within
    :data:`FAMILY_HUE`, saturation within :data:`BEAD_SAT` of their median)
    and stand out from the ring just outside it (:func:`ring_pass`): a lip bead
    hidden in lipstick, and a blob of another shade or a patch of the lips taken
    for it, is refused here (lip beads are checked first).

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8 BGR
    neutral : ndarray, shape (14, 2)
        Labelled centres ``(x, y)``.
    radii : ndarray, shape (14,)
    """
    m = np.asarray(neutral, float)
    r = np.asarray(radii, float)
    hsv = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2HSV)
    discs = np.column_stack([m, r])
    colour = np.zeros((N_MARKERS, 3))
    out = np.zeros(N_MARKERS, bool)
    for k in range(N_MARKERS):
        inner, ring = _disc_pixels(
            hsv, m[k], max(0.6 * r[k], 1.0), r[k] + 2, r[k] + 5, np.delete(discs, k, 0)
        )
        if len(inner):
            colour[k] = bead_colour(inner)
            out[k] = ring_pass(inner, ring) <= RING_PASS
    hue = int(round(np.angle(np.exp(1j * colour[:, 0] * np.pi / 90).mean()) * 90 / np.pi)) % 180
    off = (hue_distance(colour[:, 0].astype(int), hue) > FAMILY_HUE) | (
        np.abs(colour[:, 1] - np.median(colour[:, 1])) > BEAD_SAT
    )
    # lip beads first: they are the ones red lips hide
    order = [12, 13, 10, 11] + [k for k in range(N_MARKERS) if k not in (10, 11, 12, 13)]
    for k in order:
        if off[k]:
            return (
                f"the bead at {PERFORMER_NAMES[k]} is not the colour of the other beads (is that bead "
                "hidden and something else taken for it?)"
            )
    for k in order:
        if not out[k]:
            return (
                f"the bead at {PERFORMER_NAMES[k]} cannot be told from the skin or lips around it; "
                "use green or blue beads"
            )
    return ""
