"""Marker recognition: HSV thresholding of sampled pixels, region growing, quality of match.

Only the pixels examined are converted to HSV: the sample lattice of a search
pass, then a small window around each sample that passed. Region growing is a
connected component (8-connectivity) of the window's thresholded pixels that
contains the seed; all windows of a pass are stacked into one mosaic, separated
by empty rows, so one OpenCV call labels every window at once.

A specular highlight is white: it fails the colour test and leaves a hole in the
bead's mask, which would pull a plain centroid away from it. Holes (background
not connected to the window border) are filled before the centroid is taken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from tracker_server.vision import kernels

# How much looser region growing is than the seed test: hue +/- 0 (red beads sit some 15 hue
# steps from skin and red lips, whose saturation is close to theirs), S as it is, V x 0.7.
GROW_SLACK = (0, 1.0, 0.7)
# Images narrower than this (px) and no larger than _FLAT_MAX pixels are converted as one
# row; larger ones keep their rows, which OpenCV may share between threads
_NARROW = 256
_FLAT_MAX = 1 << 16


@dataclass(frozen=True)
class ColourBounds:
    """Lower and upper OpenCV HSV bounds; ``low[0] > high[0]`` wraps the hue (red).

    ``grow_v`` is how far region growing lowers the V bound (a factor; 1: not at all,
    for bounds learned tightly from the beads, whose dark rims must not reach dark red
    shadows and lips).
    """

    low: tuple[int, int, int]
    high: tuple[int, int, int]
    grow_v: float = GROW_SLACK[2]

    @property
    def wraps(self) -> bool:
        return self.low[0] > self.high[0]

    def mask_hsv(self, hsv: np.ndarray) -> np.ndarray:
        """uint8 mask (255 pass) of an HSV image of shape (h, w, 3)."""
        lo, hi = self.low, self.high
        if not self.wraps:
            return cv2.inRange(hsv, lo, hi)
        a = cv2.inRange(hsv, (lo[0], lo[1], lo[2]), (179, hi[1], hi[2]))
        b = cv2.inRange(hsv, (0, lo[1], lo[2]), (hi[0], hi[1], hi[2]))
        return cv2.bitwise_or(a, b)

    def mask_bgr(self, bgr: np.ndarray) -> np.ndarray:
        """uint8 mask of BGR pixels, shape (h, w, 3) -> (h, w): converts only these pixels."""
        h, w = bgr.shape[:2]
        if w < _NARROW and h * w <= _FLAT_MAX:
            # cvtColor pays about 0.2 us per row: a tall, narrow mosaic of search windows
            # costs ten times its pixels' worth, so convert its pixels as one row
            flat = bgr.reshape(1, h * w, 3)
            return self.mask_hsv(cv2.cvtColor(flat, cv2.COLOR_BGR2HSV)).reshape(h, w)
        return self.mask_hsv(cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV))

    @cached_property
    def growing(self) -> ColourBounds:
        """Looser bounds for region growing (hysteresis): seeds must pass the bounds
        themselves, but a bead's blurred, shaded or compressed rim, whose colour is
        washed out by the skin around it, still joins its region."""
        lo, hi = self.low, self.high
        dh = GROW_SLACK[0]
        if hi[0] - lo[0] + 2 * dh >= 179 and not self.wraps:
            h0, h1 = 0, 179
        else:
            h0, h1 = (lo[0] - dh) % 180, (hi[0] + dh) % 180
        return ColourBounds(
            (h0, int(lo[1] * GROW_SLACK[1]), min(lo[2], max(40, int(lo[2] * self.grow_v)))),
            (h1, hi[1], hi[2]),
            1.0,
        )


@dataclass
class Blobs:
    """Regions grown from seeds, one row per distinct region.

    Attributes
    ----------
    centre : ndarray, shape (n, 2)
        Sub-pixel centroid ``(x, y)`` of the hole-filled region, image px.
    area : ndarray, shape (n,)
        Pixels in the hole-filled region (estimated from the samples when ``step`` > 1).
    box : ndarray, shape (n, 4)
        ``(x0, y0, x1, y1)`` inclusive-exclusive bounding box, image px.
    clipped : ndarray of bool, shape (n,)
        The region reaches the window border: it may be larger than measured.
    """

    centre: np.ndarray
    area: np.ndarray
    box: np.ndarray
    clipped: np.ndarray

    def __len__(self):
        return len(self.area)

    @classmethod
    def empty(cls) -> Blobs:
        return cls(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 4), int), np.zeros(0, bool))

    def take(self, idx) -> Blobs:
        return Blobs(self.centre[idx], self.area[idx], self.box[idx], self.clipped[idx])

    @staticmethod
    def concat(parts) -> Blobs:
        parts = [p for p in parts if len(p)]
        if not parts:
            return Blobs.empty()
        return Blobs(
            np.concatenate([p.centre for p in parts]),
            np.concatenate([p.area for p in parts]),
            np.concatenate([p.box for p in parts]),
            np.concatenate([p.clipped for p in parts]),
        )

    def size(self) -> np.ndarray:
        """Width and height of the bounding boxes, shape (n, 2)."""
        return self.box[:, 2:] - self.box[:, :2]


def components(mask: np.ndarray):
    """``cv2.connectedComponentsWithStats`` of a uint8 mask (h, w), 8-connectivity.

    A mask of fewer than 65536 pixels cannot have more labels than 16 bits hold, and
    OpenCV labels it twice as fast with 16-bit labels (the same algorithm, the same
    labels, stats and centroids).
    """
    ltype = cv2.CV_16U if mask.size < 65536 else cv2.CV_32S
    return cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=ltype)


def sample_pass(image, bounds: ColourBounds, rects, stride: int, first: bool):
    """Threshold one sampling pass over rectangles; one seed per cluster of passing samples.

    Pass ``first`` samples the lattice of ``stride`` (aligned to image
    coordinates); a later pass at ``stride`` samples only the points of that
    lattice that are not on the lattice of ``2 * stride`` (examined before), so no
    pixel is visited twice. The samples of each rectangle (and sub-lattice) keep
    their grid layout, stacked into one small canvas: the passing samples that
    touch on the lattice belong to one bead, and each such cluster gives one
    seed, the passing sample nearest its middle.

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8 BGR
    rects : sequence of (x0, y0, x1, y1)
        Integer rectangles, clipped to the image.
    stride : int
    first : bool

    Returns
    -------
    seeds : ndarray, shape (n, 2), int
        ``(x, y)`` of one passing sample per cluster.
    owner : ndarray, shape (n,), int
        Index into ``rects`` of each seed.
    n_samples : int
        Pixels examined.
    """
    offsets = ((0, 0),) if first else ((stride, 0), (0, stride), (stride, stride))
    step = stride if first else 2 * stride
    views, meta, row0 = [], [], [0]
    width = n_samples = 0
    for r, (x0, y0, x1, y1) in enumerate(rects):
        for ox, oy in offsets:
            # first lattice point >= x0 with x = ox (mod step)
            sx = x0 + (ox - x0) % step
            sy = y0 + (oy - y0) % step
            if sx >= x1 or sy >= y1:
                continue
            v = image[sy:y1:step, sx:x1:step]
            hh, ww = v.shape[:2]
            views.append(v)
            meta.append((r, sx, sy))
            row0.append(row0[-1] + hh + 1)  # a blank row after each piece
            width = max(width, ww)
            n_samples += hh * ww
    if not views:
        return np.zeros((0, 2), int), np.zeros(0, int), 0
    canvas = np.zeros((row0[-1], width, 3), np.uint8)
    for v, r in zip(views, row0):
        canvas[r : r + v.shape[0], : v.shape[1]] = v
    mask = bounds.mask_bgr(canvas)
    if bounds.low[1] == 0 and bounds.low[2] == 0:  # black passes: blank out the padding
        valid = np.zeros(mask.shape, bool)
        for v, r in zip(views, row0):
            valid[r : r + v.shape[0], : v.shape[1]] = True
        mask[~valid] = 0
    n, lab, stats, cents = components(mask)
    if n <= 1:
        return np.zeros((0, 2), int), np.zeros(0, int), n_samples
    cxy = np.rint(cents[1:]).astype(int)
    cx, cy = cxy[:, 0], cxy[:, 1]
    bad = np.flatnonzero(lab[cy, cx] != np.arange(1, n))
    for i in bad.tolist():  # a ring or a crescent: take any sample of the cluster
        x, y, w, h = stats[i + 1, :4]
        ys, xs = np.nonzero(lab[y : y + h, x : x + w] == i + 1)
        k = int(np.argmin((ys + y - cents[i + 1, 1]) ** 2 + (xs + x - cents[i + 1, 0]) ** 2))
        cx[i], cy[i] = xs[k] + x, ys[k] + y
    r0 = np.array(row0)
    piece = np.searchsorted(r0, cy, side="right") - 1
    m = np.array(meta)[piece]
    cxy[:, 1] -= r0[piece]
    # (x, y): the piece's first sample plus the lattice steps to this one
    m[:, 1:] += cxy * step
    return m[:, 1:], m[:, 0], n_samples


_KERNEL = np.ones((3, 3), np.uint8)
_KERNEL5 = np.ones((5, 5), np.uint8)
MIN_STRENGTH = 12  # grey levels along the colour axis: less is no bead to weigh by
_REP = cv2.BORDER_REPLICATE  # morphology at window edges: replicate (cheaper than the default)


def grow(
    image, bounds: ColourBounds, seeds: np.ndarray, window: int, step: int = 1
) -> tuple[Blobs, np.ndarray]:
    """Grow the connected region of passing pixels around each seed.

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8 BGR
    seeds : ndarray, shape (n, 2), int
        ``(x, y)`` of pixels that passed the threshold.
    window : int
        Side of the square window examined around each seed, in samples.
    step : int
        Sample spacing inside the window (large beads in large images are grown
        on a coarser grid so the cost does not grow with resolution).

    Returns
    -------
    blobs : Blobs
        Distinct regions (seeds that grew the same region give one row).
    seed_blob : ndarray, shape (n,), int
        Row of ``blobs`` each seed grew, -1 if the seed did not pass.
    """
    n = len(seeds)
    if n == 0:
        return Blobs.empty(), np.zeros(0, int)
    img = image[::step, ::step] if step > 1 else image
    hs, ws = img.shape[:2]
    k = int(min(window, hs - 2, ws - 1))
    sx = seeds[:, 0] // step
    sy = seeds[:, 1] // step
    # each window: a separator row above and below and a separator column on the right
    ox = np.minimum(np.maximum(sx - k // 2, 0), ws - k - 1)
    oy = np.minimum(np.maximum(sy - k // 2, 1), hs - k - 1) - 1
    s0, s1, s2 = img.strides
    shape = (hs - k - 1, ws - k, k + 2, k + 1, 3)
    if img.flags.c_contiguous:  # the cheap way to make the same view
        view = np.ndarray(shape, np.uint8, img, 0, (s0, s1, s0, s1, s2))
    else:
        view = np.lib.stride_tricks.as_strided(img, shape, (s0, s1, s0, s1, s2))
    rows_per = k + 2
    # the windows side by side (each transposed: x down, y across): OpenCV's filters pay
    # per row, and the closing, the flood and the labelling do not care which way a
    # window lies (symmetric kernels, replicated borders)
    mask = bounds.growing.mask_bgr(view[oy, ox].reshape(n * rows_per, k + 1, 3))
    mos = np.ascontiguousarray(mask.reshape(n, rows_per, k + 1).transpose(2, 0, 1)).reshape(k + 1, -1)
    m3 = mos.reshape(k + 1, n, rows_per)
    # close one-pixel gaps in a bead's rim (noise, a highlight reaching the edge) so the
    # hole it encloses is filled; closing leaves a disc's outline as it was. The
    # separators (still holding image pixels) are blanked afterwards.
    cv2.morphologyEx(mos, cv2.MORPH_CLOSE, _KERNEL, dst=mos, borderType=cv2.BORDER_REPLICATE)
    m3[:, :, 0] = 0
    m3[:, :, -1] = 0
    m3[-1] = 0
    # fill holes (specular highlights): the outside is what a flood from a separator reaches
    cv2.floodFill(mos, None, (0, 0), 128, flags=4)
    filled = cv2.compare(mos, 128, cv2.CMP_NE)  # type: ignore[call-overload]  # scalar operand: see colour_share
    _, lab, stats, cents = components(filled)
    top = np.arange(n) * rows_per
    sl = lab[sx - ox, top + (sy - oy)]
    st = stats[sl]  # of the transposed windows: (y, x, h, w, area), y counted from the top
    ly = st[:, 0] - top
    lx = st[:, 1]
    w, h = st[:, 3], st[:, 2]
    clipped = (lx == 0) | (lx + w >= k) | (ly <= 1) | (ly + h >= k + 1)
    box = np.empty((n, 4), st.dtype)
    box[:, 0] = ox + lx
    box[:, 1] = oy + ly
    box[:, 2] = box[:, 0] + w
    box[:, 3] = box[:, 1] + h
    if step > 1:
        box *= step
    ce = cents[sl]
    centre = np.empty((n, 2))
    centre[:, 0] = ox + ce[:, 1]
    centre[:, 1] = oy + ce[:, 0] - top
    if step > 1:
        centre *= step
    area = st[:, 4] * float(step * step)
    ok = sl > 0
    seed_blob = np.full(n, -1)
    if not ok.any():
        return Blobs.empty(), seed_blob
    # the same bead grown from several seeds has the same box corner
    key = np.where(ok, box[:, 1] * 65536 + box[:, 0], -1)
    kl = key.tolist()
    if ok.all() and len(set(kl)) == n:  # the usual case: every seed grew its own bead
        return Blobs(centre, area, box, clipped), np.arange(n)
    uk, first, inv = np.unique(key, return_index=True, return_inverse=True)
    if uk[0] == -1:
        first, inv = first[1:], inv - 1
    seed_blob[:] = inv
    seed_blob[~ok] = -1
    return Blobs(centre[first], area[first], box[first], clipped[first]), seed_blob


def quality(
    blobs: Blobs,
    expected_area=None,
    expected_at=None,
    sigma=None,
    min_area: float = 2.0,
    max_area: float = np.inf,
) -> np.ndarray:
    """Quality of match in [0, 1] of each blob as a bead.

    The product of four scores: size (near ``expected_area``, or inside
    ``[min_area, max_area]`` when no expectation), width/height ratio (a bead is
    round), bounding-box fill (a disc fills pi/4 of its box), and distance from
    ``expected_at`` (Gaussian of width ``sigma``). A clipped blob (reaching its
    window's border, so perhaps larger) counts half.

    Parameters
    ----------
    blobs : Blobs, n rows
    expected_area : float or ndarray (n,), optional
    expected_at : ndarray, shape (n, 2) or (2,), optional
    sigma : float or ndarray (n,), optional

    Returns
    -------
    ndarray, shape (n,)
    """
    a = blobs.area
    b = blobs.box
    bw = b[:, 2] - b[:, 0]
    bh = b[:, 3] - b[:, 1]
    if expected_area is not None:
        lr = np.log(np.maximum(a, 0.5) / np.maximum(expected_area, 1.0))
        q = np.exp(lr * lr * (-0.5 / 0.49))
        q[a < min_area] = 0.0
    else:
        q = ((a >= min_area) & (a <= max_area)).astype(float)
    # round: w/h ratio above 0.65 scores 1; tiny beads (a 2x1 run) are exempt
    r = np.minimum(bw, bh) / np.maximum(np.maximum(bw, bh), 1)
    q *= np.where(a <= 4, 1.0, np.minimum(np.maximum((r - 0.3) * (1 / 0.35), 0.0), 1.0))
    # filled: a disc fills 0.785 of its box, a ring or an L far less
    q *= np.minimum(np.maximum((a / np.maximum(bw * bh, 1) - 0.4) * 4.0, 0.0), 1.0)
    q[blobs.clipped] *= 0.5
    if expected_at is not None:
        d2 = ((blobs.centre - expected_at) ** 2).sum(axis=-1)
        q = q * np.exp(-0.5 * d2 / np.square(sigma))
    return q


def consistent_sizes(blobs: Blobs, factor: float = 4.0) -> np.ndarray:
    """bool (n,): blobs whose area is within ``factor`` of the median blob's.

    The beads of one face differ in apparent size by less than that (the reference
    beads are 1.6 times as wide); regions of skin or lips that pass the colour, or
    specks of noise, are far larger or smaller. Fewer than 4 blobs: all kept.
    """
    if len(blobs) < 4:
        return np.ones(len(blobs), bool)
    med = float(np.median(blobs.area))
    return (blobs.area >= med / factor) & (blobs.area <= med * factor)


def dedupe(blobs: Blobs) -> Blobs:
    """Drop blobs whose centre lies inside another, larger blob's box (same bead grown twice)."""
    if len(blobs) <= 1:
        return blobs
    c, b, a = blobs.centre, blobs.box, blobs.area
    inside = (
        (c[:, None, 0] >= b[None, :, 0])
        & (c[:, None, 0] < b[None, :, 2])
        & (c[:, None, 1] >= b[None, :, 1])
        & (c[:, None, 1] < b[None, :, 3])
    )
    bigger = (a[None, :] > a[:, None]) | (
        (a[None, :] == a[:, None]) & (np.arange(len(a))[None, :] < np.arange(len(a))[:, None])
    )
    drop = (inside & bigger).any(axis=1)
    return blobs.take(~drop)


# -- sub-pixel centres from the bead's own colour ------------------------------------------

_GREY = np.full(3, 1 / np.sqrt(3.0), np.float32)


def bead_radii(extent) -> np.ndarray:
    """Bead radii (n,) px from thresholded box sizes (n, 2) (a box spans about 2 r + 1)."""
    return np.maximum(0.5 * np.asarray(extent, float).mean(axis=1) - 0.25, 1.0)


def colour_axis(bead_bgr, background_bgr, around=None) -> tuple[np.ndarray, float]:
    """The BGR direction in which a bead differs from what surrounds it.

    Given the surrounding pixels ``around``, the direction that best separates the
    bead's colour from their mean relative to how much they vary along it (Fisher's
    discriminant, ``(C + lambda I)^-1 (bead - mean)``): skin, dark brows and lips
    differ from each other mostly in brightness and redness, and along the axis they
    all project alike, so none of them pulls the centre of a bead on its border.
    Without them:

    A pixel on a bead's rim is a mix ``a * bead + (1 - a) * behind`` (anti-aliasing,
    blur). What lies behind is skin, a dark brow, hair, lips: colours near the plane
    spanned by grey and the skin's colour (a brow is dark skin-toned hair). Along
    the normal of that plane all of them project to about zero whatever their
    brightness, so a pixel's projection is ``a`` times the bead's, and a weighted
    centroid over it does not lean towards a dark or a light neighbour. When the bead's
    colour lies in that plane too (orange beads have the skin's hue), the axis falls
    back to the bead's chroma minus the background's.

    Parameters
    ----------
    bead_bgr, background_bgr : array_like, shape (3,)
        Typical bead and surrounding colours (BGR, 0..255).
    around : ndarray, shape (m, 3), optional
        Pixels around the beads (BGR).

    Returns
    -------
    axis : ndarray, shape (3,), float32
        Unit BGR direction.
    contrast : float
        Bead minus background projected on ``axis`` (grey levels; small means the
        bead is hard to tell from what is around it).
    """
    b = np.asarray(bead_bgr, np.float64)
    g = np.asarray(background_bgr, np.float64)
    if around is not None and len(around) >= 20:
        px = np.asarray(around, np.float64).reshape(-1, 3)
        mean = px.mean(axis=0)
        cov = np.cov(px.T)
        n = np.linalg.solve(cov + (4.0 + 1e-3 * np.trace(cov)) * np.eye(3), b - mean)
        norm = np.linalg.norm(n)
        if norm > 1e-12:
            n = n / norm
            return n.astype(np.float32), float((b - mean) @ n)
    grey = _GREY.astype(np.float64)
    gp = g - (g @ grey) * grey
    bc = b - (b @ grey) * grey  # the bead's chroma
    n = bc.copy()
    if np.linalg.norm(gp) > 1e-6:
        e2 = gp / np.linalg.norm(gp)
        n = bc - (bc @ e2) * e2
    if np.linalg.norm(n) < 0.35 * max(float(np.linalg.norm(bc)), 1e-6):
        n = bc - gp  # in the skin plane: chroma difference
    norm = np.linalg.norm(n)
    if norm < 1e-6:
        return np.zeros(3, np.float32), 0.0
    n = n / norm
    return n.astype(np.float32), float((b - g) @ n)


def colour_share(pix, axis, n):
    """The bead's share of each pixel of ``n`` stacked windows, uint8 0..200, and each
    window's contrast (n,): its brightest projection less its faintest surroundings.

    ``pix`` (n * rows, cols, 3) BGR windows stacked vertically. A pixel's colour
    projected on ``axis``, less the projection of what lies just outside (the 5x5
    minimum of the 3x3 mean: skin, brow or lips, whatever their brightness), over
    the bead's own projection nearby less the same (its 3x3 maximum, so a shaded
    side weighs as much as a lit one; never less than half the window's brightest
    less the same, so the background next to a rim does not normalise itself to 1);
    shares 0.15..0.85 map to 0..200.
    """
    m = np.empty((1, 4), np.float32)  # projection halved and offset to fit uint8 (|axis| = 1)
    m[0, :3] = axis
    m[0, :3] *= 0.5
    m[0, 3] = 128.0
    rows, cols = pix.shape[:2]
    # the windows side by side, each transposed: OpenCV's filters pay per row, and these
    # (symmetric kernels, replicated borders) give the transpose of the stacked result
    # (OpenCV projects float pixels several times faster than uint8 ones onto one channel;
    # rounded and saturated to uint8 the same way)
    proj = cv2.add(cv2.transform(pix.astype(np.float32), m), 0.0, dtype=cv2.CV_8U)
    c = np.ascontiguousarray(proj.T)  # (cols, n * rows) uint8
    top = cv2.dilate(c, _KERNEL, borderType=_REP)
    low = cv2.erode(cv2.blur(c, (3, 3), borderType=_REP), _KERNEL5, borderType=_REP)
    low3 = low.reshape(cols, n, -1)
    peak = top.reshape(cols, n, -1).max(axis=0).max(axis=1)  # (quicker than axis=(0, 2))
    # over half the bead's contrast against this pixel's surroundings at least
    floor = ((peak[:, None] - low3) >> 1).reshape(cols, -1)  # peak >= low
    den = cv2.max(cv2.max(cv2.subtract(top, low), floor), 1.0)
    # 0.15 -> 0 and 0.85 -> 200
    # (a scalar operand, which OpenCV takes and its type stubs do not list)
    share = cv2.subtract(cv2.divide(cv2.subtract(c, low), den, scale=200.0 / 0.7), 43)  # type: ignore[call-overload]
    share = np.ascontiguousarray(cv2.min(share, 200).T)
    return share, 2 * (peak.astype(np.int32) - low3.min(axis=0).min(axis=1))


def refine_centres(
    image, centres, radii, axis, step: int = 1, compiled: bool | None = None, decoded=None, outside=None
) -> np.ndarray:
    """Sub-pixel bead centres from the bead's own colour, not from a threshold.

    Each pixel within ``radius + 2`` of the first estimate is weighted by the
    bead's share of it (:func:`colour_share`: its colour along ``axis`` against
    what lies just outside and the bead's own shading nearby); pixels well inside
    the bead weigh 1 (a specular highlight there is no hole). A dark brow under
    the bead's rim does not pull the centre as a threshold's mask does.

    The weighted centroid is exact in one step whatever the first estimate's
    error, as long as the forced interior (``radius - 1.25``) lies inside the
    bead and the support holds all of it: within about 0.75 px.

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8 BGR, C-contiguous
    centres : ndarray, shape (n, 2)
        First estimates ``(x, y)``.
    radii : ndarray, shape (n,)
        Bead radii, px.
    axis : ndarray, shape (3,)
        Unit BGR colour direction.
    step : int
        Work on every ``step``-th pixel (large beads in large images, so the cost
        does not grow with resolution).
    compiled : bool, optional
        Use the compiled kernel (:func:`kernels.refine`, the same weights in one
        call); None: whenever numba is there.
    decoded, outside : ndarray, optional
        With the kernel: the rectangles (m, 4) of ``image`` that are right, and a (1,)
        bool set when a window reaches beyond them (:func:`kernels.search`).

    Returns
    -------
    ndarray, shape (n, 2)
        Refined ``(x, y)``; a bead whose weights vanish or whose colour barely stands
        out (:data:`MIN_STRENGTH`), or one at the image border, keeps its first estimate.
    """
    if compiled is None:
        compiled = kernels.AVAILABLE
    if compiled:
        rad = np.array(np.broadcast_to(np.asarray(radii, np.float32), (len(centres),)))
        c = np.asarray(centres, np.float64).reshape(-1, 2)
        if decoded is None:
            decoded = np.array([[0, 0, image.shape[1], image.shape[0]]], np.int64)
        if outside is None:
            outside = np.zeros(1, np.bool_)
        sub = image[::step, ::step] if step > 1 else image
        out = kernels.refine(
            kernels.frozen(sub), c / step, rad / np.float32(step), np.asarray(axis, np.float32), MIN_STRENGTH,
            step, decoded, outside,
        )  # fmt: skip
        return out * step if step > 1 else out
    if step > 1:
        out = refine_centres(
            image[::step, ::step],
            np.asarray(centres, np.float64) / step,
            np.asarray(radii, np.float32) / step,
            axis,
            compiled=False,
        )
        return out * step
    c0 = np.asarray(centres, np.float64)
    n = len(c0)
    if n == 0:
        return c0.copy()
    h, w = image.shape[:2]
    rad = np.asarray(radii, np.float32)
    if rad.ndim == 0:
        rad = np.full(n, rad, np.float32)
    R = int(math.ceil(float(rad.max()) + 2.5))
    K = 2 * R + 1
    if K + 1 >= min(h, w):
        return c0.copy()
    ci = np.rint(c0).astype(int)
    o = ci - R  # window origins (x, y)
    inside = ((o >= 0) & (o + K <= (w, h))).all(axis=1)
    if not inside.all():
        o = np.minimum(np.maximum(o, 0), (w - K, h - K))
    s0, s1, s2 = image.strides
    shape = (h - K + 1, w - K + 1, K, K, 3)
    if image.flags.c_contiguous:  # the cheap way to make the same view
        view = np.ndarray(shape, np.uint8, image, 0, (s0, s1, s0, s1, s2))
    else:
        view = np.lib.stride_tricks.as_strided(image, shape, (s0, s1, s0, s1, s2), writeable=False)
    win = view[o[:, 1], o[:, 0]].reshape(n * K, K, 3)  # windows stacked
    share, strength = colour_share(win, axis, n)
    share = share.reshape(n, K, K)
    j = np.arange(-R, R + 1, dtype=np.float32)
    d = (o + R - c0).astype(np.float32)  # window centre - estimate
    dx = j + d[:, 0, None]  # (n, K): x - estimate
    dy = j + d[:, 1, None]
    d2 = (dy * dy)[:, :, None] + (dx * dx)[:, None, :]
    # weights: 1 well inside (highlights), the share in the rim, 0 outside the support
    inner = np.maximum(rad - 1.25, 0.0)
    inner *= inner
    outer = rad + 2.0
    outer *= outer
    # (shares never exceed 200, and the interior lies inside the support)
    wgt = np.maximum(share * (d2 <= outer[:, None, None]), (d2 <= inner[:, None, None]) * np.uint8(200))
    wf = wgt.astype(np.float32)  # sums of at most 200 K^2: exact in float32
    sx = wf.sum(axis=1)  # (n, K) column sums
    sy = wf.sum(axis=2)
    s = sx.sum(axis=1)
    ok = inside & (s > 200.0) & (strength >= MIN_STRENGTH)
    shift = np.empty((n, 2))  # (x, y) centroid - estimate
    shift[:, 0] = np.einsum("ij,ij->i", sx, dx)
    shift[:, 1] = np.einsum("ij,ij->i", sy, dy)
    shift /= np.maximum(s, 1.0)[:, None]
    np.minimum(np.maximum(shift, -1.5, out=shift), 1.5, out=shift)
    shift[~ok] = 0.0
    return c0 + shift
