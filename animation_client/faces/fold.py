"""No folds in a warped mesh: limit each node's displacement where a triangle would flip or collapse.

A grid warped by morph lines folds where the lines ask for more than a sheet
can do: lips pressed past each other, a mouth corner pulled through the cheek
line, a jaw shifted sideways against pinned jaw sides. A folded triangle shows
the texture mirrored, and its neighbours tear. The guard here keeps every
triangle's signed area at least ``min_ratio`` times its rest area:

1. Start from a configuration known to be good, ``start`` (the rest grid, or
   the rest grid moved by the head pose alone), and the wanted one,
   ``target``. Along ``start + t (target - start)`` each triangle's area is a
   quadratic in ``t``; where the target is bad, the triangle's largest safe
   ``t`` is the first root of ``area(t) = min_ratio * rest area``.
2. Each node takes the smallest safe ``t`` of its triangles, and that
   reduction is spread over a few nodes around (dilated along the mesh's edges,
   then smoothed) so the limited region blends into the free warp instead of creasing.
3. Nodes move to ``start + s (target - start)``; triangles still bad (their
   nodes were limited by different amounts) are limited again, a few rounds.
   ``s = 0`` everywhere is ``start`` itself, so the loop always ends good.

Where no triangle is bad, the target is returned unchanged (the usual case:
one area check per frame), so the warp keeps its accuracy everywhere the grid
does not fold.
"""

from __future__ import annotations

import numpy as np


def signed_areas(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Signed areas of triangles (T, 3) over positions (N, 2); positive for the grid's own
    orientation (x right, y down, vertices a -> b -> c clockwise on screen)."""
    p = positions[triangles]
    e1 = p[:, 1] - p[:, 0]
    e2 = p[:, 2] - p[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def grid_areas(positions: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """:func:`signed_areas` of a row-major grid's triangles in :func:`morph.grid_triangles` order
    (all (a, b, d) halves of the cells, then all (a, d, c)), by slicing instead of gathering."""
    g = positions.reshape(shape[0], shape[1], 2)
    x, y = g[..., 0], g[..., 1]
    ax, ay = x[:-1, :-1], y[:-1, :-1]
    bx, by = x[:-1, 1:] - ax, y[:-1, 1:] - ay
    cx, cy = x[1:, :-1] - ax, y[1:, :-1] - ay
    dx, dy = x[1:, 1:] - ax, y[1:, 1:] - ay
    return 0.5 * np.concatenate([(bx * dy - by * dx).ravel(), (dx * cy - dy * cx).ravel()])


def safe_fraction(
    start: np.ndarray, target: np.ndarray, triangles: np.ndarray, floor: np.ndarray
) -> np.ndarray:
    """Per triangle, the largest t in [0, 1] with area(start + s (target - start)) >= floor
    for every s <= t (0 when start itself is below the floor)."""
    p0 = start[triangles]
    d = target[triangles] - p0
    e1, e2 = p0[:, 1] - p0[:, 0], p0[:, 2] - p0[:, 0]
    f1, f2 = d[:, 1] - d[:, 0], d[:, 2] - d[:, 0]

    def cross(u, v):
        return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]

    a = 0.5 * cross(e1, e2) - floor
    b = 0.5 * (cross(e1, f2) + cross(f1, e2))
    c = 0.5 * cross(f1, f2)
    t = np.ones(len(triangles))
    # First root in (0, 1] of a + b t + c t^2 = 0 (a > 0 at the start).
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = b * b - 4 * a * c
        sq = np.sqrt(np.maximum(disc, 0.0))
        r1 = np.where(np.abs(c) > 1e-12, (-b - sq) / (2 * c), -a / b)
        r2 = np.where(np.abs(c) > 1e-12, (-b + sq) / (2 * c), np.inf)
    roots = np.stack([r1, r2], 1)
    roots = np.where((roots > 0) & np.isfinite(roots) & (disc[:, None] >= 0), roots, np.inf)
    first = roots.min(axis=1)
    t = np.minimum(t, first)
    t[a <= 0] = 0.0
    return np.clip(t, 0.0, 1.0)


def mesh_neighbours(triangles: np.ndarray, n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """``(indptr, indices)``: the nodes joined to each node by a triangle edge (CSR)."""
    t = np.asarray(triangles, np.int64)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    e = np.concatenate([e, e[:, ::-1]])
    e = e[np.lexsort((e[:, 1], e[:, 0]))]
    return np.searchsorted(e[:, 0], np.arange(n_nodes + 1)), e[:, 1].copy()


class FoldGuard:
    """Keeps a warped triangle mesh free of flipped and collapsed triangles.

    Parameters
    ----------
    rest : ndarray, shape (N, 2)
        Node positions of the undeformed mesh.
    triangles : ndarray, shape (T, 3)
        Its triangles, each with positive area at rest.
    neighbours : (indptr, indices), optional
        The nodes joined to each node by an edge (CSR; :func:`mesh_neighbours` of the
        triangles when not given).
    min_ratio : float
        Smallest allowed area as a fraction of the rest area.
    spread : int
        Edge steps around the folded triangles' nodes that are relaxed too (more each round).
    rounds, iterations : int
        Rounds of relaxation (each over a wider region), smoothing steps per round.
    """

    def __init__(
        self,
        rest: np.ndarray,
        triangles: np.ndarray,
        neighbours: tuple[np.ndarray, np.ndarray] | None = None,
        min_ratio: float = 0.1,
        spread: int = 2,
        rounds: int = 4,
        iterations: int = 12,
    ):
        from scipy import sparse

        self.triangles = np.asarray(triangles, np.int64)
        rest = np.asarray(rest, float)
        n = len(rest)
        self._corners = tuple(np.ascontiguousarray(self.triangles[:, k]) for k in range(3))
        self.rest_area = signed_areas(rest, self.triangles)
        if not (self.rest_area > 0).all():
            raise ValueError("rest mesh triangles must all have positive area")
        indptr, indices = neighbours if neighbours is not None else mesh_neighbours(self.triangles, n)
        ones = np.ones(len(indices))
        self._adj = sparse.csr_matrix((ones, indices, indptr), shape=(n, n))
        deg = np.maximum(np.diff(indptr), 1)
        self._avg = sparse.csr_matrix((ones / np.repeat(deg, np.diff(indptr)), indices, indptr), shape=(n, n))
        self.min_ratio = min_ratio
        self.floor = min_ratio * self.rest_area
        self.spread = spread
        self.rounds = rounds
        self.iterations = iterations
        self.limited = 0  # nodes limited in the last call (for figures and tests)

    def bad(self, positions: np.ndarray) -> np.ndarray:
        """Indices of triangles flipped or below ``min_ratio`` of their rest area."""
        return np.flatnonzero(self.areas(positions) < self.floor)

    def areas(self, positions: np.ndarray) -> np.ndarray:
        """Signed area of every triangle, shape (T,)."""
        # :func:`signed_areas` from the corners' coordinates gathered one column at a time:
        # checked several times a frame, and six flat gathers cost a third of one (T, 3, 2).
        x, y = positions[:, 0], positions[:, 1]
        a, b, c = self._corners
        ax, ay = x[a], y[a]
        return 0.5 * ((x[b] - ax) * (y[c] - ay) - (y[b] - ay) * (x[c] - ax))

    def _dilate(self, mask: np.ndarray, n: int) -> np.ndarray:
        """Nodes within ``n`` edge steps of a node in ``mask``."""
        m = mask.astype(float)
        for _ in range(n):
            m = np.maximum(m, self._adj @ m)
        return m > 0

    def _relax(self, d: np.ndarray, region: np.ndarray, iterations: int) -> np.ndarray:
        """Jacobi smoothing of the displacement over the nodes in ``region`` (the rest fixed):
        each step moves a region node's displacement to the mean of its neighbours'."""
        d = d.copy()
        idx = np.flatnonzero(region)
        rows = self._avg[idx]
        for _ in range(iterations):
            d[idx] = rows @ d
        return d

    def _nodes_of(self, bad: np.ndarray) -> np.ndarray:
        mask = np.zeros(self._adj.shape[0], bool)
        mask[self.triangles[bad].ravel()] = True
        return mask

    def limit(self, start: np.ndarray, target: np.ndarray) -> np.ndarray:
        """``target`` with the displacement from ``start`` smoothed or limited where it would
        fold. ``start`` must itself be good (no bad triangle); the result is good. (From a
        bad start it is as good as the start allows, and it always returns.)
        """
        bad = self.bad(target)
        if bad.size == 0:
            self.limited = 0
            return target
        d = target - start
        region = np.zeros(len(target), bool)
        current = target
        # 1. Relax the displacement where the mesh creases: each round over the nodes of
        #    the bad triangles and a few around them, growing while folds remain.
        for r in range(self.rounds):
            region |= self._dilate(self._nodes_of(bad), self.spread * (r + 1))
            d = self._relax(d, region, self.iterations)
            current = start + d
            bad = self.bad(current)
            if bad.size == 0:
                self.limited = int(region.sum())
                return current
        # 2. Still folded (a twisted boundary): scale the displacement down towards the
        #    start, triangle by triangle, then pin what remains. Each pass pins at least one
        #    more node, and a triangle with all its nodes pinned is the start's: good.
        s = np.ones(len(target))
        for _ in range(4):
            tris = self.triangles[bad]
            t = safe_fraction(start, current, tris, self.floor[bad])
            np.minimum.at(s, tris.ravel(), ((0.97 * t)[:, None] * s[tris]).ravel())
            current = start + s[:, None] * d
            bad = self.bad(current)
            if bad.size == 0:
                break
        while bad.size:
            nodes = self.triangles[bad].ravel()
            if not s[nodes].any():
                break  # only triangles bad at the start itself are left (a bad start)
            s[nodes] = 0.0
            current = start + s[:, None] * d
            bad = self.bad(current)
        self.limited = int((region | (s < 1.0)).sum())
        return current
