"""Automatic bead colour calibration from the calibration frame.

Two steps. Guessing: the hues of strongly saturated pixels are histogrammed and
each clear peak becomes a candidate hue range to calibrate with (the bead colour
is the one under which the 14-marker layout is found). Learning: once the beads
are labelled, the HSV values of the pixels inside them give the bounds (robust
percentiles widened by a margin, the hue range wrapping for red), which are
printed for the user to keep in the config file.
"""

from __future__ import annotations

import cv2
import numpy as np

from tracker_server.vision.segmentation import ColourBounds, bead_radii, colour_axis


def guess_bounds(image, n=4) -> list[ColourBounds]:
    """Candidate bounds around the ``n`` strongest hue peaks of saturated pixels."""
    small = image[::2, ::2]
    hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV).reshape(-1, 3)
    sat = hsv[(hsv[:, 1] >= 110) & (hsv[:, 2] >= 60)]
    if len(sat) < 10:
        return []
    hist = np.bincount(sat[:, 0], minlength=180).astype(float)
    # circular smoothing over +/-3 hue steps
    k = np.exp(-0.5 * (np.arange(-4, 5) / 2.0) ** 2)
    sm = np.convolve(np.concatenate([hist[-4:], hist, hist[:4]]), k, mode="same")[4:-4]
    out = []
    for _ in range(n):
        h = int(np.argmax(sm))
        if sm[h] <= 0:
            break
        # narrow: skin and lips are only some 15 hue steps from red beads
        lo, hi = (h - 8) % 180, (h + 8) % 180
        out.append(ColourBounds((lo, 120, 60), (hi, 255, 255)))
        for dh in range(-15, 16):
            sm[(h + dh) % 180] = 0
    return out


def learn_bounds(image, centres, extents, margin=(8, 15, 20)) -> ColourBounds:
    """Bounds that cover the pixels inside the labelled beads.

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8 BGR
    centres : ndarray, shape (n, 2)
        Bead centres ``(x, y)``.
    extents : ndarray, shape (n, 2)
        Bead box width and height.
    margin : (int, int, int)
        Widening of the observed H, S and V ranges.
    """
    h, w = image.shape[:2]
    px, medians = [], []
    for (x, y), (ew, eh) in zip(centres, extents):
        r = max(1, int(0.3 * min(ew, eh)))
        xi, yi = int(round(x)), int(round(y))
        bead = image[max(0, yi - r) : min(h, yi + r + 1), max(0, xi - r) : min(w, xi + r + 1)].reshape(-1, 3)
        px.append(bead)
        b = cv2.cvtColor(bead.reshape(1, -1, 3), cv2.COLOR_BGR2HSV)[0].astype(float)
        hue = np.angle(np.exp(1j * b[:, 0] * (2 * np.pi / 180)).mean()) * 180 / (2 * np.pi) % 180
        medians.append((hue, np.median(b[:, 1]), np.median(b[:, 2])))  # hue: circular mean
    p = np.concatenate(px)
    hsv = cv2.cvtColor(p.reshape(1, -1, 3), cv2.COLOR_BGR2HSV).reshape(-1, 3).astype(int)
    # the dullest bead (shaded, blurred into red lips) sets how low S may go:
    # beads not labelled yet are likely duller still
    dull = np.min(medians, axis=0)
    hsv = hsv[hsv[:, 1] >= 40]  # highlights have no reliable hue
    # hue: from the beads' mean hues (their blurred rims drift towards the skin's hue,
    # and a range that reaches the skin would merge beads with the face)
    mh = np.array([m[0] for m in medians], float)
    ang = mh * (2 * np.pi / 180)
    mean = int(round(np.angle(np.exp(1j * ang).mean()) * 180 / (2 * np.pi))) % 180
    rel = (mh - mean + 90) % 180 - 90
    lo_h = int(mean + np.floor(rel.min()) - margin[0]) % 180
    hi_h = int(mean + np.ceil(rel.max()) + margin[0]) % 180
    slo = min(np.percentile(hsv[:, 1], 1) - margin[1], 0.6 * dull[1])
    # dark pixels have a noisy, random hue and saturation: never let V go below 50
    vlo = max(50.0, np.percentile(hsv[:, 2], 1) - margin[2])
    low = (lo_h, int(max(0, slo)), int(max(0, vlo)))
    high = (hi_h, 255, 255)
    return ColourBounds(low, high)


def sample_colours(image, centres, radii) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Median BGR colour inside the beads and in a ring just around them.

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8 BGR
    centres : ndarray, shape (n, 2)
        Bead centres ``(x, y)``.
    radii : ndarray, shape (n,)
        Bead radii, px.

    Returns
    -------
    bead, around : ndarray, shape (3,)
        Inside: within 0.6 radius; around: 2 to 6 px beyond the rim (skin, brows, lips).
    pixels : ndarray, shape (m, 3)
        The pixels around, BGR.
    """
    h, w = image.shape[:2]
    inner, ring = [], []
    for (x, y), r in zip(np.asarray(centres, float), np.asarray(radii, float)):
        R = int(np.ceil(r + 6))
        xi, yi = int(round(x)), int(round(y))
        x0, x1, y0, y1 = max(0, xi - R), min(w, xi + R + 1), max(0, yi - R), min(h, yi + R + 1)
        if x1 <= x0 or y1 <= y0:
            continue
        yy, xx = np.mgrid[y0:y1, x0:x1]
        d = np.hypot(xx - x, yy - y)
        patch = image[y0:y1, x0:x1]
        inner.append(patch[d <= 0.6 * r])
        ring.append(patch[(d >= r + 2) & (d <= r + 6)])
    if not inner or not sum(len(p) for p in inner) or not sum(len(p) for p in ring):
        return np.zeros(3), np.zeros(3), np.zeros((0, 3))
    around = np.concatenate(ring)
    return np.median(np.concatenate(inner), axis=0), np.median(around, axis=0), around


def centre_axis(image, centres, extent) -> tuple[np.ndarray, float]:
    """The colour axis (3,) for :func:`segmentation.refine_centres` and its contrast, learned
    from the labelled beads of a calibration frame and what surrounds them."""
    bead, around, pixels = sample_colours(image, centres, bead_radii(extent))
    return colour_axis(bead, around, pixels)


# A colour is told from skin when bounds exist that keep most of the beads' own
# pixels and almost none of the skin, brows and lips around them.
MAX_SKIN_PASS = 0.002  # fraction of the surroundings a bead colour may also cover
MIN_BEAD_KEEP = 0.6  # fraction of the beads' pixels the tight bounds must keep


class IndistinctColour(ValueError):
    """The bead colour cannot be told from the skin or lips around the beads; ``str()``
    is the message for the user (it recommends green or blue beads)."""


def _pixels(image, centres, radii):
    """HSV of the beads' inner pixels (n, 3) and of their surroundings (m, 3), int."""
    h, w = image.shape[:2]
    c = np.asarray(centres, float)
    r = np.asarray(radii, float)
    R = int(np.ceil(3 * r.max() + 7))
    inner, ring = [], []
    for (x, y), rk in zip(c, r):
        xi, yi = int(round(x)), int(round(y))
        x0, x1, y0, y1 = max(0, xi - R), min(w, xi + R + 1), max(0, yi - R), min(h, yi + R + 1)
        if x1 <= x0 or y1 <= y0:
            continue
        yy, xx = np.mgrid[y0:y1, x0:x1]
        d = np.hypot(xx - x, yy - y)
        far = np.ones(d.shape, bool)
        for (x2, y2), r2 in zip(c, r):  # no pixel of any bead (or its rim) in the surroundings
            far &= np.hypot(xx - x2, yy - y2) > r2 + 3
        patch = image[y0:y1, x0:x1]
        inner.append(patch[d <= 0.6 * rk])
        ring.append(patch[far & (d <= 3 * rk + 6)])
    return _to_hsv(inner), _to_hsv(ring)


def _to_hsv(patches: list[np.ndarray]) -> np.ndarray:
    """The BGR pixels of all patches as one (N, 3) int array of (H, S, V)."""
    return cv2.cvtColor(np.concatenate(patches).reshape(1, -1, 3), cv2.COLOR_BGR2HSV)[0].astype(int)


def tighten(
    image, centres, radii, bounds: ColourBounds, missing: int = 0, extra=None, max_pass: float = MAX_SKIN_PASS
) -> ColourBounds:
    """Bounds as tight as the labelled beads allow, so that skin and lips fail them.

    The hue range becomes the beads' own (2-98 % of their inner pixels, +/-2), the
    value lower bound 0.6 of the beads' dullest (5 %), and the saturation lower bound rises to the lowest value at which at most
    :data:`MAX_SKIN_PASS` of the skin, brows and lips around the beads still pass,
    never below the given bound. Red and orange beads sit a few hue steps from
    skin and lips; what tells them apart is that they are far more saturated.
    When that keeps too little of the beads (dark red shadows and dim lips as
    saturated as the beads), brighter value floors and the beads' narrower hue
    range (5-95 %, +/-1) are tried too, with the saturation floor found again for
    each: the first, dullest floor that keeps enough of the beads is taken.

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8 BGR
    centres : ndarray, shape (n, 2)
        Labelled bead centres ``(x, y)``.
    radii : ndarray, shape (n,)
    bounds : ColourBounds
        The bounds the beads were found with.
    missing : int
        Beads not labelled yet (hidden in the lips or skin): their pixels may lie
        around the labelled ones, so that many beads' area more of the surroundings
        may pass.
    extra : ndarray, shape (m, 3), optional
        More HSV pixels that must fail the bounds as the surroundings do (the skin
        measured between the beads).
    max_pass : float
        The fraction of the surroundings the bounds may pass (default
        :data:`MAX_SKIN_PASS`; looser bounds for colour smeared by JPEG).

    Raises
    ------
    IndistinctColour
        No bounds keep :data:`MIN_BEAD_KEEP` of the beads' pixels while passing at
        most :data:`MAX_SKIN_PASS` of the surroundings.
    """
    r = np.asarray(radii, float)
    # a bead merged with lips must not widen the sample: no radius over twice the median
    bead, ring = _pixels(image, centres, np.minimum(r, 2 * float(np.median(r))))
    if extra is not None and len(extra):
        ring = np.concatenate([ring, np.asarray(extra, int).reshape(-1, 3)])
    bead = bead[bead[:, 1] >= 40]  # highlights have no reliable hue
    if len(bead) < 20 or len(ring) < 20:
        return bounds
    ang = bead[:, 0] * (np.pi / 90)
    mean = int(round(np.angle(np.exp(1j * ang).mean()) * 90 / np.pi)) % 180
    rb = (bead[:, 0] - mean + 90) % 180 - 90
    rg = (ring[:, 0] - mean + 90) % 180 - 90
    allowed = max_pass + missing * 0.25 * np.pi * float(np.median(r)) ** 2 / len(ring)
    # dark red shadows (a mouth corner, a nostril) pass a red bead's hue and saturation:
    # the value may not drop below 0.6 of the dullest beads' (shading, motion)
    v0 = int(max(bounds.low[2], 0.6 * np.percentile(bead[:, 2], 5)))
    v_top = max(v0, int(0.85 * np.percentile(bead[:, 2], 25)))
    first = None
    for lo, hi in (
        (int(np.floor(np.percentile(rb, 2))) - 2, int(np.ceil(np.percentile(rb, 98))) + 2),
        (int(np.floor(np.percentile(rb, 5))) - 1, int(np.ceil(np.percentile(rb, 95))) + 1),
    ):
        for vlo in [v0] + list(range(v0 + 10, v_top + 1, 10)):
            s_lo, keep, skin = _saturation_floor(bead, ring, rb, rg, lo, hi, vlo, bounds.low[1], allowed)
            if first is None:
                first = (keep, skin)
            if keep >= MIN_BEAD_KEEP:
                return ColourBounds(
                    ((mean + lo) % 180, s_lo, vlo),
                    ((mean + hi) % 180, bounds.high[1], bounds.high[2]),
                    grow_v=1.0,
                )
    assert first is not None
    worth = first[1] * len(ring) / max(1.0, len(bead) / max(1, len(centres)))
    raise IndistinctColour(
        f"bead colour: hue {mean} cannot be told from the skin or lips around the beads "
        f"(any bounds that keep most of each bead also pass about {worth:.1f} beads' worth "
        f"of skin); use green or blue beads"
    )


def _saturation_floor(bead, ring, rb, rg, lo, hi, vlo, s_min, allowed) -> tuple[int, float, float]:
    """For a hue range (``lo..hi`` about the beads' mean, ``rb``/``rg`` the relative hues of
    the bead and ring pixels) and a value floor: the lowest saturation floor at which at
    most ``allowed`` of the ring passes (plus a margin), the share of the bead pixels it
    keeps, and the share of the ring that passes where the beads are still kept."""
    in_b = (rb >= lo) & (rb <= hi) & (bead[:, 2] >= vlo)
    in_g = (rg >= lo) & (rg <= hi) & (ring[:, 2] >= vlo)
    s_b = np.sort(bead[in_b, 1])
    s_g = np.sort(ring[in_g, 1])
    levels = np.arange(s_min, 256)
    keep = (len(s_b) - np.searchsorted(s_b, levels)) / len(bead)
    skin = (len(s_g) - np.searchsorted(s_g, levels)) / len(ring)
    ok = np.flatnonzero(skin <= allowed)
    s_lo = int(levels[ok[0]]) if len(ok) else 256
    if s_lo <= 255 and s_lo > s_min and len(s_b):
        # a margin above the skin's and lips' tail (noise, other frames' lighting), a
        # quarter of the way to the beads' typical saturation
        s_lo = int(min(s_lo + 0.25 * max(0.0, np.median(s_b) - s_lo), 255))
    if s_lo > 255:
        at = int(np.flatnonzero(keep >= MIN_BEAD_KEEP)[-1]) if (keep >= MIN_BEAD_KEEP).any() else 0
        return 256, 0.0, float(skin[at])
    at = int(np.flatnonzero(keep >= MIN_BEAD_KEEP)[-1]) if (keep >= MIN_BEAD_KEEP).any() else 0
    return s_lo, float(keep[s_lo - levels[0]]), float(skin[at])
