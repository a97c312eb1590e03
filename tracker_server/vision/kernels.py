"""Compiled per-pixel kernels of frame-to-frame tracking (numba).

Tracking a frame touches a few thousand pixels, but the array version of it
(:func:`segmentation.sample_pass`, :func:`segmentation.grow`,
:func:`segmentation.refine_centres`) pays for them in some two hundred small
numpy and OpenCV calls a frame, each costing microseconds whatever its size:
that overhead, not the pixels, was most of the tracker's cost. These kernels do
the same work in one compiled call per search and one per refinement.

The colour test reproduces OpenCV's 8-bit BGR -> HSV conversion exactly (its
fixed-point division tables, 12 fractional bits: the same H, S and V for every
one of the 2^24 colours), so a pixel passes here exactly when it passes
:meth:`segmentation.ColourBounds.mask_bgr`.

Compiled once per machine and cached beside this module (or in numba's
per-user cache where that is not writable); :func:`warm` compiles, or loads, at
start-up so the first tracked frame does not wait. Without numba (no wheel for
the platform), or with ``FACECAST_KERNELS=numpy`` in the environment,
:data:`AVAILABLE` is False and the tracker uses the array version.
"""

from __future__ import annotations

import os
import threading
import warnings
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

try:  # pragma: no cover - numba ships wheels for the supported platforms
    if os.environ.get("FACECAST_KERNELS", "").lower() == "numpy":
        raise ImportError("array version asked for")
    import numba

    AVAILABLE = True
except ImportError:  # pragma: no cover
    numba = None  # type: ignore[assignment]
    AVAILABLE = False


def _kernel(inline: bool = False, jit=None):
    """Compile a function with numba: no GIL, numpy's rules for division (inf and NaN,
    not exceptions), cached on disk. Where no cache directory can be written (a
    read-only install with no writable home) it is compiled in each process instead
    of failing the import. Without numba the function stays Python (never called)."""
    jit = jit if jit is not None else (numba.njit if numba is not None else None)

    def wrap(f):
        if jit is None:
            return f
        opts = dict(nogil=True, error_model="numpy", inline="always" if inline else "never")
        try:
            return jit(cache=True, **opts)(f)
        except RuntimeError:  # numba: "cannot cache function ...: no locator available"
            return jit(cache=False, **opts)(f)

    return wrap


_SHIFT = 12
_HALF = 1 << (_SHIFT - 1)
_i = np.arange(256, dtype=np.float64)
# OpenCV's tables: round(255 * 2^12 / v) and round(180 * 2^12 / (6 * diff)), 0 at 0
_SDIV = np.zeros(256, np.int64)
_SDIV[1:] = np.rint((255 << _SHIFT) / _i[1:])
_HDIV = np.zeros(256, np.int64)
_HDIV[1:] = np.rint((180 << _SHIFT) / (6.0 * _i[1:]))
del _i

# bit b of these masks is set where bit b of the bit's index is: a row's sum of set-bit
# indices is the sum over b of 2^b times the set bits under mask b
_PLANES = np.array([sum(1 << x for x in range(64) if (x >> b) & 1) for b in range(6)], np.uint64)

# capacity of one search's results: a frame whose regions hold more candidates than
# this is no face's (the caller falls back to the array version, which has no limit)
MAX_BLOBS = 256
_MAX_SEEDS = 1024


class Lattice(NamedTuple):
    """The sampled search's constants of a calibration (:func:`search`)."""

    strides: np.ndarray  # (p,) int64, the passes' strides, coarsest first
    seed: np.ndarray  # (7,) int64, the seeds' colour bounds (:func:`pack_bounds`)
    growing: np.ndarray  # (7,) int64, the looser bounds region growing takes
    window: int  # a seed's window, samples a side (odd)
    step: int  # px between samples
    min_quality: float


def frozen(image: np.ndarray) -> np.ndarray:
    """A read-only view of ``image``: the kernels are compiled for read-only images (camera
    and video frames often are), and a writable one would make numba compile them again."""
    v = image.view()
    v.flags.writeable = False
    return v


def pack_bounds(bounds) -> np.ndarray:
    """A :class:`segmentation.ColourBounds` as the kernels take it: int64 (7,) of
    low H, S, V, high H, S, V and 1 when the hue wraps."""
    lo, hi = bounds.low, bounds.high
    return np.array([lo[0], lo[1], lo[2], hi[0], hi[1], hi[2], int(lo[0] > hi[0])], np.int64)


@_kernel(inline=True)
def _passes(b, g, r, cb):
    """Does the BGR pixel pass the packed HSV bounds ``cb``? (OpenCV's arithmetic.)"""
    v = max(b, g, r)
    diff = v - min(b, g, r)
    if v < cb[2] or v > cb[5]:
        return False
    s = (diff * _SDIV[v] + _HALF) >> _SHIFT
    if s < cb[1] or s > cb[4]:
        return False
    if v == r:
        h = g - b
    elif v == g:
        h = b - r + 2 * diff
    else:
        h = r - g + 4 * diff
    h = (h * _HDIV[diff] + _HALF) >> _SHIFT
    if h < 0:
        h += 180
    if cb[6]:
        return h >= cb[0] or h <= cb[3]
    return cb[0] <= h <= cb[3]


@_kernel()
def colour_mask(image, cb):
    """uint8 mask (h, w) of a BGR image (h, w, 3): 255 where the pixel passes ``cb``."""
    h, w = image.shape[0], image.shape[1]
    out = np.zeros((h, w), np.uint8)
    for y in range(h):
        for x in range(w):
            if _passes(np.int64(image[y, x, 0]), np.int64(image[y, x, 1]), np.int64(image[y, x, 2]), cb):
                out[y, x] = 255
    return out


@_kernel(inline=True)
def _popcount(x):
    """Set bits of a uint64 (the SWAR sum of bit counts)."""
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return int((x * np.uint64(0x0101010101010101)) >> np.uint64(56))


@_kernel(inline=True)
def _smear_down(x):
    """Every bit below the highest set bit of a uint64 set too."""
    for sh in (1, 2, 4, 8, 16, 32):
        x |= x >> np.uint64(sh)
    return x


@_kernel(inline=True)
def _run_fill(seed, through):
    """The bits of ``through`` in the runs (of consecutive set bits) that hold a bit of
    ``seed``: both ways along the row, by doubling shifts (six steps a way)."""
    g = seed & through
    p = through
    for sh in (1, 2, 4, 8, 16, 32):
        u = np.uint64(sh)
        g |= p & (g << u)
        p &= p << u
    up = g
    g = seed & through
    p = through
    for sh in (1, 2, 4, 8, 16, 32):
        u = np.uint64(sh)
        g |= p & (g >> u)
        p &= p >> u
    return up | g


@_kernel()
def _flood_rows(seed_rows, through, out, k, eight):
    """Flood ``out`` (k,) uint64 rows from ``seed_rows`` through the set bits of
    ``through``: 4- or (``eight``) 8-connected, by sweeps down and up until stable."""
    for y in range(k):
        out[y] = _run_fill(seed_rows[y], through[y])
    changed = True
    while changed:
        changed = False
        for y in range(1, k):
            changed |= _spread_row(out, through, y, y - 1, eight)
        for y in range(k - 2, -1, -1):
            changed |= _spread_row(out, through, y, y + 1, eight)


@_kernel(inline=True)
def _spread_row(out, through, y, src, eight):
    """Grow row ``y`` of ``out`` by what touches row ``src`` (diagonally too when
    ``eight``), through ``through``; True when it grew."""
    one = np.uint64(1)
    v = out[src]
    if eight:
        v = v | (v << one) | (v >> one)
    v = _run_fill(v | out[y], through[y])
    if v == out[y]:
        return False
    out[y] = v
    return True


@_kernel()
def _grow_one(image, gb, gx, gy, k, ws, hs, step, rows):
    """Grow the bead around sample (gx, gy) of the ``step`` lattice in its k x k window
    (k + 4 <= 64: each row of the window is one uint64, bit x for column x).

    Returns (ok, x0, y0, x1, y1, count, sum_x, sum_y, clipped) in lattice units; the
    scratch rows (6, k + 4) are overwritten.
    """
    one = np.uint64(1)
    ox = min(max(gx - k // 2, 0), ws - k - 1)
    oy = min(max(gy - k // 2, 1), hs - k - 1)
    p, d, m, z, o, c = rows[0], rows[1], rows[2], rows[3], rows[4], rows[5]
    # the window's mask with two pixels of the image around it (replicated at the
    # image's edges): the closing of the window's own pixels sees what lies beyond
    for y in range(k + 4):
        iy = min(max(oy + y - 2, 0), hs - 1) * step
        v = np.uint64(0)
        for x in range(k + 4):
            ix = min(max(ox + x - 2, 0), ws - 1) * step
            if _passes(
                np.int64(image[iy, ix, 0]), np.int64(image[iy, ix, 1]), np.int64(image[iy, ix, 2]), gb
            ):
                v |= one << np.uint64(x)
        p[y] = v
    # close one-pixel gaps in the rim (3x3 dilation then erosion): a highlight reaching
    # the bead's edge must not open the hole it makes
    for y in range(k + 4):
        v = p[y]
        z[y] = v | (v << one) | (v >> one)
    for y in range(1, k + 3):
        d[y] = z[y - 1] | z[y] | z[y + 1]
    full = (one << np.uint64(k)) - one
    for y in range(1, k + 3):
        v = d[y]
        z[y] = v & (v << one) & (v >> one)
    for y in range(k):
        m[y] = ((z[y + 1] & z[y + 2] & z[y + 3]) >> np.uint64(2)) & full
    sx, sy = gx - ox, gy - oy
    sbit = one << np.uint64(sx)
    if not (m[sy] & sbit):
        return False, 0, 0, 0, 0, 0, 0.0, 0.0, False
    # fill holes (specular highlights): the outside is what a 4-connected flood through
    # the unset pixels reaches from the window's border
    edge = one | (one << np.uint64(k - 1))
    for y in range(k):
        z[y] = ~m[y] & full
        d[y] = z[y] if (y == 0 or y == k - 1) else (z[y] & edge)
    _flood_rows(d, z, o, k, False)
    # the seed's 8-connected region of the filled mask
    for y in range(k):
        z[y] = ~o[y] & full
        d[y] = np.uint64(0)
    d[sy] = sbit
    _flood_rows(d, z, c, k, True)
    n = 0
    sumx = sumy = 0.0
    x0, y0, x1, y1 = k, k, -1, -1
    for y in range(k):
        v = c[y]
        if not v:
            continue
        cnt = _popcount(v)
        n += cnt
        sumy += cnt * y
        y0 = min(y0, y)
        y1 = y
        x0 = min(x0, _popcount((v & (~v + one)) - one))
        x1 = max(x1, _popcount(_smear_down(v)) - 1)
        for b in range(6):  # the sum of the set bits' indices, bit plane by bit plane
            sumx += _popcount(v & _PLANES[b]) << b
    clipped = x0 == 0 or y0 == 0 or x1 == k - 1 or y1 == k - 1
    return True, ox + x0, oy + y0, ox + x1 + 1, oy + y1 + 1, n, ox * n + sumx, oy * n + sumy, clipped


@_kernel(inline=True)
def _covered(x0, y0, x1, y1, decoded):
    """Is the rectangle [x0, x1) x [y0, y1) inside one of ``decoded`` (m, 4)?"""
    for j in range(decoded.shape[0]):
        if decoded[j, 0] <= x0 and decoded[j, 1] <= y0 and x1 <= decoded[j, 2] and y1 <= decoded[j, 3]:
            return True
    return False


@_kernel()
def search(image, rects, expected, need, areas, sigmas, brow, lattice, decoded, outside):
    """Sampled search of several regions for beads; see :meth:`MarkerTracker._search`.

    Each pass of ``strides`` (coarsest first) samples the lattice of its stride in
    the regions still short of ``need`` good matches (quality >= ``min_quality``);
    a later pass samples only the points that are not on the coarser lattice. The
    passing samples that touch on a lattice are one cluster; its seed, the sample
    nearest its middle, is grown (unless it lies inside a bead already found by
    its region: a brow's found bead rules out its columns) into a bead in a
    ``window`` of lattice ``step``; a bead found again by a later pass is kept once.

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8 BGR
    rects : ndarray, shape (n, 4), int64
        ``(x0, y0, x1, y1)`` clipped to the image.
    expected : ndarray, shape (n, k, 2)
        Where each region's markers are expected ``(x, y)`` (unused slots far away).
    need : ndarray, shape (n,), int64
    areas, sigmas : ndarray, shape (n,)
        Expected bead area and distance tolerance of each region.
    brow : ndarray, shape (n,), bool
    lattice : Lattice
        The calibration's strides, colour bounds, window, step and least quality.
    decoded : ndarray, shape (m, 4), int64
        Rectangles ``(x0, y0, x1, y1)`` of the image known to be right (a frame decoded in
        part); ``outside`` (1,) bool is set when a pixel outside them was read.

    Returns
    -------
    count : int
        Beads found, or -1 when there were more than :data:`MAX_BLOBS` (or seeds for
        more than ``_MAX_SEEDS``: no face's regions hold that many), or when a window
        is wider than 60 samples.
    centre (MAX_BLOBS, 2), area (MAX_BLOBS,), box (MAX_BLOBS, 4) int64, clipped (MAX_BLOBS,)
    bool, owner (MAX_BLOBS,) int64, q (MAX_BLOBS,)
        The first ``count`` rows are the beads, in the order found.
    """
    strides, cb, gb = lattice.strides, lattice.seed, lattice.growing
    window, step, min_quality = lattice.window, lattice.step, lattice.min_quality
    h, w = image.shape[0], image.shape[1]
    hs = (h + step - 1) // step
    ws = (w + step - 1) // step
    k = min(window, hs - 2, ws - 1)
    n_reg = rects.shape[0]
    centre = np.zeros((MAX_BLOBS, 2))
    area = np.zeros(MAX_BLOBS)
    box = np.zeros((MAX_BLOBS, 4), np.int64)
    clipped = np.zeros(MAX_BLOBS, np.bool_)
    owner = np.zeros(MAX_BLOBS, np.int64)
    q = np.zeros(MAX_BLOBS)
    count = 0
    good = np.zeros(n_reg, np.int64)
    if k < 3:
        return 0, centre, area, box, clipped, owner, q
    if k + 4 > 64:  # a window row must fit one uint64
        return -1, centre, area, box, clipped, owner, q
    rows = np.zeros((6, k + 4), np.uint64)
    seeds = np.zeros((_MAX_SEEDS, 3), np.int64)  # x, y, region
    for p in range(strides.shape[0]):
        s = strides[p]
        first = p == 0
        step_l = s if first else 2 * s
        n_seeds = 0
        for i in range(n_reg):
            x0, y0, x1, y1 = rects[i, 0], rects[i, 1], rects[i, 2], rects[i, 3]
            if x1 <= x0 or y1 <= y0 or good[i] >= need[i]:
                continue
            if not _covered(x0, y0, x1, y1, decoded):
                outside[0] = True
            for o in range(1 if first else 3):
                if first:
                    offx, offy = 0, 0
                elif o == 0:
                    offx, offy = s, 0
                elif o == 1:
                    offx, offy = 0, s
                else:
                    offx, offy = s, s
                sx = x0 + (offx - x0) % step_l
                sy = y0 + (offy - y0) % step_l
                if sx >= x1 or sy >= y1:
                    continue
                gw = (x1 - sx + step_l - 1) // step_l
                gh = (y1 - sy + step_l - 1) // step_l
                grid = np.zeros((gh, gw), np.int64)  # 0 fails, -1 passes, >0 its cluster
                gstack = np.empty((gh * gw, 2), np.int64)
                for gy in range(gh):
                    iy = sy + gy * step_l
                    for gx in range(gw):
                        ix = sx + gx * step_l
                        if _passes(
                            np.int64(image[iy, ix, 0]),
                            np.int64(image[iy, ix, 1]),
                            np.int64(image[iy, ix, 2]),
                            cb,
                        ):
                            grid[gy, gx] = -1
                lab = 0
                for gy in range(gh):
                    for gx in range(gw):
                        if grid[gy, gx] != -1:
                            continue
                        lab += 1
                        grid[gy, gx] = lab
                        gstack[0, 0], gstack[0, 1] = gy, gx
                        top = 1
                        cnt = 0
                        ax = ay = 0.0
                        bx0, by0, bx1, by1 = gw, gh, -1, -1
                        while top:
                            top -= 1
                            y, x = gstack[top, 0], gstack[top, 1]
                            cnt += 1
                            ax += x
                            ay += y
                            bx0, bx1 = min(bx0, x), max(bx1, x)
                            by0, by1 = min(by0, y), max(by1, y)
                            for yy in range(max(y - 1, 0), min(y + 2, gh)):
                                for xx in range(max(x - 1, 0), min(x + 2, gw)):
                                    if grid[yy, xx] == -1:
                                        grid[yy, xx] = lab
                                        gstack[top, 0] = yy
                                        gstack[top, 1] = xx
                                        top += 1
                        # the seed: the sample at the cluster's middle, or (a ring, a
                        # crescent) the cluster's sample nearest it
                        mx, my = ax / cnt, ay / cnt
                        cx, cy = int(np.rint(mx)), int(np.rint(my))
                        if not (0 <= cx < gw and 0 <= cy < gh and grid[cy, cx] == lab):
                            best = 1e18
                            for yy in range(by0, by1 + 1):
                                for xx in range(bx0, bx1 + 1):
                                    if grid[yy, xx] == lab:
                                        d = (yy - my) ** 2 + (xx - mx) ** 2
                                        if d < best:
                                            best, cx, cy = d, xx, yy
                        if n_seeds == _MAX_SEEDS:
                            return -1, centre, area, box, clipped, owner, q
                        seeds[n_seeds, 0] = sx + cx * step_l
                        seeds[n_seeds, 1] = sy + cy * step_l
                        seeds[n_seeds, 2] = i
                        n_seeds += 1
        before = count
        for j in range(n_seeds):
            px, py, i = seeds[j, 0], seeds[j, 1], seeds[j, 2]
            # never seed inside what is found (a brow's bead: not in its columns either)
            skip = False
            for b in range(before):
                if owner[b] == i and box[b, 0] <= px < box[b, 2] and (brow[i] or box[b, 1] <= py < box[b, 3]):
                    skip = True
                    break
            if skip:
                continue
            gx, gy = px // step, py // step
            # what growing reads: the window and two samples around it, within the image
            wx = min(max(gx - k // 2, 0), ws - k - 1)
            wy = min(max(gy - k // 2, 1), hs - k - 1)
            if not _covered(
                max(wx - 2, 0) * step,
                max(wy - 2, 0) * step,
                (min(wx + k + 2, ws) - 1) * step + 1,
                (min(wy + k + 2, hs) - 1) * step + 1,
                decoded,
            ):
                outside[0] = True
            ok, bx0, by0, bx1, by1, n, smx, smy, clip = _grow_one(image, gb, gx, gy, k, ws, hs, step, rows)
            if not ok:
                continue
            bx0, by0, bx1, by1 = bx0 * step, by0 * step, bx1 * step, by1 * step
            # the same bead grown from another seed of this pass, or found by a coarser one
            again = False
            for b in range(before, count):
                if box[b, 0] == bx0 and box[b, 1] == by0:
                    again = True
                    break
            if again:
                continue
            cxf, cyf = smx / n * step, smy / n * step
            for b in range(before):
                if box[b, 0] <= cxf < box[b, 2] and box[b, 1] <= cyf < box[b, 3]:
                    again = True
                    break
            if again:
                continue
            if count >= MAX_BLOBS:
                return -1, centre, area, box, clipped, owner, q
            a = n * float(step * step)
            bw, bh = bx1 - bx0, by1 - by0
            # quality: the area near the region's, round, filling a disc's share of its box
            lr = np.log(max(a, 0.5) / max(areas[i], 1.0))
            qq = np.exp(lr * lr * (-0.5 / 0.49)) if a >= 1.0 else 0.0
            if a > 4:
                r = min(bw, bh) / max(max(bw, bh), 1)
                qq *= min(max((r - 0.3) * (1 / 0.35), 0.0), 1.0)
            qq *= min(max((a / max(bw * bh, 1) - 0.4) * 4.0, 0.0), 1.0)
            if clip:
                qq *= 0.5
            d2 = 1e300
            for sl in range(expected.shape[1]):
                dx = cxf - expected[i, sl, 0]
                dy = cyf - expected[i, sl, 1]
                d2 = min(d2, dx * dx + dy * dy)
            qq *= np.exp(-0.5 * d2 / (sigmas[i] * sigmas[i]))
            centre[count, 0], centre[count, 1] = cxf, cyf
            area[count] = a
            box[count, 0], box[count, 1], box[count, 2], box[count, 3] = bx0, by0, bx1, by1
            clipped[count] = clip
            owner[count] = i
            q[count] = qq
            count += 1
        for b in range(before, count):
            if q[b] >= min_quality:
                good[owner[b]] += 1
    return count, centre, area, box, clipped, owner, q


@_kernel(inline=True)
def _replicate_edge(a, e):
    """Fill the outer ``e`` rows and columns of ``a`` with its inner edge's values."""
    hh, ww = a.shape
    for y in range(e, hh - e):
        for x in range(e):
            a[y, x] = a[y, e]
            a[y, ww - 1 - x] = a[y, ww - 1 - e]
    for y in range(e):
        for x in range(ww):
            a[y, x] = a[e, x]
            a[hh - 1 - y, x] = a[hh - 1 - e, x]


@_kernel()
def refine(image, centres, radii, axis, min_strength, scale, decoded, outside):
    """Sub-pixel bead centres from the bead's own colour: see
    :func:`segmentation.refine_centres` (this is its ``step`` 1 case).

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8 BGR (a strided view is fine)
    centres : ndarray, shape (n, 2), float64, ``(x, y)``
    radii : ndarray, shape (n,), float32
    axis : ndarray, shape (3,), float32
    min_strength : int
    scale : int
        Image pixels per pixel of ``image`` (``image`` is every ``scale``-th pixel of a
        frame): ``decoded`` (m, 4) are in the frame's pixels, and ``outside`` (1,) bool is
        set when a window reaches beyond them.

    Returns
    -------
    ndarray, shape (n, 2)
    """
    n = centres.shape[0]
    out = centres.copy()
    h, w = image.shape[0], image.shape[1]
    if n == 0:
        return out
    R = int(np.ceil(float(radii.max()) + 2.5))
    K = 2 * R + 1
    if K + 1 >= min(h, w):
        return out
    a0, a1, a2 = np.float32(0.5) * axis[0], np.float32(0.5) * axis[1], np.float32(0.5) * axis[2]
    # the window's projection with a replicated edge of 1, its 3x3 mean with one of 2
    # (what OpenCV's filters with replicated borders read), and the filters' rows
    cp = np.zeros((K + 2, K + 2), np.int32)
    bp = np.zeros((K + 4, K + 4), np.int32)
    hm = np.zeros((K + 4, K), np.int32)
    hs = np.zeros((K + 4, K), np.int32)
    top = np.zeros((K, K), np.int32)
    low = np.zeros((K, K), np.int32)
    col = np.zeros(K, np.int64)
    row = np.zeros(K, np.int64)
    for i in range(n):
        ox = int(np.rint(centres[i, 0])) - R
        oy = int(np.rint(centres[i, 1])) - R
        if ox < 0 or oy < 0 or ox + K > w or oy + K > h:
            continue  # at the border: the first estimate stands
        if not _covered(ox * scale, oy * scale, (ox + K - 1) * scale + 1, (oy + K - 1) * scale + 1, decoded):
            outside[0] = True
        # the projection on the axis, halved and offset to fit a byte
        peak = 0
        for y in range(K):
            for x in range(K):
                v = (
                    a0 * np.float32(image[oy + y, ox + x, 0])
                    + a1 * np.float32(image[oy + y, ox + x, 1])
                    + a2 * np.float32(image[oy + y, ox + x, 2])
                    + np.float32(128.0)
                )
                q = min(max(int(np.rint(v)), 0), 255)
                cp[y + 1, x + 1] = q
                peak = max(peak, q)
        _replicate_edge(cp, 1)
        # top: the 3x3 maximum; the 3x3 mean, rounded (sums of 9 never end in a half)
        for y in range(K + 2):
            for x in range(K):
                hm[y, x] = max(cp[y, x], cp[y, x + 1], cp[y, x + 2])
                hs[y, x] = cp[y, x] + cp[y, x + 1] + cp[y, x + 2]
        lowest = 255
        for y in range(K):
            for x in range(K):
                top[y, x] = max(hm[y, x], hm[y + 1, x], hm[y + 2, x])
                b9 = (2 * (hs[y, x] + hs[y + 1, x] + hs[y + 2, x]) + 9) // 18
                bp[y + 2, x + 2] = b9
                lowest = min(lowest, b9)
        if 2 * (peak - lowest) < min_strength:
            continue
        # low: the 5x5 minimum of the mean
        _replicate_edge(bp, 2)
        for y in range(K + 4):
            for x in range(K):
                hm[y, x] = min(bp[y, x], bp[y, x + 1], bp[y, x + 2], bp[y, x + 3], bp[y, x + 4])
        for y in range(K):
            for x in range(K):
                low[y, x] = min(hm[y, x], hm[y + 1, x], hm[y + 2, x], hm[y + 3, x], hm[y + 4, x])
        c = cp[1 : K + 1, 1 : K + 1]
        rad = radii[i]
        inner = max(rad - np.float32(1.25), np.float32(0.0))
        inner *= inner
        outer = rad + np.float32(2.0)
        outer *= outer
        ddx = np.float32(ox + R - centres[i, 0])
        ddy = np.float32(oy + R - centres[i, 1])
        col[:] = 0  # weight sums (integers, so exact) of each column and row
        row[:] = 0
        for y in range(K):
            dy = np.float32(y - R) + ddy
            for x in range(K):
                dx = np.float32(x - R) + ddx
                d2 = dy * dy + dx * dx
                if d2 <= inner:
                    wgt = 200
                elif d2 <= outer:
                    lo = low[y, x]
                    # over half the bead's contrast against this pixel's surroundings at least
                    den = max(max(top[y, x] - lo, (peak - lo) >> 1), 1)
                    sh = int(np.rint(max(c[y, x] - lo, 0) * (200.0 / 0.7) / den))
                    wgt = min(max(min(sh, 255) - 43, 0), 200)
                else:
                    continue
                col[x] += wgt
                row[y] += wgt
        s = col.sum()
        if s <= 200:
            continue
        sx = 0.0
        sy = 0.0
        for j in range(K):
            sx += col[j] * float(np.float32(j - R) + ddx)
            sy += row[j] * float(np.float32(j - R) + ddy)
        out[i, 0] = centres[i, 0] + min(max(sx / s, -1.5), 1.5)
        out[i, 1] = centres[i, 1] + min(max(sy / s, -1.5), 1.5)
    return out


# -- the steady frame ------------------------------------------------------------------
# What MarkerTracker.track does with a frame in which nothing unusual happens (every
# reference bead found near where the head's motion puts it, no marker out of the face's
# layout), in one compiled call. Anything unusual is left to
# the general code: the kernel says so before it has changed anything.

STEADY, UNUSUAL = 0, 1
_MAX_FEATURE_CANDIDATES = 8  # more: the general assignment solves it


class SteadyState(NamedTuple):
    """Where the last frames left the tracker, as :func:`track_steady` reads it."""

    last: np.ndarray  # (14, 2) image px of the last frame
    prev_ref: np.ndarray  # (4, 2) the reference markers the frame before
    last_rect: np.ndarray  # (14, 2) the last frame's rectified positions
    prev_rect: np.ndarray  # (14, 2) the frame before's (last_rect when unknown)
    has_prev: bool  # prev_rect is known
    last_pred: np.ndarray  # (14,) bool, predicted in the last frame
    prev_pred: np.ndarray  # (14,) bool, predicted the frame before
    last_Hinv: np.ndarray  # (3, 3) calibration -> last frame


class PlanGeometry(NamedTuple):
    """The search plan's constants of a calibration (:meth:`MarkerTracker._plan`)."""

    half: np.ndarray  # (28,) half a bead's size, now and ahead rows
    order: np.ndarray  # (28,) int64, the (now, ahead) rows of each feature in turn
    starts: np.ndarray  # (7,) int64, where each feature's rows start in ``order``
    ref_margin: np.ndarray  # (4,) the reference regions' margins at slack 1
    feat_margin: np.ndarray  # (3,) the features' margins at slack 1
    slot_f: np.ndarray  # (14,) int64, each marker's feature
    slot_k: np.ndarray  # (14,) int64, its slot in the feature
    ref: np.ndarray  # (4,) int64, the reference markers
    expr: np.ndarray  # (10,) int64, the expression markers in feature order
    expr_starts: np.ndarray  # (3,) int64, where each feature starts in ``expr``


class Look(NamedTuple):
    """What the steady frame's searches take besides the regions (:func:`search`)."""

    lattice: Lattice
    need: np.ndarray  # (7,) int64, good matches wanted per region
    areas: np.ndarray  # (7,) expected bead area per region
    brow: np.ndarray  # (7,) bool, the region's beads exclude their columns


class Labelling(NamedTuple):
    """The constants that decide and label the steady frame's beads."""

    neutral: np.ndarray  # (14, 2) the calibration's positions
    ref_jump: float  # px off the predicted motion that needs the layout check
    replan_dev: float  # px off it that has the features searched again
    expr_feat: np.ndarray  # (10,) int64, each expression marker's feature
    other_feat: np.ndarray  # (10, 10) bool, markers of different features
    quad: np.ndarray  # (4,) int64, the reference quad's markers in order
    maxima: np.ndarray  # (14, 2) each marker's range of expression


class LayoutGates(NamedTuple):
    """The face's layout rules (:meth:`MarkerTracker._implausible`)."""

    far: np.ndarray  # (10, 2) farthest an expression marker goes from neutral
    neutral_expr: np.ndarray  # (10, 2)
    pa: np.ndarray  # (9,) int64, the ordered pairs' first markers
    pb: np.ndarray  # (9,) int64, their second markers
    px: np.ndarray  # (9,) int64, their axes
    order_min: np.ndarray  # (9,) the least gap each pair keeps


class RefineBy(NamedTuple):
    """Sub-pixel centres from the beads' own colour (:func:`refine`)."""

    use: bool  # refine at all (a colour axis is known)
    radii: np.ndarray  # (14,) float32 bead radii, px
    axis: np.ndarray  # (3,) float32 the beads' colour axis
    min_strength: int


# what a calibration gives track_steady besides the frame and the state, made once
SteadyConstants = tuple[PlanGeometry, Look, Labelling, LayoutGates, RefineBy]


@_kernel()
def _apply(H, p, shift_x, shift_y):
    """Points (n, 2) through homography H (3, 3), plus a shift."""
    n = p.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        x, y = p[i, 0], p[i, 1]
        hx = x * H[0, 0] + y * H[0, 1] + H[0, 2]
        hy = x * H[1, 0] + y * H[1, 1] + H[1, 2]
        hw = x * H[2, 0] + y * H[2, 1] + H[2, 2]
        out[i, 0] = hx / hw + shift_x
        out[i, 1] = hy / hw + shift_y
    return out


@_kernel()
def _quad_ok(q, r):
    """:func:`rectification.check_quad`: a convex quad (4, 2) wound like ``r``, of a
    sane area, without collapsed sides."""
    for i in range(4):
        if not (np.isfinite(q[i, 0]) and np.isfinite(q[i, 1])):
            return False
    ref_area = 0.0
    area = 0.0
    for i in range(4):
        j = (i + 1) % 4
        ref_area += r[i, 0] * r[j, 1] - r[i, 1] * r[j, 0]
        area += q[i, 0] * q[j, 1] - q[i, 1] * q[j, 0]
    ref_area *= 0.5
    area *= 0.5
    sign = 1.0 if ref_area > 0 else -1.0
    if area * sign <= 0:
        return False
    smin, smax = np.inf, 0.0
    for i in range(4):
        j, k = (i + 1) % 4, (i + 2) % 4
        ex, ey = q[j, 0] - q[i, 0], q[j, 1] - q[i, 1]
        fx, fy = q[k, 0] - q[j, 0], q[k, 1] - q[j, 1]
        if (ex * fy - ey * fx) * sign <= 0:
            return False
        s = ex * ex + ey * ey
        smin, smax = min(smin, s), max(smax, s)
    ratio = abs(area) / abs(ref_area)
    return 0.1 <= ratio <= 10.0 and smin >= 0.0064 * smax


@_kernel()
def _homography(src, dst):
    """The homography (3, 3) taking 4 points ``src`` (4, 2) onto ``dst`` (4, 2), from
    their float32 roundings (as cv2.getPerspectiveTransform takes them): the 8x8 linear
    system with h22 = 1, by elimination with partial pivoting. NaN when singular."""
    A = np.zeros((8, 9))
    for i in range(4):
        x, y = float(np.float32(src[i, 0])), float(np.float32(src[i, 1]))
        u, v = float(np.float32(dst[i, 0])), float(np.float32(dst[i, 1]))
        A[i, 0], A[i, 1], A[i, 2] = x, y, 1.0
        A[i, 6], A[i, 7], A[i, 8] = -x * u, -y * u, u
        A[i + 4, 3], A[i + 4, 4], A[i + 4, 5] = x, y, 1.0
        A[i + 4, 6], A[i + 4, 7], A[i + 4, 8] = -x * v, -y * v, v
    for c in range(8):
        p = c
        for r in range(c + 1, 8):
            if abs(A[r, c]) > abs(A[p, c]):
                p = r
        if abs(A[p, c]) < 1e-300:
            return np.full((3, 3), np.nan)
        if p != c:
            for j in range(9):
                A[c, j], A[p, j] = A[p, j], A[c, j]
        for r in range(c + 1, 8):
            f = A[r, c] / A[c, c]
            if f != 0.0:
                for j in range(c, 9):
                    A[r, j] -= f * A[c, j]
    h = np.zeros(9)
    h[8] = 1.0
    for c in range(7, -1, -1):
        s = A[c, 8]
        for j in range(c + 1, 8):
            s -= A[c, j] * h[j]
        h[c] = s / A[c, c]
    return h.reshape(3, 3)


@_kernel()
def _invert3(H):
    """Inverse of a 3x3 matrix by its adjugate (NaN when singular)."""
    a, b, c = H[0, 0], H[0, 1], H[0, 2]
    d, e, f = H[1, 0], H[1, 1], H[1, 2]
    g, h, i = H[2, 0], H[2, 1], H[2, 2]
    co0, co1, co2 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co0 + b * co1 + c * co2
    out = np.empty((3, 3))
    if det == 0.0:
        out[:, :] = np.nan
        return out
    r = 1.0 / det
    out[0, 0], out[0, 1], out[0, 2] = co0 * r, (c * h - b * i) * r, (b * f - c * e) * r
    out[1, 0], out[1, 1], out[1, 2] = co1 * r, (a * i - c * g) * r, (c * d - a * f) * r
    out[2, 0], out[2, 1], out[2, 2] = co2 * r, (b * g - a * h) * r, (a * e - b * d) * r
    return out


@_kernel()
def _separate(rects, n_fixed):
    """:func:`search_regions.separate` in place on rects (n, 4); the first ``n_fixed``
    are not cut."""
    n = rects.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            ox = min(rects[i, 2], rects[j, 2]) - max(rects[i, 0], rects[j, 0])
            oy = min(rects[i, 3], rects[j, 3]) - max(rects[i, 1], rects[j, 1])
            if ox <= 0 or oy <= 0:
                continue
            lo = 0 if ox <= oy else 1
            hi = lo + 2
            if rects[i, lo] + rects[i, hi] <= rects[j, lo] + rects[j, hi]:
                fi, si = i, j
            else:
                fi, si = j, i
            cut = (max(rects[i, lo], rects[j, lo]) + min(rects[i, hi], rects[j, hi])) // 2
            ffix, sfix = fi < n_fixed, si < n_fixed
            if ffix and sfix:
                continue
            if ffix:
                rects[si, lo] = rects[fi, hi]
            elif sfix:
                rects[fi, hi] = rects[si, lo]
            else:
                rects[fi, hi] = cut
                rects[si, lo] = cut


@_kernel()
def _plan(H, shift_x, shift_y, ref_at, past, geo, w, h, range_):
    """:meth:`MarkerTracker._plan` at slack 1: the 7 search rectangles (7, 4), the
    expected positions (7, 4, 2), the distance tolerances (7,) and where each marker is
    heading in rectified coordinates (14, 2). ``past`` is ``(speed (4,),
    last_rect, prev_rect (14, 2), has_prev, last_pred, prev_pred (14,))``; ``range_`` is
    ``(neutral, maxima)`` (14, 2)
    each: a marker lost last frame may be anywhere its expression can take it."""
    speed, last_rect, prev_rect, has_prev, last_pred, prev_pred = past
    half, order, starts, slot_f, slot_k = geo.half, geo.order, geo.starts, geo.slot_f, geo.slot_k
    ref_margin, feat_margin = geo.ref_margin, geo.feat_margin
    ref, expr, expr_starts = geo.ref, geo.expr, geo.expr_starts
    ahead = last_rect.copy()
    if has_prev:
        for m in range(14):
            if not (last_pred[m] or prev_pred[m]):
                ahead[m, 0] = last_rect[m, 0] + (last_rect[m, 0] - prev_rect[m, 0])
                ahead[m, 1] = last_rect[m, 1] + (last_rect[m, 1] - prev_rect[m, 1])
    pts = np.empty((28, 2))
    pts[:14] = last_rect
    pts[14:] = ahead
    both = _apply(H, pts, shift_x, shift_y)
    expect = both[14:].copy()
    n_lost = 0
    for m in range(14):
        n_lost += last_pred[m]
    if n_lost:
        neutral, maxima = range_
        span = np.empty((2 * n_lost, 2))
        j = 0
        for m in range(14):
            if last_pred[m]:
                span[j] = neutral[m] - maxima[m]
                span[n_lost + j] = neutral[m] + maxima[m]
                j += 1
        at = _apply(H, span, shift_x, shift_y)
        j = 0
        for m in range(14):
            if last_pred[m]:
                both[m] = at[j]
                both[14 + m] = at[n_lost + j]
                j += 1
    for k in range(4):
        both[ref[k]] = ref_at[k]
        both[14 + ref[k]] = ref_at[k]
        expect[ref[k]] = ref_at[k]
    margin = np.empty(7)
    for k in range(4):
        margin[k] = ref_margin[k] + speed[k]
    for f in range(3):
        margin[4 + f] = feat_margin[f]
    rects = np.empty((7, 4), np.int64)
    for f in range(7):
        end = starts[f + 1] if f < 6 else order.shape[0]
        lx = ly = np.inf
        hx = hy = -np.inf
        for r in range(starts[f], end):
            p = order[r]
            lx = min(lx, both[p, 0] - half[p])
            ly = min(ly, both[p, 1] - half[p])
            hx = max(hx, both[p, 0] + half[p])
            hy = max(hy, both[p, 1] + half[p])
        rects[f, 0] = max(0, int(np.floor(lx - margin[f])))
        rects[f, 1] = max(0, int(np.floor(ly - margin[f])))
        rects[f, 2] = min(w, int(np.ceil(hx + margin[f])) + 1)
        rects[f, 3] = min(h, int(np.ceil(hy + margin[f])) + 1)
    expected = np.full((7, 4, 2), 1e9)
    move = np.empty(14)
    for m in range(14):
        expected[slot_f[m], slot_k[m]] = expect[m]
        move[m] = max(abs(both[14 + m, 0] - both[m, 0]), abs(both[14 + m, 1] - both[m, 1]))
    sigmas = np.empty(7)
    for k in range(4):
        sigmas[k] = margin[k]
    for f in range(3):
        end = expr_starts[f + 1] if f < 2 else expr.shape[0]
        mv = -np.inf
        for e in range(expr_starts[f], end):
            mv = max(mv, move[expr[e]])
        sigmas[4 + f] = 2 * (feat_margin[f] + mv)
    return rects, expected, sigmas, ahead


@_kernel()
def _assign(cost, ok, rows, cols):
    """The best assignment of markers ``rows`` to candidates ``cols``: the most allowed
    pairs (``ok``), then the least total cost; by trying every one (a feature has at
    most 4 markers and here at most 8 candidates). Returns the candidate of each row
    (-1: none)."""
    m, c = rows.shape[0], cols.shape[0]
    best = np.full(m, -1, np.int64)
    cur = np.full(m, -1, np.int64)
    used = np.zeros(c, np.bool_)
    best_n, best_cost = -1, np.inf
    # depth-first over rows; choice index c means "none"
    choice = np.full(m, -1, np.int64)
    d = 0
    n_now, cost_now = 0, 0.0
    while d >= 0:
        if d == m:
            if n_now > best_n or (n_now == best_n and cost_now < best_cost):
                best_n, best_cost = n_now, cost_now
                best[:] = cur
            d -= 1
            continue
        # undo this row's previous choice
        if cur[d] >= 0:
            used[cur[d]] = False
            n_now -= 1
            cost_now -= cost[rows[d], cols[cur[d]]]
            cur[d] = -1
        choice[d] += 1
        while choice[d] < c and (used[choice[d]] or not ok[rows[d], cols[choice[d]]]):
            choice[d] += 1
        if choice[d] > c:
            choice[d] = -1
            d -= 1
            continue
        if choice[d] < c:
            cur[d] = choice[d]
            used[choice[d]] = True
            n_now += 1
            cost_now += cost[rows[d], cols[choice[d]]]
        d += 1
        if d < m:
            choice[d] = -1
    return best


@_kernel()
def track_steady(image, state, geo, look, label, layout, refine_by, decoded, outside):
    """One frame of :meth:`MarkerTracker.track` when nothing unusual happens in it.

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8 BGR
    state : SteadyState
        Where the last frames left the tracker.
    geo : PlanGeometry
        The search plan's constants (:meth:`MarkerTracker._steady_constants`).
    look : Look
        The searches' lattice, wanted matches, bead areas and brow flags (:func:`search`).
    label : Labelling
        The constants that decide the reference beads and label the others.
    layout : LayoutGates
        The face's layout rules.
    refine_by : RefineBy
        Whether and how centres are refined from the beads' colour.
    decoded, outside
        As :func:`search`.

    Returns
    -------
    status : int
        :data:`STEADY`, or :data:`UNUSUAL` (nothing was decided: track it the general way).
    markers (14, 2), predicted (14,), rectified (14, 2), H (3, 3), Hinv (3, 3),
    rects (7, 4) the regions of the result, searched (m, 4) every rectangle searched.
    """
    last, prev_ref, last_Hinv = state.last, state.prev_ref, state.last_Hinv
    last_rect, prev_rect, has_prev = state.last_rect, state.prev_rect, state.has_prev
    last_pred, prev_pred = state.last_pred, state.prev_pred
    ref, expr = geo.ref, geo.expr
    lattice, need, areas, brow = look.lattice, look.need, look.areas, look.brow
    step, min_quality = lattice.step, lattice.min_quality
    neutral, maxima, quad = label.neutral, label.maxima, label.quad
    ref_jump, replan_dev = label.ref_jump, label.replan_dev
    expr_feat, other_feat = label.expr_feat, label.other_feat
    span = (neutral, maxima)
    far, neutral_expr, order_min = layout.far, layout.neutral_expr, layout.order_min
    pa, pb, px = layout.pa, layout.pb, layout.px
    use_axis, radii, axis, min_strength = (
        refine_by.use,
        refine_by.radii,
        refine_by.axis,
        refine_by.min_strength,
    )
    h, w = image.shape[0], image.shape[1]
    markers = np.full((14, 2), np.nan)
    predicted = np.zeros(14, np.bool_)
    nothing = np.zeros((0, 4), np.int64)
    eye = np.eye(3)
    # 1. head motion predicted from the reference markers' own motion
    pred_ref = np.empty((4, 2))
    speed = np.empty(4)
    sx = sy = 0.0
    for k in range(4):
        vx = last[ref[k], 0] - prev_ref[k, 0]
        vy = last[ref[k], 1] - prev_ref[k, 1]
        pred_ref[k, 0] = last[ref[k], 0] + vx
        pred_ref[k, 1] = last[ref[k], 1] + vy
        speed[k] = np.sqrt(vx * vx + vy * vy)
        sx += vx
        sy += vy
    sx /= 4
    sy /= 4
    past = (speed, last_rect, prev_rect, has_prev, last_pred, prev_pred)
    rects, expected, sigmas, ahead = _plan(last_Hinv, sx, sy, pred_ref, past, geo, w, h, span)
    _separate(rects, 0)
    searched = rects.copy()
    # 2. one search; the reference markers are decided first
    n, centre, area, box, clipped, owner, q = search(
        image, rects, expected, need, areas, sigmas, brow, lattice, decoded, outside
    )
    if n < 0:
        return UNUSUAL, markers, predicted, markers, eye, eye, nothing, nothing
    ref_box = np.empty((4, 4), np.int64)
    dev = 0.0
    for k in range(4):
        j, best = -1, -1.0
        for b in range(n):
            if owner[b] == k and q[b] >= min_quality and q[b] > best:
                j, best = b, q[b]
        if j < 0:  # a lost reference bead
            return UNUSUAL, markers, predicted, markers, eye, eye, nothing, nothing
        markers[ref[k], 0], markers[ref[k], 1] = centre[j, 0], centre[j, 1]
        ref_box[k] = box[j]
        dev = max(dev, abs(centre[j, 0] - (last[ref[k], 0] + sx)), abs(centre[j, 1] - (last[ref[k], 1] + sy)))
    if dev > ref_jump:  # off the predicted motion: the layout check decides
        return UNUSUAL, markers, predicted, markers, eye, eye, nothing, nothing
    qs = np.empty((4, 2))
    qn = np.empty((4, 2))
    for k in range(4):
        qs[k] = markers[quad[k]]
        qn[k] = neutral[quad[k]]
    if not _quad_ok(qs, qn):
        return UNUSUAL, markers, predicted, markers, eye, eye, nothing, nothing
    H = _homography(qs, qn)
    if not np.isfinite(H.sum()):
        return UNUSUAL, markers, predicted, markers, eye, eye, nothing, nothing
    Hinv = _invert3(H)
    keep_n = n
    if dev > replan_dev:
        # the head did not move as predicted: search the features again where the measured
        # head motion puts them (the reference beads' own boxes are off limits now)
        measured = np.empty((4, 2))
        for k in range(4):
            measured[k] = markers[ref[k]]
        rx, ex, sgx, ahead = _plan(Hinv, 0.0, 0.0, measured, past, geo, w, h, span)
        for k in range(4):
            rx[k] = ref_box[k]
        _separate(rx, 4)
        for f in range(4, 7):
            sigmas[f] = sgx[f]
        n2, c2, a2, b2, cl2, o2, q2 = search(
            image, rx[4:].copy(), ex[4:].copy(), need[4:], areas[4:], sigmas[4:].copy(), brow[4:], lattice,
            decoded, outside,
        )  # fmt: skip
        if n2 < 0:
            return UNUSUAL, markers, predicted, markers, eye, eye, nothing, nothing
        all_s = np.empty((10, 4), np.int64)
        all_s[:7] = searched
        all_s[7:] = rx[4:]
        searched = all_s
        rects = rx
        # the reference regions' beads, then the new search's
        keep_n = 0
        for b in range(n):
            if owner[b] < 4:
                centre[keep_n], owner[keep_n], q[keep_n] = centre[b], owner[b], q[b]
                keep_n += 1
        if keep_n + n2 > centre.shape[0]:
            return UNUSUAL, markers, predicted, markers, eye, eye, nothing, nothing
        for b in range(n2):
            centre[keep_n], owner[keep_n], q[keep_n] = c2[b], o2[b] + 4, q2[b]
            keep_n += 1
    # 3. label the features' candidates against where their markers should be now
    lost_expr = False
    for e in range(10):
        lost_expr |= last_pred[expr[e]]
    cand_idx = np.empty(keep_n, np.int64)
    nc = 0
    for b in range(keep_n):
        if owner[b] >= 4 and q[b] >= min_quality:
            cand_idx[nc] = b
            nc += 1
    if nc:
        ae = np.empty((10, 2))
        for e in range(10):
            ae[e] = ahead[expr[e]]
        at = _apply(Hinv, ae, 0.0, 0.0)
        dist = np.empty((10, nc))
        cost = np.empty((10, nc))
        ok = np.zeros((10, nc), np.bool_)
        for e in range(10):
            sig = sigmas[expr_feat[e]] / 2
            nearest = np.inf
            for e2 in range(10):
                if e2 != e and not other_feat[e, e2]:
                    dx, dy = at[e, 0] - at[e2, 0], at[e, 1] - at[e2, 1]
                    nearest = min(nearest, np.sqrt(dx * dx + dy * dy))
            gate = min(3 * sig, 0.5 * nearest)
            for c in range(nc):
                b = cand_idx[c]
                dx, dy = at[e, 0] - centre[b, 0], at[e, 1] - centre[b, 1]
                dist[e, c] = np.sqrt(dx * dx + dy * dy)
                cost[e, c] = dist[e, c] / sig - np.log(q[b])
                # never a neighbour's bead: nearer its marker than half the way to the next
                ok[e, c] = owner[b] == expr_feat[e] and dist[e, c] <= gate
        if lost_expr:
            # lost last frame: wherever its expression can take it, but never a bead nearer
            # to another marker's expected position than to its own
            for c in range(nc):
                b = cand_idx[c]
                near, near_d = 0, np.inf
                for e in range(10):
                    if owner[b] == expr_feat[e] and dist[e, c] < near_d:
                        near, near_d = e, dist[e, c]
                for e in range(10):
                    if last_pred[expr[e]]:
                        mx, my = maxima[expr[e], 0], maxima[expr[e], 1]
                        wide = 1.2 * np.sqrt(mx * mx + my * my) + 2
                        ok[e, c] = owner[b] == expr_feat[e] and dist[e, c] <= wide and near == e
        e0 = 0
        for f in range(4, 7):
            e1 = e0
            while e1 < 10 and expr_feat[e1] == f:
                e1 += 1
            cols = np.empty(nc, np.int64)
            ncf = 0
            for c in range(nc):
                if owner[cand_idx[c]] == f:
                    cols[ncf] = c
                    ncf += 1
            if ncf > _MAX_FEATURE_CANDIDATES:
                return UNUSUAL, markers, predicted, markers, eye, eye, nothing, nothing
            rows = np.arange(e0, e1)
            pick = _assign(cost, ok, rows, cols[:ncf])
            for r in range(e1 - e0):
                if pick[r] >= 0:
                    b = cand_idx[cols[pick[r]]]
                    markers[expr[e0 + r], 0] = centre[b, 0]
                    markers[expr[e0 + r], 1] = centre[b, 1]
            e0 = e1
    if use_axis:
        # sub-pixel centres from the beads' own colour, then the head motion again
        nm = 0
        idx = np.empty(14, np.int64)
        for m in range(14):
            if not np.isnan(markers[m, 0]):
                idx[nm] = m
                nm += 1
        cm = np.empty((nm, 2))
        rm = np.empty(nm, np.float32)
        for j in range(nm):
            cm[j] = markers[idx[j]]
            rm[j] = radii[idx[j]]
        if step > 1:
            sub = image[::step, ::step]
            got = (
                refine(sub, cm / step, rm / np.float32(step), axis, min_strength, step, decoded, outside)
                * step
            )
        else:
            got = refine(image, cm, rm, axis, min_strength, 1, decoded, outside)
        for j in range(nm):
            markers[idx[j]] = got[j]
        for k in range(4):
            qs[k] = markers[quad[k]]
        H2 = _homography(qs, qn)
        if np.isfinite(H2.sum()):
            H = H2
            Hinv = _invert3(H)
    rectified = _apply(H, markers, 0.0, 0.0)
    # a marker out of the face's layout: the general code decides what is lost
    for e in range(10):
        m = expr[e]
        if (
            abs(rectified[m, 0] - neutral_expr[e, 0]) > far[e, 0]
            or abs(rectified[m, 1] - neutral_expr[e, 1]) > far[e, 1]
        ):
            return UNUSUAL, markers, predicted, markers, eye, eye, nothing, nothing
    for i in range(pa.shape[0]):
        a, b, ax = pa[i], pb[i], px[i]
        ma, mb = not np.isnan(rectified[a, 0]), not np.isnan(rectified[b, 0])
        if not (ma or mb):
            continue
        va = rectified[a, ax] if ma else neutral[a, ax]
        vb = rectified[b, ax] if mb else neutral[b, ax]
        if vb - va < order_min[i]:
            return UNUSUAL, markers, predicted, markers, eye, eye, nothing, nothing
    # a lost expression marker keeps its last rectified position, moved by the head motion
    for m in range(14):
        if np.isnan(markers[m, 0]):
            p = _apply(Hinv, last_rect[m : m + 1], 0.0, 0.0)
            markers[m] = p[0]
            predicted[m] = True
            rectified[m] = last_rect[m]
    for k in range(4):
        rectified[ref[k]] = neutral[ref[k]]
    return STEADY, markers, predicted, rectified, H, Hinv, rects, searched


# -- the head model's per-frame work --------------------------------------------------


@_kernel()
def rodrigues(r):
    """The rotation matrix (3, 3) of a rotation vector (3,) (OpenCV's formula)."""
    theta = np.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    out = np.eye(3)
    if theta < 2.220446049250313e-16:
        return out
    c, s = np.cos(theta), np.sin(theta)
    c1 = 1.0 - c
    x, y, z = r[0] / theta, r[1] / theta, r[2] / theta
    out[0, 0] = c + c1 * x * x
    out[0, 1] = c1 * x * y - s * z
    out[0, 2] = c1 * x * z + s * y
    out[1, 0] = c1 * x * y + s * z
    out[1, 1] = c + c1 * y * y
    out[1, 2] = c1 * y * z - s * x
    out[2, 0] = c1 * x * z - s * y
    out[2, 1] = c1 * y * z + s * x
    out[2, 2] = c + c1 * z * z
    return out


@_kernel()
def project(R, tvec, centre, points, fc):
    """Image positions (n, 2) of head-frame ``points`` (n, 3) under the pose ``R`` (3, 3),
    ``tvec`` (3,) (the face centre now; ``centre`` (3,) at calibration):
    :meth:`head_pose.ModelPose.project_points`."""
    n = points.shape[0]
    out = np.empty((n, 2))
    for i in range(n):
        q0, q1, q2 = points[i, 0] - centre[0], points[i, 1] - centre[1], points[i, 2] - centre[2]
        x = R[0, 0] * q0 + R[0, 1] * q1 + R[0, 2] * q2 + tvec[0]
        y = R[1, 0] * q0 + R[1, 1] * q1 + R[1, 2] * q2 + tvec[1]
        z = R[2, 0] * q0 + R[2, 1] * q1 + R[2, 2] * q2 + tvec[2]
        out[i, 0] = fc[0] * x / z + fc[2]
        out[i, 1] = fc[1] * y / z + fc[3]
    return out


@_kernel()
def pose_solve(R, T, obj, obs, wt, fc, w2, iterations, huber):
    """The weighted Gauss-Newton of :meth:`head_pose.ModelPose.estimate`: from the start
    ``R`` (3, 3), ``T`` (3,), the model points about the face centre ``obj`` (m, 3), their
    image positions ``obs`` (m, 2), each coordinate's weight ``wt`` (m, 2) (1 / standard
    deviation, px^-1; a row weighted 0 in both is not used, its ``obs`` may be NaN), the
    camera ``fc`` = (fx, fy, cx, cy), the prior's weights ``w2`` (6,) on the step from the
    start, at most ``iterations`` steps and the Huber threshold ``huber`` px. Returns the
    new R, T, the summed step (6,), the steps taken and the weighted residual at the new
    pose: (sum of w^2 r^2, the number of weighted coordinates)."""
    fx, fy, cx, cy = fc[0], fc[1], fc[2], fc[3]
    m = obj.shape[0]
    acc = np.zeros(6)
    A = np.empty((6, 6))
    g = np.empty(6)
    L = np.zeros((6, 6))
    y = np.empty(6)
    dx = np.empty(6)
    ju = np.empty(6)
    jv = np.empty(6)
    R = R.copy()
    T = T.copy()
    steps = 0
    for _ in range(iterations):
        for i in range(6):
            g[i] = -w2[i] * acc[i]
            for j in range(6):
                A[i, j] = 0.0
            A[i, i] = w2[i]
        for i in range(m):
            wu, wv = wt[i, 0], wt[i, 1]
            if wu == 0.0 and wv == 0.0:
                continue
            px = obj[i, 0] * R[0, 0] + obj[i, 1] * R[0, 1] + obj[i, 2] * R[0, 2]
            py = obj[i, 0] * R[1, 0] + obj[i, 1] * R[1, 1] + obj[i, 2] * R[1, 2]
            pz = obj[i, 0] * R[2, 0] + obj[i, 1] * R[2, 1] + obj[i, 2] * R[2, 2]
            yx, yy, yz = px + T[0], py + T[1], pz + T[2]
            iz = 1.0 / yz
            a = fx * iz
            b = -a * yx * iz
            c = fy * iz
            d = -c * yy * iz
            ru = a * yx - (obs[i, 0] - cx)
            rv = c * yy - (obs[i, 1] - cy)
            ju[0], ju[1], ju[2], ju[3], ju[4], ju[5] = b * py, a * pz - b * px, -a * py, a, 0.0, b
            jv[0], jv[1], jv[2], jv[3], jv[4], jv[5] = -c * pz + d * py, -d * px, c * px, 0.0, c, d
            for k in range(2):
                w = wu * wu if k == 0 else wv * wv
                if w == 0.0:
                    continue
                r = ru if k == 0 else rv
                jr = ju if k == 0 else jv
                ar = abs(r)
                # Huber: beyond ``huber`` px a residual counts linearly (a point that slipped)
                wr = w if ar <= huber else w * (huber / max(ar, 1e-12))
                for p in range(6):
                    wj = wr * jr[p]
                    g[p] -= wj * r
                    for q in range(p + 1):
                        A[p, q] += wj * jr[q]
        for p in range(6):
            for q in range(p + 1, 6):
                A[p, q] = A[q, p]
        # Cholesky, A = L L^T, then the two triangular solves
        for i in range(6):
            for j in range(i + 1):
                s = A[i, j]
                for k in range(j):
                    s -= L[i, k] * L[j, k]
                if i == j:
                    L[i, i] = np.sqrt(s)
                else:
                    L[i, j] = s / L[j, j]
        for i in range(6):
            s = g[i]
            for k in range(i):
                s -= L[i, k] * y[k]
            y[i] = s / L[i, i]
        for i in range(5, -1, -1):
            s = y[i]
            for k in range(i + 1, 6):
                s -= L[k, i] * dx[k]
            dx[i] = s / L[i, i]
        for i in range(6):
            acc[i] += dx[i]
        R = rodrigues(dx[:3]) @ R
        for i in range(3):
            T[i] += dx[3 + i]
        steps += 1
        if abs(dx[0]) + abs(dx[1]) + abs(dx[2]) < 1e-5 and abs(dx[3]) + abs(dx[4]) + abs(dx[5]) < 1e-3:
            break
    # the fit's residual at the solution (not at the last step's start: a quick turn starts
    # far from it, and one step a frame closes most of that)
    wsum = 0.0
    count = 0
    for i in range(m):
        wu, wv = wt[i, 0], wt[i, 1]
        if wu == 0.0 and wv == 0.0:
            continue
        px = obj[i, 0] * R[0, 0] + obj[i, 1] * R[0, 1] + obj[i, 2] * R[0, 2] + T[0]
        py = obj[i, 0] * R[1, 0] + obj[i, 1] * R[1, 1] + obj[i, 2] * R[1, 2] + T[1]
        pz = obj[i, 0] * R[2, 0] + obj[i, 1] * R[2, 1] + obj[i, 2] * R[2, 2] + T[2]
        if wu != 0.0:
            ru = fx * px / pz - (obs[i, 0] - cx)
            wsum += wu * wu * ru * ru
            count += 1
        if wv != 0.0:
            rv = fy * py / pz - (obs[i, 1] - cy)
            wsum += wv * wv * rv * rv
            count += 1
    return R, T, acc, steps, wsum, count


@_kernel()
def pose_frame(
    R,
    T,
    beads,
    ref_px,
    measured,
    brow_px,
    brow_ok,
    tex_pts,
    tex_px,
    tex_ok,
    tex_gain,
    centre,
    expr,
    consts,
    fc,
    w2,
    iterations,
):
    """:meth:`head_pose.ModelPose.estimate` in one call: each point's weights
    (:meth:`head_pose.ModelPose.weights` from the last frame's rectified offsets ``expr``
    (14, 2), NaN where predicted, or (0, 2) for none), then :func:`pose_solve` over the
    reference beads ``ref_px`` (4, 2) where ``measured`` (4,), the brows ``brow_px`` (6, 2)
    where ``brow_ok`` (6,) and the nose's anchors ``tex_px`` (n, 2) where ``tex_ok`` (n,),
    each anchor's weights times ``tex_gain`` (n,).
    ``beads`` (10, 3) are the model's reference beads then brows about the face centre,
    ``tex_pts`` (n, 3) the anchors in the head frame, ``centre`` (3,) the face centre;
    ``consts`` = (SIGMA_BEAD, K_FOREHEAD, K_CHEEK, K_BROW_SIDE, TEXTURE_WEIGHTS, HUBER_PX).
    Returns what :func:`pose_solve` does."""
    s0, kf, kc, kb = consts[0], consts[1], consts[2], consts[3]
    brow = 0.0
    mouth = 0.0
    if expr.shape[0] == 14:
        nb = 0
        for i in range(2, 8):
            v = abs(expr[i, 1])
            if np.isfinite(v):
                brow += v
                nb += 1
        brow = brow / nb if nb else 0.0
        nm = 0
        for i in range(10, 12):
            v = np.sqrt(expr[i, 0] * expr[i, 0] + expr[i, 1] * expr[i, 1])
            if np.isfinite(v):
                mouth += v
                nm += 1
        mouth = mouth / nm if nm else 0.0
    fore = 1.0 / (s0 + kf * brow)
    cheek = 1.0 / (s0 + kc * mouth)
    side = 1.0 / (s0 + kb * brow)
    n = tex_pts.shape[0]
    m = 10 + n
    obj = np.empty((m, 3))
    obs = np.empty((m, 2))
    wt = np.zeros((m, 2))
    for i in range(10):
        for k in range(3):
            obj[i, k] = beads[i, k]
    for i in range(4):
        obs[i, 0], obs[i, 1] = ref_px[i, 0], ref_px[i, 1]
        if measured[i]:
            wt[i, 0] = 1.0 / s0
            wt[i, 1] = fore if i < 2 else cheek
    for i in range(6):
        obs[4 + i, 0], obs[4 + i, 1] = brow_px[i, 0], brow_px[i, 1]
        if brow_ok[i] and np.isfinite(brow_px[i, 0]) and np.isfinite(brow_px[i, 1]):
            wt[4 + i, 0] = side
    for i in range(n):
        for k in range(3):
            obj[10 + i, k] = tex_pts[i, k] - centre[k]
        obs[10 + i, 0], obs[10 + i, 1] = tex_px[i, 0], tex_px[i, 1]
        if tex_ok[i]:
            wt[10 + i, 0], wt[10 + i, 1] = consts[4] * tex_gain[i], consts[5] * tex_gain[i]
    return pose_solve(R, T, obj, obs, wt, fc, w2, iterations, consts[6])


# -- the nose's anchors (rigid_texture): pyramidal Lucas-Kanade on a few patches ------
#
# Bouguet's pyramidal Lucas-Kanade as OpenCV's calcOpticalFlowPyrLK does it (the same
# window placement, Scharr gradients, stopping rules and flat-patch test), in floating
# point, on pyramids the caller built once: the calibration's once per calibration, this
# frame's once for both directions (OpenCV's Python binding builds both again for each).


_FLT_EPS_1024 = 1.1920928955078125e-07 * 1024.0 * 1024.0
# pyramid levels above the patch's own (rigid_texture.LEVELS): the pyramids are passed as
# tuples of this many + 1 images, one compiled version for every face size
LK_LEVELS = 1


@_kernel(inline=True)
def _reflect(i, n):
    # BORDER_REFLECT_101, the border OpenCV pads its pyramids with
    if n == 1:
        return 0
    while i < 0 or i >= n:
        if i < 0:
            i = -i
        if i >= n:
            i = 2 * n - 2 - i
    return i


@_kernel()
def _lk_patch(img, x, y, win, S, Iw, Ix, Iy):
    """The window of ``img`` (h, w) whose top left is at (x, y) px, bilinearly sampled into
    ``Iw`` (win, win), with its Scharr gradients ``Ix``, ``Iy`` (intensity per px; ``S``
    (win + 2, win + 2) scratch). Returns (A11, A12, A22, inside): the gradients' moments and
    whether the window lies within a window of the image (OpenCV's bounds)."""
    h, w = img.shape
    ix, iy = int(np.floor(x)), int(np.floor(y))
    if ix < -win or ix >= w or iy < -win or iy >= h:
        return 0.0, 0.0, 0.0, False
    a, b = x - ix, y - iy
    w00, w01, w10, w11 = (1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b
    if ix >= 1 and iy >= 1 and ix + win + 1 < w and iy + win + 1 < h:
        for j in range(win + 2):
            r0 = iy - 1 + j
            for i in range(win + 2):
                c0 = ix - 1 + i
                S[j, i] = (
                    w00 * img[r0, c0]
                    + w01 * img[r0, c0 + 1]
                    + w10 * img[r0 + 1, c0]
                    + w11 * img[r0 + 1, c0 + 1]
                )
    else:
        for j in range(win + 2):
            r0 = _reflect(iy - 1 + j, h)
            r1 = _reflect(iy + j, h)
            for i in range(win + 2):
                c0 = _reflect(ix - 1 + i, w)
                c1 = _reflect(ix + i, w)
                S[j, i] = w00 * img[r0, c0] + w01 * img[r0, c1] + w10 * img[r1, c0] + w11 * img[r1, c1]
    a11 = a12 = a22 = 0.0
    for j in range(win):
        for i in range(win):
            gx = (
                3.0 * (S[j, i + 2] - S[j, i])
                + 10.0 * (S[j + 1, i + 2] - S[j + 1, i])
                + 3.0 * (S[j + 2, i + 2] - S[j + 2, i])
            ) / 32.0
            gy = (
                3.0 * (S[j + 2, i] - S[j, i])
                + 10.0 * (S[j + 2, i + 1] - S[j, i + 1])
                + 3.0 * (S[j + 2, i + 2] - S[j, i + 2])
            ) / 32.0
            Iw[j, i] = S[j + 1, i + 1]
            Ix[j, i] = gx
            Iy[j, i] = gy
            a11 += gx * gx
            a12 += gx * gy
            a22 += gy * gy
    return a11, a12, a22, True


@_kernel()
def _lk_iterate(J, x, y, win, Iw, Ix, Iy, a11, a12, a22, max_iter, eps2):
    """Lucas-Kanade steps of the window ``Iw`` (its gradients, their moments) in ``J`` from
    the top left (x, y). Returns (x, y, found, moved): moved False when it stopped before
    its first step (outside ``J``), as OpenCV leaves the point where it was."""
    h, w = J.shape
    d = 1.0 / (a11 * a22 - a12 * a12)
    px = py = 0.0
    moved = False
    for it in range(max_iter):
        ix, iy = int(np.floor(x)), int(np.floor(y))
        if ix < -win or ix >= w or iy < -win or iy >= h:
            return x, y, False, moved
        a, b = x - ix, y - iy
        w00, w01, w10, w11 = (1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b
        b1 = b2 = 0.0
        if ix >= 0 and iy >= 0 and ix + win < w and iy + win < h:
            for j in range(win):
                r0 = iy + j
                for i in range(win):
                    c0 = ix + i
                    diff = (
                        w00 * J[r0, c0]
                        + w01 * J[r0, c0 + 1]
                        + w10 * J[r0 + 1, c0]
                        + w11 * J[r0 + 1, c0 + 1]
                        - Iw[j, i]
                    )
                    b1 += diff * Ix[j, i]
                    b2 += diff * Iy[j, i]
        else:
            for j in range(win):
                r0 = _reflect(iy + j, h)
                r1 = _reflect(iy + j + 1, h)
                for i in range(win):
                    c0 = _reflect(ix + i, w)
                    c1 = _reflect(ix + i + 1, w)
                    diff = w00 * J[r0, c0] + w01 * J[r0, c1] + w10 * J[r1, c0] + w11 * J[r1, c1] - Iw[j, i]
                    b1 += diff * Ix[j, i]
                    b2 += diff * Iy[j, i]
        dx = (a12 * b2 - a22 * b1) * d
        dy = (a12 * b1 - a11 * b2) * d
        x += dx
        y += dy
        moved = True
        if dx * dx + dy * dy <= eps2:
            break
        if it > 0 and abs(dx + px) < 0.01 and abs(dy + py) < 0.01:
            # swinging to and fro: halfway
            x -= 0.5 * dx
            y -= 0.5 * dy
            break
        px, py = dx, dy
    return x, y, True, moved


@_kernel()
def lk_patches_into(levels, nl, pts, win, min_eig, Iw, Ix, Iy, G, ok, S):
    """The windows of ``pts`` (n, 2) (level-0 px, window centres) in the first ``nl`` images
    of the pyramid ``levels``: intensities and gradients into ``Iw``, ``Ix``, ``Iy``
    (n, L, win, win), their moments into ``G`` (n, L, 3) and whether each can be tracked into
    ``ok`` (n, L) (inside the image, not flat: the smaller eigenvalue of the moments per
    pixel at least ``min_eig``, OpenCV's minEigThreshold, in its units); ``S`` scratch."""
    n = pts.shape[0]
    hw = (win - 1) * 0.5
    for lv in range(nl):
        img = levels[lv]
        f = 1.0 / (1 << lv)
        for k in range(n):
            a11, a12, a22, inside = _lk_patch(
                img, pts[k, 0] * f - hw, pts[k, 1] * f - hw, win, S, Iw[k, lv], Ix[k, lv], Iy[k, lv]
            )
            G[k, lv, 0], G[k, lv, 1], G[k, lv, 2] = a11, a12, a22
            eig = (a22 + a11 - np.sqrt((a11 - a22) * (a11 - a22) + 4.0 * a12 * a12)) / (2.0 * win * win)
            det = a11 * a22 - a12 * a12
            # (OpenCV's tests, in its fixed-point units: 1024 of them to an intensity per px)
            ok[k, lv] = inside and eig >= min_eig * 1024.0 and det >= _FLT_EPS_1024


@_kernel()
def lk_patches(levels, pts, win, min_eig):
    """:func:`lk_patches_into` on every level, into new arrays: (Iw, Ix, Iy, G, ok)."""
    n, nl = pts.shape[0], len(levels)
    Iw = np.zeros((n, nl, win, win))
    Ix = np.zeros((n, nl, win, win))
    Iy = np.zeros((n, nl, win, win))
    G = np.zeros((n, nl, 3))
    ok = np.zeros((n, nl), np.bool_)
    lk_patches_into(levels, nl, pts, win, min_eig, Iw, Ix, Iy, G, ok, np.empty((win + 2, win + 2)))
    return Iw, Ix, Iy, G, ok


@_kernel()
def _lk_track(levels, nl, start, win, Iw, Ix, Iy, G, ok, max_iter, eps2, out, found):
    # one point at a time, from the top level down (as calcOpticalFlowPyrLK)
    hw = (win - 1) * 0.5
    for k in range(start.shape[0]):
        sx, sy = start[k, 0], start[k, 1]
        found[k] = True
        for lv in range(nl - 1, -1, -1):
            if lv == nl - 1:
                f = 1.0 / (1 << lv)
                x, y = sx * f - hw, sy * f - hw
            else:
                x, y = sx * 2.0 - hw, sy * 2.0 - hw
            if not ok[k, lv]:
                if lv == 0:
                    found[k] = False
                continue
            x, y, inside, moved = _lk_iterate(
                levels[lv],
                x,
                y,
                win,
                Iw[k, lv],
                Ix[k, lv],
                Iy[k, lv],
                G[k, lv, 0],
                G[k, lv, 1],
                G[k, lv, 2],
                max_iter,
                eps2,
            )
            if not inside and lv == 0:
                found[k] = False
            if moved:
                sx, sy = x + hw, y + hw
        out[k, 0], out[k, 1] = sx, sy


@_kernel()
def lk_anchors(tmpl_levels, crop_levels, nl, tmpl_pts, patches, work, guess, last, origin, scale, track_by):
    """The nose's anchors (:meth:`rigid_texture.RigidTexture.track`): tracked from the
    calibration's pyramid ``tmpl_levels`` into this frame's ``crop_levels`` (the first
    ``nl`` of each), then back (the forward-backward check). ``tmpl_pts`` (n, 2) are their
    calibration positions in the calibration's level 0 px, ``patches`` its windows
    (:func:`lk_patches`), ``work`` scratch of the same shapes and a (win + 2, win + 2);
    ``guess`` (n, 2) where the last pose puts them and ``last`` (n, 2) where they were last
    found, image px (``last`` is updated); the crop's level 0 is image px ``origin`` (2,)
    times ``scale``. ``track_by`` = (win, min_eig, max_iter, eps, back_px, stray_px).
    Returns (points (n, 2) image px, found (n,))."""
    win, min_eig, max_iter, eps = int(track_by[0]), track_by[1], int(track_by[2]), track_by[3]
    back_px, stray_px = track_by[4], track_by[5]
    n = guess.shape[0]
    Iw, Ix, Iy, G, ok = patches
    bIw, bIx, bIy, bG, bok, S = work
    # start where each anchor was last found, unless the pose now puts it far from there
    start = np.empty((n, 2))
    for k in range(n):
        dx, dy = last[k, 0] - guess[k, 0], last[k, 1] - guess[k, 1]
        src = last if dx * dx + dy * dy < stray_px * stray_px else guess
        start[k, 0] = (src[k, 0] - origin[0]) * scale
        start[k, 1] = (src[k, 1] - origin[1]) * scale
    fwd = np.empty((n, 2))
    found = np.zeros(n, np.bool_)
    _lk_track(crop_levels, nl, start, win, Iw, Ix, Iy, G, ok, max_iter, eps * eps, fwd, found)
    # back: this frame's windows at the forward result, into the calibration's pyramid
    lk_patches_into(crop_levels, nl, fwd, win, min_eig, bIw, bIx, bIy, bG, bok, S)
    back = np.empty((n, 2))
    bfound = np.zeros(n, np.bool_)
    _lk_track(tmpl_levels, nl, tmpl_pts, win, bIw, bIx, bIy, bG, bok, max_iter, eps * eps, back, bfound)
    out = np.empty((n, 2))
    for k in range(n):
        ox, oy = fwd[k, 0] / scale + origin[0], fwd[k, 1] / scale + origin[1]
        out[k, 0], out[k, 1] = ox, oy
        bx, by = (back[k, 0] - tmpl_pts[k, 0]) / scale, (back[k, 1] - tmpl_pts[k, 1]) / scale
        gx, gy = ox - guess[k, 0], oy - guess[k, 1]
        found[k] = (
            found[k]
            and bfound[k]
            and np.isfinite(ox)
            and np.isfinite(oy)
            and np.sqrt(bx * bx + by * by) <= back_px
            and np.sqrt(gx * gx + gy * gy) <= stray_px
        )
        if found[k]:
            last[k, 0], last[k, 1] = ox, oy
        else:
            last[k, 0], last[k, 1] = guess[k, 0], guess[k, 1]
    return out, found


@_kernel()
def model_rectify(turned, centre, R, t, points, fc):
    """:func:`rectification.model_rectify` for a camera without distortion: ``turned``
    (28, 3) the model's beads about the face centre then their normals, ``centre`` (3,),
    the pose ``R`` (3, 3), ``t`` (3,), image ``points`` (14, 2), ``fc`` (fx, fy, cx, cy).
    Returns (14, 2); NaN rows stay NaN."""
    fx, fy, cx, cy = fc[0], fc[1], fc[2], fc[3]
    m = points.shape[0]
    out = np.empty((m, 2))
    X = np.empty(3)
    N = np.empty(3)
    for i in range(m):
        rx, ry = (points[i, 0] - cx) / fx, (points[i, 1] - cy) / fy
        # the bead (moved with the face) and its normal, turned
        for k in range(3):
            X[k] = turned[i, 0] * R[k, 0] + turned[i, 1] * R[k, 1] + turned[i, 2] * R[k, 2] + centre[k] + t[k]
            N[k] = turned[m + i, 0] * R[k, 0] + turned[m + i, 1] * R[k, 1] + turned[m + i, 2] * R[k, 2]
        lam = (N[0] * X[0] + N[1] * X[1] + N[2] * X[2]) / (N[0] * rx + N[1] * ry + N[2])
        q0 = rx * lam - centre[0] - t[0]
        q1 = ry * lam - centre[1] - t[1]
        q2 = lam - centre[2] - t[2]
        b0 = q0 * R[0, 0] + q1 * R[1, 0] + q2 * R[2, 0] + centre[0]
        b1 = q0 * R[0, 1] + q1 * R[1, 1] + q2 * R[2, 1] + centre[1]
        b2 = q0 * R[0, 2] + q1 * R[1, 2] + q2 * R[2, 2] + centre[2]
        out[i, 0] = fx * b0 * (1.0 / b2) + cx
        out[i, 1] = fy * b1 * (1.0 / b2) + cy
    return out


# ----------------------------------------------------------------------------- the eyes


@_kernel()
def _ncc_column(big, t, x0, y0, margin):
    """Normalised correlation (TM_CCOEFF_NORMED) of template ``t`` (s, s) with ``big`` at
    columns x0.., rows y0 - margin .. y0 + margin: (2 margin + 1,).

    The template less its mean sums to zero, so the window's mean drops out of the
    numerator; the window's sum and sum of squares come from running row sums."""
    s = t.shape[0]
    n = s * s
    tm = 0.0
    for a in range(s):
        for b in range(s):
            tm += t[a, b]
    tm /= n
    tc = np.empty((s, s))
    tt = 0.0
    for a in range(s):
        for b in range(s):
            d = t[a, b] - tm
            tc[a, b] = d
            tt += d * d
    nr = 2 * margin + s
    rs = np.empty(nr)
    rq = np.empty(nr)
    for r in range(nr):
        u = 0.0
        v = 0.0
        for b in range(s):
            p = big[y0 - margin + r, x0 + b]
            u += p
            v += p * p
        rs[r] = u
        rq[r] = v
    out = np.zeros(2 * margin + 1)
    for k in range(2 * margin + 1):
        y = y0 - margin + k
        sm = 0.0
        sq = 0.0
        for a in range(s):
            sm += rs[k + a]
            sq += rq[k + a]
        num = 0.0
        num2 = 0.0  # two sums: half the wait on each add
        for a in range(s):
            for b in range(0, s - 1, 2):
                num += tc[a, b] * big[y + a, x0 + b]
                num2 += tc[a, b + 1] * big[y + a, x0 + b + 1]
            if s % 2:
                num += tc[a, s - 1] * big[y + a, x0 + s - 1]
        den = np.sqrt(tt * max(sq - sm * sm / n, 0.0))
        out[k] = (num + num2) / den if den > 1e-6 else 0.0
    return out


@_kernel(inline=True)
def _vertex(a, b, c):
    d = a - 2.0 * b + c
    if not d < 0.0:
        return 0.0
    return min(max(0.5 * (a - c) / d, -0.5), 0.5)


@_kernel(inline=True)
def _ring(gx, gy, i, j, tdx, tdy, taps, reach, toff, gxf, gyf):
    """The mean outward gradient on the iris ring around pixel (i, j) (edges replicated);
    ``toff`` the taps' offsets in the flattened ``gxf``, ``gyf``."""
    ph, pw = gx.shape
    ax = 0.0
    ay = 0.0  # two sums, not one: each tap's add need not wait for the other's
    if j - reach >= 0 and j + reach < ph and i - reach >= 0 and i + reach < pw:
        base = j * pw + i
        for q in range(tdx.shape[0]):
            o = base + toff[q]
            ax += taps[q, 2] * gxf[o]
            ay += taps[q, 3] * gyf[o]
    else:
        for q in range(tdx.shape[0]):
            y = min(max(j + tdy[q], 0), ph - 1)
            x = min(max(i + tdx[q], 0), pw - 1)
            ax += taps[q, 2] * gx[y, x]
            ay += taps[q, 3] * gy[y, x]
    return ax + ay


@_kernel(inline=True)
def _scan(score, ring, j0, j1, i0, i1, step, iy0, ix0, best, bi, bj):
    """The iris ring at the positions of rows j0..j1 and columns i0..i1 (every ``step``)
    not yet in ``score`` (origin (iy0, ix0)), kept there; the best so far and where."""
    gx, gy, tdx, tdy, taps, reach, toff, gxf, gyf = ring
    for j in range(j0, j1, step):
        for i in range(i0, i1, step):
            if score[j - iy0, i - ix0] == -np.inf:
                acc = _ring(gx, gy, i, j, tdx, tdy, taps, reach, toff, gxf, gyf)
                score[j - iy0, i - ix0] = acc
                if acc > best:
                    best = acc
                    bi = i
                    bj = j
    return best, bi, bj


@_kernel(inline=True)
def _sample_grey(flat, w, h, A, big, j, i0, i1):
    """Columns i0..i1 of row ``j`` of the patch ``big``: the image (h, w, 3) BGR read
    ``flat``, bilinear at the patch's affine ``A``, grey by OpenCV's fixed-point weights
    (each neighbour made grey first: the weights are linear, so it is the same grey,
    for a third of the conversions)."""
    stride = w * 3
    ax, ay = A[0, 0], A[1, 0]
    x = ax * i0 + A[0, 1] * j + A[0, 2]
    y = ay * i0 + A[1, 1] * j + A[1, 2]
    wl, hl = w - 2, h - 2
    row = big[j]
    for i in range(i0, i1):
        xi = min(int(x), wl)
        yi = min(int(y), hl)
        fx = x - xi
        fy = y - yi
        o = yi * stride + xi * 3
        a = 1868 * np.int32(flat[o]) + 9617 * np.int32(flat[o + 1]) + 4899 * np.int32(flat[o + 2])
        b = 1868 * np.int32(flat[o + 3]) + 9617 * np.int32(flat[o + 4]) + 4899 * np.int32(flat[o + 5])
        o += stride
        c = 1868 * np.int32(flat[o]) + 9617 * np.int32(flat[o + 1]) + 4899 * np.int32(flat[o + 2])
        d = 1868 * np.int32(flat[o + 3]) + 9617 * np.int32(flat[o + 4]) + 4899 * np.int32(flat[o + 5])
        top = a + (b - a) * fx
        row[i] = (top + (c + (d - c) * fx - top) * fy) * (1.0 / 16384.0)
        x += ax
        y += ay


@_kernel()
def eye_measure(image, A, offset, corners, corner_at, refs, taps, gauss, geo, limits):
    """One eye of one frame, as eyes.measure_patch measures it (the array version).

    ``image`` (h, w, 3) uint8 BGR; ``A`` (2, 3) the patch's affine (eyes.patch_affine,
    with the margin rows); ``offset`` the eye's vertical offset so far (patch px);
    ``corners`` (2, s, s) float32 and ``corner_at`` (2, 2) its corner templates;
    ``refs`` (row_ref, dark, iris_contrast); ``taps`` (n, 4) float32 of the iris ring
    (dx, dy, weight x, weight y); ``gauss`` (odd,) the blur before the gradients;
    ``geo`` (PW, PH, MARGIN, N, X0, Y0, RY0, RY1, RX0, RX1, IY0, IY1, IX0, IX1, BX0, BX1)
    and ``limits`` (DARK_SHARE, ROW_LOW, ROW_HIGH, GLARE_LEVEL, MIN_MATCH, SURE_MATCH,
    SCLERA_SHARE).

    Returns ``(inside, offset, height, iris x, iris y, iris strength, glare share)``;
    ``inside`` False (and the rest zeros) when the patch leaves the image.
    """
    pw, ph, margin, n_hw, x0c, y0c, ry0, ry1, rx0, rx1, iy0, iy1, ix0, ix1, bx0, bx1 = geo
    dark_share, row_low, row_high, glare_level, min_match, sure_match, sclera_share = limits
    h, w = image.shape[0], image.shape[1]
    bh = ph + 2 * margin
    for j in (0, bh - 1):
        for i in (0, pw - 1):
            x = A[0, 0] * i + A[0, 1] * j + A[0, 2]
            y = A[1, 0] * i + A[1, 1] * j + A[1, 2]
            if not (0.0 <= x <= w - 1 and 0.0 <= y <= h - 1):
                return False, offset, 0.0, 0.0, 0.0, 0.0, 0.0
    # the patch, bilinear, grey: first only the corners' columns on every row they are
    # matched in, then, once the eye's offset is known, only the rows it is measured in
    # (a third of the margin rows are never read)
    big = np.empty((bh, pw), np.float32)
    flat = image.reshape(h * w * 3)
    s = corners.shape[1]
    for k in range(2):
        cx, cy = corner_at[k, 0], corner_at[k, 1]
        for j in range(cy - margin, cy + s + margin):
            _sample_grey(flat, w, h, A, big, j, cx, cx + s)
    # found again up and down by the skin at the corners
    n_found = 0
    f_at = np.zeros(2)
    f_score = np.zeros(2)
    for k in range(2):
        R = _ncc_column(big, corners[k], corner_at[k, 0], corner_at[k, 1], margin)
        j = 0
        for q in range(R.shape[0]):
            if R[q] > R[j]:
                j = q
        if R[j] >= min_match:
            dy = _vertex(R[j - 1], R[j], R[j + 1]) if 0 < j < R.shape[0] - 1 else 0.0
            f_at[n_found] = j + dy - margin
            f_score[n_found] = R[j]
            n_found += 1
    found = False
    at = 0.0
    if n_found == 2:
        if abs(f_at[0] - f_at[1]) <= 0.25 * n_hw:
            found = True
            at = 0.5 * (f_at[0] + f_at[1])
        else:
            b = 0 if f_score[0] >= f_score[1] else 1
            f_at[0], f_score[0] = f_at[b], f_score[b]
            n_found = 1
    if n_found == 1 and f_score[0] >= sure_match:
        found = True
        at = f_at[0]
    if found:
        offset += 0.5 * (at - offset)
    offset = min(max(offset, -margin + 0.5), margin - 0.5)
    iy = int(np.rint(offset))
    for j in range(margin + iy, margin + iy + ph):
        c = 0
        for k in range(2):  # the corners' windows, image-left first, are sampled already
            cx, cy = corner_at[k, 0], corner_at[k, 1]
            if cy - margin <= j < cy + s + margin:
                _sample_grey(flat, w, h, A, big, j, c, cx)
                c = cx + s
        _sample_grey(flat, w, h, A, big, j, c, pw)
    g = big[margin + iy : margin + iy + ph].copy()
    # glare and the skin's level
    n_glare = 0
    for j in range(ry0, ry1):
        for i in range(rx0, rx1):
            if g[j, i] >= glare_level:
                n_glare += 1
    glare = n_glare / ((ry1 - ry0) * (rx1 - rx0))
    edge = np.empty(6 * pw, np.float32)
    for q in range(3):
        edge[q * pw : (q + 1) * pw] = g[q]
        edge[(3 + q) * pw : (4 + q) * pw] = g[ph - 3 + q]
    skin = max(np.median(edge), 8.0)
    for j in range(ph):
        for i in range(pw):
            if g[j, i] >= glare_level:
                g[j, i] = skin
    # the open rows
    row_ref, dark, iris_contrast = refs
    cut = skin * (1.0 - dark_share * dark)
    nr = ry1 - ry0
    t = np.empty(nr)
    bright = np.empty(nr, np.bool_)
    first = last = -1
    for j in range(ry0, ry1):
        acc = 0.0
        for i in range(rx0, rx1 - 1):
            a = g[j, i]
            b = g[j, i + 1]
            if min(a, b) < cut:
                acc += abs(b - a)
        r = acc / (rx1 - rx0 - 1) / skin
        v = min(max((r / row_ref - row_low) / (row_high - row_low), 0.0), 1.0)
        t[j - ry0] = v
        if v >= 1.0:
            if first < 0:
                first = j - ry0
            last = j - ry0
        acc = 0.0
        for i in range(bx0, bx1):
            acc += g[j, i]
        bright[j - ry0] = acc / (bx1 - bx0) > skin * (1.0 + sclera_share)
    if first >= 0:
        for q in range(first - 1, -1, -1):
            if not bright[q]:
                break
            t[q] = 1.0
        for q in range(last + 1, nr):
            if not bright[q]:
                break
            t[q] = 1.0
    height = 0.0
    for q in range(nr):
        height += t[q]
    height /= n_hw
    # the iris: gradients after the blur, then the ring's outward gradient
    reach = 0
    for q in range(taps.shape[0]):
        reach = max(reach, abs(int(taps[q, 0])), abs(int(taps[q, 1])))
    # only where the ring reaches from the positions searched (the edges replicated as
    # a whole-patch filter replicates them: rows and columns beyond are the edge's)
    ga, gb = max(iy0 - reach, 0), min(iy1 + reach, ph)
    gc, gd = max(ix0 - reach, 0), min(ix1 + reach, pw)
    nb = gauss.shape[0]
    hb = nb // 2
    tmp = np.empty((ph, pw), np.float32)
    bl = np.empty((ph, pw), np.float32)
    # only the rows and columns the gradients read (one beyond theirs), the edge
    # replicated only where a tap reaches past it
    c0, c1 = max(gc - 1, 0), min(gd + 1, pw)
    w0, w1, w2 = gauss[0], gauss[1], gauss[2 % nb]  # a 3-tap blur's weights, unrolled below
    for j in range(max(ga - 1 - hb, 0), min(gb + 1 + hb, ph)):
        for i in range(c0, c1):
            if nb == 3 and 1 <= i < pw - 1:
                tmp[j, i] = w0 * g[j, i - 1] + w1 * g[j, i] + w2 * g[j, i + 1]
            else:
                acc = 0.0
                for q in range(nb):
                    acc += gauss[q] * g[j, min(max(i + q - hb, 0), pw - 1)]
                tmp[j, i] = acc
    for j in range(max(ga - 1, 0), min(gb + 1, ph)):
        if nb == 3 and 1 <= j < ph - 1:
            for i in range(c0, c1):
                bl[j, i] = w0 * tmp[j - 1, i] + w1 * tmp[j, i] + w2 * tmp[j + 1, i]
        elif hb <= j < ph - hb:
            for i in range(c0, c1):
                acc = 0.0
                for q in range(nb):
                    acc += gauss[q] * tmp[j + q - hb, i]
                bl[j, i] = acc
        else:
            for i in range(c0, c1):
                acc = 0.0
                for q in range(nb):
                    acc += gauss[q] * tmp[min(max(j + q - hb, 0), ph - 1), i]
                bl[j, i] = acc
    gx = np.zeros((ph, pw), np.float32)
    gy = np.zeros((ph, pw), np.float32)
    for j in range(ga, gb):
        ju = max(j - 1, 0)
        jd = min(j + 1, ph - 1)
        for i in range(gc, gd):
            il = max(i - 1, 0)
            ir = min(i + 1, pw - 1)
            gx[j, i] = 0.125 * (
                (bl[ju, ir] - bl[ju, il]) + 2.0 * (bl[j, ir] - bl[j, il]) + (bl[jd, ir] - bl[jd, il])
            )
            gy[j, i] = 0.125 * (
                (bl[jd, il] - bl[ju, il]) + 2.0 * (bl[jd, i] - bl[ju, i]) + (bl[jd, ir] - bl[ju, ir])
            )
    nt = taps.shape[0]
    tdx = np.empty(nt, np.int64)
    tdy = np.empty(nt, np.int64)
    toff = np.empty(nt, np.int64)
    for q in range(nt):
        tdx[q] = int(taps[q, 0])
        tdy[q] = int(taps[q, 1])
        toff[q] = tdy[q] * pw + tdx[q]
    # every other position first, then the best one's neighbours (the score is smooth
    # over the ring's size, several px)
    score = np.full((iy1 - iy0, ix1 - ix0), -np.inf)
    ring = (gx, gy, tdx, tdy, taps, reach, toff, gx.reshape(ph * pw), gy.reshape(ph * pw))
    best, bi, bj = _scan(score, ring, iy0, iy1, ix0, ix1, 2, iy0, ix0, -np.inf, ix0, iy0)
    ci, cj = bi, bj
    best, bi, bj = _scan(
        score,
        ring,
        max(cj - 1, iy0),
        min(cj + 2, iy1),
        max(ci - 1, ix0),
        min(ci + 2, ix1),
        1,
        iy0,
        ix0,
        best,
        bi,
        bj,
    )
    # the neighbours the sub-pixel vertex needs
    for j, i in ((bj, bi - 1), (bj, bi + 1), (bj - 1, bi), (bj + 1, bi)):
        if iy0 <= j < iy1 and ix0 <= i < ix1 and score[j - iy0, i - ix0] == -np.inf:
            score[j - iy0, i - ix0] = _ring(gx, gy, i, j, tdx, tdy, taps, reach, toff, ring[7], ring[8])
    a = bi - ix0
    b = bj - iy0
    sx = sy = 0.0
    if 0 < a < ix1 - ix0 - 1:
        sx = _vertex(score[b, a - 1], score[b, a], score[b, a + 1])
    if 0 < b < iy1 - iy0 - 1:
        sy = _vertex(score[b - 1, a], score[b, a], score[b + 1, a])
    ix = (bi + sx - x0c) / n_hw
    iyy = (bj + sy + offset - iy - y0c) / n_hw
    strength = best / skin / iris_contrast
    return True, offset, height, ix, iyy, strength, glare


@_kernel()
def eyes_measure(
    image,
    H,
    points,
    widths,
    offsets,
    corners,
    corner_at,
    refs,
    taps,
    gauss,
    geo,
    limits,
    limits2,
    out,
    levels,
    history,
    counts,
    limits3,
):
    """Both eyes of one frame in one call: each eye's frame ``points`` (8, 2) of the
    calibration image mapped by ``H`` (calibration -> this image), then :func:`eye_measure`.

    ``widths`` (2,) the calibration half widths, ``offsets`` (2,) the eyes' vertical
    offsets (updated in place), ``corners`` (2, 2, s, s), ``corner_at`` (2, 2, 2) and
    ``refs`` (2, 3) per eye; ``limits2`` (MIN_HALF_WIDTH_PX, MIN_FORESHORTENING).
    ``out`` (2, 12) gets per eye: measured (1) or not (0), offset, height, iris x, iris y,
    iris strength, glare share, half width px, foreshortening, then the reading
    (:func:`eye_reading`): openness, quality, flags.
    """
    margin, n_hw, x0c, y0c = geo[2], geo[3], geo[4], geo[5]
    min_half, min_fore = limits2
    P = np.empty((8, 2))
    for q in range(8):
        x, y = points[q, 0], points[q, 1]
        z = H[2, 0] * x + H[2, 1] * y + H[2, 2]
        P[q, 0] = (H[0, 0] * x + H[0, 1] * y + H[0, 2]) / z
        P[q, 1] = (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / z
    A = np.empty((2, 3))
    for k in range(2):
        for c in range(9):
            out[k, c] = 0.0
        b = 4 * k
        half = 0.5 * np.sqrt((P[b + 1, 0] - P[b + 3, 0]) ** 2 + (P[b + 1, 1] - P[b + 3, 1]) ** 2)
        fore = half / widths[k]
        out[k, 7] = half
        out[k, 8] = fore
        if half < min_half or fore < min_fore:
            continue
        # the patch's affine: x along the corners, y from the origin to its y = 1 point
        for c in range(2):
            ex = (P[b + 1, c] - P[b + 3, c]) / (2 * n_hw)
            ey = (P[b + 2, c] - P[b, c]) / n_hw
            A[c, 0] = ex
            A[c, 1] = ey
            A[c, 2] = P[b, c] - ex * x0c - ey * (y0c + margin)
        ok, off, height, ix, iy, strength, glare = eye_measure(
            image,
            A,
            offsets[k],
            corners[k],
            corner_at[k],
            (refs[k, 0], refs[k, 1], refs[k, 2]),
            taps,
            gauss,
            geo,
            limits,
        )
        if not ok:
            continue
        offsets[k] = off
        out[k, 0] = 1.0
        out[k, 1] = off
        out[k, 2] = height
        out[k, 3] = ix
        out[k, 4] = iy
        out[k, 5] = strength
        out[k, 6] = glare
    for k in range(2):
        eye_reading(out[k], levels[k], history[k], counts, k, limits3)


@_kernel(inline=True)
def eye_reading(row, level, history, counts, k, limits3):
    """One eye's reading from its measurements, as eyes.EyeTracker's array version reads it.

    ``row`` (12,) eyes_measure's ``out`` row (its first 9 filled, the last 3 set here:
    openness, quality, flags 1 iris seen + 2 iris ring weak); ``level`` (3,) the eye's
    closed and open readings and its open ring's strength; ``history`` (2, HISTORY) its
    past readings and ring strengths, ``counts`` (2,) int64 how many each eye has had
    (eye ``k``'s advanced when it is read); ``limits3`` (MAX_GLARE, MIN_HALF_WIDTH_PX,
    IRIS_OPENNESS, IRIS_FAINT, CLEAR_IRIS, GLARE_FREE).
    """
    max_glare, min_half, iris_open, iris_faint, clear_iris, glare_free = limits3
    measured, height, strength, glare = row[0], row[2], row[5], row[6]
    flags = 0.0
    if measured > 0.0 and strength < clear_iris * level[2] and glare < glare_free:
        flags += 2.0
    row[9] = 0.0
    row[10] = 0.0
    row[11] = flags
    if measured == 0.0 or glare > max_glare:
        return
    n = counts[k]
    size = history.shape[1]
    history[0, n % size] = height
    history[1, n % size] = strength
    counts[k] = n + 1
    lo = level[0]
    span = level[1] - lo
    openness = min(max((height - lo) / (span if span > 1e-6 else 1e-6), 0.0), 1.0)
    quality = min(1.0, row[7] / (2 * min_half)) * (1.0 - glare / max_glare) * min(1.0, 2 * row[8] - 1)
    if openness >= iris_open and strength >= iris_faint:
        flags += 1.0
        if strength < 1.0:
            quality *= strength
    row[9] = openness
    row[10] = max(quality, 0.0)
    row[11] = flags


_warm = False


def warm(announce: Callable[[str], None] | None = None, after_s: float = 1.0) -> None:
    """Compile (or load from the cache) every kernel now, on a tiny frame, so the first
    tracked frame does not wait for it. Once per process.

    Loading takes a fraction of a second; compiling (a first run, or after the kernels
    changed and set-up was not run) some 20-30 s: when numba's cache does not hold
    them (:func:`cached`) and it is still at it after ``after_s``, ``announce`` is told
    why the start is slow. Kernels that only load are never announced, however long a
    busy machine takes to load them.
    """
    global _warm
    if not AVAILABLE or _warm:
        return
    _warm = True
    done = threading.Event()
    if announce is not None and not cached():

        def tell():
            if not done.wait(after_s):
                announce(
                    "compiling the tracker's kernels for this machine (once: some 20-30 s; "
                    "scripts/setup.sh does it ahead of time)"
                )

        threading.Thread(target=tell, name="kernels-warm", daemon=True).start()
    try:
        with warnings.catch_warnings():
            # a cache numba cannot write is its concern, not the performer's: it compiles anyway
            warnings.simplefilter("ignore", numba.NumbaWarning)
            _compile_all()
    finally:
        done.set()


def cached() -> bool:
    """Whether numba's cache holds every kernel for this version of their source (warming
    then only loads them); False when it cannot tell. The kernels are the public compiled
    functions (the helpers they call are compiled into them, never cached on their own)."""
    kernels = [
        v
        for k, v in globals().items()
        if not k.startswith("_") and hasattr(v, "_cache") and hasattr(v, "py_func")
    ]
    try:
        return bool(kernels) and all(len(k._cache._cache_file._load_index()) > 0 for k in kernels)
    except Exception:  # numba's cache layout is its own: not knowing means "maybe compiling"
        return False


def _compile_all() -> None:
    img = np.zeros((32, 32, 3), np.uint8)
    img[10:15, 10:15] = (0, 0, 255)
    img = frozen(img)
    cb = np.array([0, 50, 50, 10, 255, 255, 0], np.int64)
    rects = np.array([[0, 0, 32, 32]], np.int64)
    whole = np.array([[0, 0, 32, 32]], np.int64)
    flag = np.zeros(1, np.bool_)
    lattice = Lattice(np.array([2, 1], np.int64), cb, cb, 9, 1, 0.25)
    one = np.ones(1, np.int64)
    search(img, rects, np.full((1, 1, 2), 12.0), one, np.full(1, 25.0), np.full(1, 5.0), np.zeros(1, np.bool_),
           lattice, whole, flag)  # fmt: skip
    refine(
        img, np.array([[12.0, 12.0]]), np.full(1, 2.5, np.float32), np.ones(3, np.float32), 12, 1, whole, flag
    )
    sub = img[::2, ::2]
    refine(
        sub, np.array([[6.0, 6.0]]), np.full(1, 1.5, np.float32), np.ones(3, np.float32), 12, 2, whole, flag
    )
    colour_mask(img, cb)
    # the steady frame, with the argument types MarkerTracker passes (the values are a
    # blank frame's: nothing is found)
    i64, f64 = np.int64, np.float64
    pts = np.zeros((14, 2))
    state = SteadyState(
        pts, np.zeros((4, 2)), pts, pts, True, np.zeros(14, np.bool_), np.zeros(14, np.bool_), np.eye(3)
    )
    geo = PlanGeometry(
        np.ones(28),
        np.arange(28, dtype=i64),
        np.arange(7, dtype=i64),
        np.ones(4),
        np.ones(3),
        np.zeros(14, i64),
        np.zeros(14, i64),
        np.arange(4, dtype=i64),
        np.arange(10, dtype=i64),
        np.zeros(3, i64),
    )
    look = Look(lattice, np.ones(7, i64), np.ones(7, f64), np.zeros(7, np.bool_))
    label = Labelling(
        pts, 1.0, 1.0, np.zeros(10, i64), np.zeros((10, 10), np.bool_), np.arange(4, dtype=i64), pts
    )
    layout = LayoutGates(
        np.ones((10, 2)),
        np.zeros((10, 2)),
        np.zeros(9, i64),
        np.zeros(9, i64),
        np.zeros(9, i64),
        np.zeros(9),
    )
    refine_by = RefineBy(True, np.ones(14, np.float32), np.ones(3, np.float32), 12)
    track_steady(
        frozen(np.zeros((64, 64, 3), np.uint8)), state, geo, look, label, layout, refine_by, whole, flag
    )
    # the eyes, with the argument types vision/eyes.py's EyeTracker passes (a blank frame)
    s, n = 9, 40
    eye_geo = (29, 27, 7, 12, 14, 13, 2, 25, 5, 24, 5, 22, 10, 19, 8, 21)
    eye_limits = (0.3, 0.18, 0.45, 245.0, 0.6, 0.8, 0.08)
    eyes_measure(
        frozen(np.zeros((64, 64, 3), np.uint8)),
        np.eye(3),
        np.array([[30.0, 30.0], [36.0, 30.0], [30.0, 36.0], [24.0, 30.0]] * 2),
        np.full(2, 6.0),
        np.zeros(2),
        np.ones((2, 2, s, s), np.float32),
        np.zeros((2, 2, 2), np.int64),
        np.ones((2, 3)),
        np.zeros((n, 4), np.float32),
        np.ones(3, np.float32),
        eye_geo,
        eye_limits,
        (4.0, 0.5),
        np.zeros((2, 12)),
        np.ones((2, 3)),
        np.zeros((2, 2, 30)),
        np.zeros(2, np.int64),
        (0.25, 4.0, 0.3, 0.35, 0.7, 0.01),
    )
    R = np.eye(3)
    fc = np.array([500.0, 500.0, 16.0, 16.0])
    T = np.array([0.0, 0.0, 500.0])
    ok4, ok6 = np.ones(4, np.bool_), np.ones(6, np.bool_)
    tex = (np.ones((5, 3)), np.ones((5, 2)), np.ones(5, np.bool_), np.ones(5))
    consts = np.array([0.5, 0.33, 0.17, 0.15, 0.2, 0.67, 1.5])
    project(R, T, np.zeros(3), np.ones((5, 3)), fc)
    g = np.zeros((40, 40), np.uint8)
    levels = (g,) * (LK_LEVELS + 1)
    pts = np.full((5, 2), 20.0)
    patches = lk_patches(levels, pts, 7, 1e-4)
    work = tuple(np.zeros_like(a) for a in patches) + (np.empty((9, 9)),)
    lk_anchors(levels, levels, 1, pts, patches, work, pts, pts.copy(), np.zeros(2), 0.5,
               np.array([7, 1e-4, 20, 0.03, 2.0, 10.0]))  # fmt: skip
    for expr in (np.zeros((14, 2)), np.zeros((0, 2))):
        pose_frame(R, T, np.ones((10, 3)), np.ones((4, 2)), ok4, np.ones((6, 2)), ok6, *tex, np.zeros(3), expr, consts,
                   fc, np.ones(6), 1)  # fmt: skip
    model_rectify(np.ones((28, 3)), np.zeros(3), R, np.zeros(3), np.ones((14, 2)), fc)
