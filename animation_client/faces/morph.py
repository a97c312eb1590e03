"""Beier-Neely feature-based warping (SIGGRAPH 1992) applied to the nodes of a uniform grid.

The morph face is a texture (a painted or photographed face) on a grid of
``cells x cells`` quads. Morph lines join conformation points, the texture
positions of the 14 markers. When the markers move, every grid node moves by
the Beier-Neely mapping from the texture's lines (source) to the current
lines (destination); the texture rides on the moved nodes, so a pixel
between nodes is displaced by the bilinear blend of its nodes' displacements.

For one line, a point ``X`` relative to the source line ``P Q`` has::

    u = (X - P) . (Q - P) / |Q - P|**2
    v = (X - P) . perp(Q - P) / |Q - P|
    X' = P' + u (Q' - P') + v perp(Q' - P') / |Q' - P'|

and the displacements ``X' - X`` of all lines are averaged with weights::

    weight = (length**p / (a + dist))**b

``dist`` being the distance from X to the source segment. Two additions make
the warp local and continuous: each line acts only within its radius of
influence ``r`` (its weight is tapered by ``(1 - (dist / r)**2)**2`` and is zero
beyond), and a constant background weight ``w0`` of zero displacement joins
the average, so the displacement falls continuously to zero where no line
reaches.

Third, the lips part. The field above is continuous, so a mouth would only
ever stretch; instead the lines of the top lip act only above the mouth line
(the curve from one corner through the midpoint of the lip points to the
other) and those of the bottom lip only below it, the cut fading in over the
first 15% of the mouth width from each corner. Grid cells that straddle the
mouth line open into the gap (the texture is transparent there, so a mouth
interior drawn behind shows). Lengths and distances are measured in units of the face width, so
``a``, ``w0`` and the radii mean the same on any texture size.

Because u, v and the weights depend only on the source lines and the fixed
node positions, they are computed once; a frame costs three small matrix
products, (nodes x lines) @ (lines x 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Lines between conformation points, as marker index pairs, with their radius
# of influence in face widths. Reference markers (0, 1, 8, 9) never move, so
# lines touching them pin the forehead, the sides and the cheeks.
DEFAULT_LINES: tuple[tuple[int, int, float], ...] = (
    (2, 3, 0.30),
    (3, 4, 0.30),
    (5, 6, 0.30),
    (6, 7, 0.30),  # brows
    (4, 5, 0.25),  # between the brows
    (0, 3, 0.30),
    (1, 6, 0.30),  # forehead to brows
    (0, 1, 0.35),  # forehead
    (2, 8, 0.30),
    (7, 9, 0.30),  # temples, beside the eyes
    (8, 9, 0.30),  # under the eyes, across the nose
    (0, 8, 0.35),
    (1, 9, 0.35),  # sides of the face
    (8, 10, 0.25),
    (9, 11, 0.25),  # cheeks to mouth corners
    (10, 12, 0.30),
    (12, 11, 0.30),  # top lip
    (10, 13, 0.30),
    (13, 11, 0.30),  # bottom lip
    (13, 14, 0.40),  # lip to chin: the jaw drops
    (14, 17, 0.40),  # chin to neck: the skin under the chin gives, less and less down the neck
    (8, 15, 0.20),
    (9, 16, 0.20),  # cheeks to jaw sides, pinned
)
N_DERIVED = 4
NECK_FOLLOWS = 0.3  # of the bottom lip's drop the neck point (17) follows


def extend_points(source: np.ndarray, destination: np.ndarray | None = None) -> np.ndarray:
    """The 14 marker positions plus four derived points the lines also use, shape (18, 2).

    14, the chin, sits below the bottom lip and moves with it (rigidly, so the
    jaw drops without the swing a rotating short lip line would give); 15 and
    16 on the jaw sides below the cheekbones never move, pinning the outline;
    17, on the neck 0.6 face widths below the chin, follows ``NECK_FOLLOWS`` of
    the drop, so the line from the chin to it spreads the jaw's drop down the
    neck evenly instead of squeezing it into a fold at the chin line's reach.
    With ``destination`` the derived points are placed for it, else for ``source``.
    """
    src = np.asarray(source, float)[:14]
    dst = src if destination is None else np.asarray(destination, float)[:14]
    fw = abs(src[2, 0] - src[7, 0])
    drop = dst[13] - src[13]
    chin = src[13] + (0.0, 0.35 * fw) + drop
    jaw_l = (src[10, 0] - 0.3 * fw, src[10, 1] + 0.15 * fw)
    jaw_r = (src[11, 0] + 0.3 * fw, src[11, 1] + 0.15 * fw)
    neck = src[13] + (0.0, 0.95 * fw) + NECK_FOLLOWS * drop
    return np.vstack([dst, chin, jaw_l, jaw_r, neck])


# Lines acting on one side of the mouth line only: -1 above it, +1 below it.
LIP_SIDES: dict[tuple[int, int], int] = {(10, 12): -1, (12, 11): -1, (10, 13): 1, (13, 11): 1}
CUT_FADE = 0.15  # fraction of the mouth width over which the cut fades in from each corner


def mouth_line(points: np.ndarray, n: int = 33) -> np.ndarray:
    """Curve where the lips meet: corner m10, through the midpoint of m12 and m13, to m11, shape (n, 2)."""
    L, R = points[10], points[11]
    mid = (points[12] + points[13]) / 2
    ctrl = 2 * mid - (L + R) / 2
    t = np.linspace(0, 1, n)[:, None]
    return (1 - t) ** 2 * L + 2 * (1 - t) * t * ctrl + t * t * R


def side_factors(X: np.ndarray, source: np.ndarray, lines, sides=LIP_SIDES) -> np.ndarray:
    """Weight factors (L, N) in [0, 1] that confine the lip lines to their side of the mouth."""
    out = np.ones((len(lines), len(X)))
    rows = [(k, sides[(i, j)]) for k, (i, j, _) in enumerate(lines) if (i, j) in sides]
    if not rows:
        return out
    curve = mouth_line(source)
    order = np.argsort(curve[:, 0])
    cx, cy = curve[order, 0], curve[order, 1]
    left, right = cx[0], cx[-1]
    x, y = X[:, 0], X[:, 1]
    fade = np.clip(np.minimum(x - left, right - x) / (CUT_FADE * (right - left)), 0.0, 1.0)
    fade = 0.5 - 0.5 * np.cos(np.pi * fade)  # 0 outside and at the corners
    below = y > np.interp(x, cx, cy)
    for k, side in rows:
        wrong = below if side < 0 else ~below
        out[k] = 1.0 - fade * wrong
    return out


class DegenerateLine(ValueError):
    """A morph line whose two points coincide: it has no direction."""


@dataclass(frozen=True)
class WarpParams:
    """Beier-Neely weighting constants (lengths in face widths)."""

    a: float = 0.02  # small: lines hold nearby points firmly
    b: float = 1.5  # how fast the weight falls with distance
    p: float = 0.5  # longer lines weigh more
    w0: float = 0.05  # background weight of zero displacement


def perp(d: np.ndarray) -> np.ndarray:
    """Perpendicular of vectors ``d``, shape (..., 2): (x, y) -> (-y, x)."""
    return np.stack([-d[..., 1], d[..., 0]], axis=-1)


def grid_nodes(size: tuple[float, float], cells: tuple[int, int] | int) -> np.ndarray:
    """Node positions of a uniform grid over an image.

    Returns
    -------
    ndarray, shape ((ny + 1) * (nx + 1), 2)
        ``(x, y)`` row-major (x fastest), from (0, 0) to ``size``.
    """
    nx, ny = (cells, cells) if isinstance(cells, int) else cells
    w, h = size
    xs = np.linspace(0.0, w, nx + 1)
    ys = np.linspace(0.0, h, ny + 1)
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def grid_triangles(cells: tuple[int, int] | int) -> np.ndarray:
    """Vertex indices of two triangles per cell, shape (nx * ny * 2, 3)."""
    nx, ny = (cells, cells) if isinstance(cells, int) else cells
    i = np.arange(ny)[:, None] * (nx + 1) + np.arange(nx)[None, :]
    i = i.ravel()
    a, b, c, d = i, i + 1, i + nx + 1, i + nx + 2
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.uint32)


class BeierNeelyWarp:
    """Beier-Neely mapping of fixed points for lines that move from a fixed source pose.

    Parameters
    ----------
    points : ndarray, shape (N, 2)
        The points to warp (grid nodes), in source (texture) pixels.
    source : ndarray, shape (M, 2)
        Source conformation points (texture positions of the markers).
    lines : sequence of (i, j, radius)
        Lines from point ``i`` to point ``j`` with radius of influence in face widths.
    scale : float
        The face width in pixels (the unit for ``a``, distances and radii).
    params : WarpParams
    sides : dict
        Lines confined to one side of the mouth line (see the module docstring);
        ``{}`` for the plain continuous warp.
    """

    def __init__(
        self,
        points,
        source,
        lines=DEFAULT_LINES,
        scale: float | None = None,
        params: WarpParams = WarpParams(),
        sides=LIP_SIDES,
    ):
        X = np.asarray(points, float)
        src = np.asarray(source, float)
        self._extend = len(src) == 14
        if self._extend:
            src = extend_points(src)
        self.lines = tuple((int(i), int(j), float(r)) for i, j, r in lines)
        self.params = params
        if scale is None:
            scale = float(abs(src[2, 0] - src[7, 0])) if len(src) >= 8 else float(np.ptp(src[:, 0]))
        if not scale > 0:
            raise DegenerateLine("conformation points span no width: cannot scale the morph")
        self.scale = scale
        self.points = X
        ii = np.array([line[0] for line in self.lines])
        jj = np.array([line[1] for line in self.lines])
        P, Q = src[ii], src[jj]
        d = Q - P
        length = np.hypot(d[:, 0], d[:, 1])
        bad = np.flatnonzero(length < 1e-9)
        if bad.size:
            k = int(bad[0])
            raise DegenerateLine(
                f"morph line {self.lines[k][0]}-{self.lines[k][1]} joins two coincident points "
                f"{tuple(P[k])}: move one of them"
            )
        self._ii, self._jj = ii, jj
        XP = X[None, :, :] - P[:, None, :]  # (L, N, 2)
        u = np.einsum("lnk,lk->ln", XP, d) / length[:, None] ** 2
        v = np.einsum("lnk,lk->ln", XP, perp(d)) / length[:, None]
        dist = np.where(
            u < 0,
            np.linalg.norm(XP, axis=2),
            np.where(u > 1, np.linalg.norm(X[None] - Q[:, None], axis=2), np.abs(v)),
        )
        w = line_weights(dist / scale, length / scale, np.array([line[2] for line in self.lines]), params)
        w *= side_factors(X, src, self.lines, sides)
        total = w.sum(axis=0) + params.w0
        W = (w / total).T  # (N, L)
        # Precomputed products: X' = W @ P' + (W u) @ d' + (W v) @ n' + (1 - sum W) X
        self._W = np.ascontiguousarray(W)
        self._A = np.ascontiguousarray(np.hstack([W, W * u.T, W * v.T]))  # (N, 3L)
        self._rest = (1.0 - W.sum(axis=1))[:, None] * X  # w0 share stays put
        self.source = src

    def static_nodes(self) -> np.ndarray:
        """Points no line reaches (zero weight everywhere), shape (N,) bool: they never move."""
        return self._W.sum(axis=1) == 0

    def warp(self, destination) -> np.ndarray:
        """Warped point positions for destination conformation points.

        Parameters
        ----------
        destination : ndarray, shape (M, 2)
            Current positions of the conformation points (same order as ``source``;
            14 marker positions are extended with :func:`extend_points`).

        Returns
        -------
        ndarray, shape (N, 2)
        """
        dst = np.asarray(destination, float)
        if self._extend:
            dst = extend_points(self.source[:14], dst)
        P, Q = dst[self._ii], dst[self._jj]
        d = Q - P
        length = np.hypot(d[:, 0], d[:, 1])
        # A line collapsed to a point keeps its source direction's frame at zero size.
        n = perp(d) / np.maximum(length, 1e-9)[:, None]
        m = np.vstack([P, d, n])
        # Two matrix-vector products, not one (N, 3L) @ (3L, 2) product: BLAS libraries
        # thread a matrix product, and on a busy 2-core machine their threads' hand-offs
        # cost 10-20 ms a frame; the vector products run in the calling thread.
        out = np.empty_like(self._rest)
        out[:, 0] = self._A @ m[:, 0]
        out[:, 1] = self._A @ m[:, 1]
        return out + self._rest

    def displacement(self, destination) -> np.ndarray:
        """``warp(destination) - points``, shape (N, 2)."""
        return self.warp(destination) - self.points


def line_weights(dist, length, radius, params: WarpParams) -> np.ndarray:
    """Beier-Neely weights with the radius taper.

    Parameters
    ----------
    dist : ndarray, shape (L, N)
        Distances from points to each line, in face widths.
    length, radius : ndarray, shape (L,)
        Line lengths and radii of influence, in face widths.
    """
    base = (length[:, None] ** params.p / (params.a + dist)) ** params.b
    x = np.clip(dist / radius[:, None], 0.0, 1.0)
    return base * (1.0 - x * x) ** 2
