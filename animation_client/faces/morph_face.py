"""The morph face, pure: a textured grid warped by Beier-Neely lines, and its mouth interior.

Parameters are retargeted with the texture's own face metrics (from its
conformation points), so the morph face moves in proportion to its own shape.

The head moves the face, not the picture: the head pose moves the grid nodes
over the head fully and those between the head and the texture's border less
and less (a smooth band down to zero at the border), so the background, the
neck and the picture frame stay where they are. A fold guard (fold.py) keeps
every grid triangle from flipping or collapsing, whatever the parameters and
the pose.

No stretched teeth: the texture is transparent in a thin slit where the lips
meet (the default face is painted so; other textures get one cut along the
line between the lip points). When the lips part, the warp widens the slit and
what shows through is a mouth interior drawn *behind* the grid, whose inner
lip edges are the warped positions of the slit's edges and whose teeth have a
fixed height: nothing inside the mouth is a stretched copy of the texture.
"""

from __future__ import annotations

import cv2
import numpy as np

from animation_client.faces.cartoon import MOUTH_INTERIOR, TEETH, Part, strip
from animation_client.faces.fold import FoldGuard
from animation_client.faces.head import HeadGeometry, Pose
from animation_client.faces.morph import (
    DEFAULT_LINES,
    BeierNeelyWarp,
    WarpParams,
    grid_nodes,
    grid_triangles,
    mouth_line,
)
from animation_client.faces.points import Conformation
from protocol.layout import denormalise

N_MOUTH = 17


def mouth_slit_edges(points: np.ndarray, n: int = N_MOUTH) -> tuple[np.ndarray, np.ndarray]:
    """Upper and lower edges of the transparent slit where the lips meet, shape (n, 2) each.

    About a grid cell tall in the middle (1 px + 4.5% of the mouth width each
    side of the mouth line), 1 px at the corners: where the lips part, the
    grid cells across the mouth line stretch, and the slit shows them as the
    opening instead of stretched lips. The default face is painted with this
    slit, other textures are cut with it, and the mouth interior is drawn to it.
    """
    line = mouth_line(points, n)
    width = float(np.hypot(*(points[11] - points[10])))
    u = np.linspace(0.0, 1.0, n)
    half = (1.0 + 0.045 * width * 4 * u * (1 - u))[:, None]
    return line - half * (0, 1), line + half * (0, 1)


def ensure_mouth_slit(rgba: np.ndarray, conformation: Conformation) -> np.ndarray:
    """A copy of ``rgba`` with a transparent slit between the lips, unless it has transparency already."""
    if (rgba[..., 3] < 128).any():
        return rgba
    out = rgba.copy()
    sx = rgba.shape[1] / conformation.image_size[0]
    sy = rgba.shape[0] / conformation.image_size[1]
    top, bot = mouth_slit_edges(conformation.points)
    poly = np.concatenate([top, bot[::-1]]) * (sx, sy)
    alpha = np.ascontiguousarray(out[..., 3])
    cv2.fillPoly(alpha, [np.round(poly * 16).astype(np.int32)], 0, cv2.LINE_AA, shift=4)
    out[..., 3] = alpha
    return out


def draw_triangles(cells: int, static: np.ndarray) -> np.ndarray:
    """Triangles to draw the grid: two per cell, except that runs of cells in a row whose
    nodes never move (beyond every line's radius) are merged into one quad.

    A merged run maps the texture exactly as its cells would (its nodes sit at
    their texture positions, and the mapping is linear), but software
    rasterisers pay per triangle, so this halves the cost of drawing the face.

    Parameters
    ----------
    static : ndarray of bool, shape ((cells + 1) ** 2,)
        Nodes whose displacement is always zero.

    Returns
    -------
    ndarray, shape (T, 3), uint32
    """
    n = cells + 1
    st = static.reshape(n, n)
    cell_static = st[:-1, :-1] & st[:-1, 1:] & st[1:, :-1] & st[1:, 1:]
    tris = []
    for r in range(cells):
        c = 0
        while c < cells:
            if cell_static[r, c]:
                e = c
                while e + 1 < cells and cell_static[r, e + 1]:
                    e += 1
                a, b = r * n + c, r * n + e + 1
                tris += [(a, b, b + n), (a, b + n, a + n)]
                c = e + 1
            else:
                a = r * n + c
                tris += [(a, a + 1, a + n + 1), (a, a + n + 1, a + n)]
                c += 1
    return np.asarray(tris, dtype=np.uint32)


# Ordering the markers of a face keep, whatever the parameters ask: pairs
# (i, j, axis, fraction) mean ``dst[j, axis] - dst[i, axis]`` stays at least
# ``fraction`` of its neutral value (brows left to right, the lip centres
# between the corners, the bottom lip below the top lip).
ORDER = (
    (2, 3, 0, 0.3),
    (3, 4, 0, 0.3),
    (4, 5, 0, 0.3),
    (5, 6, 0, 0.3),
    (6, 7, 0, 0.3),
    (10, 12, 0, 0.25),
    (12, 11, 0, 0.25),
    (10, 13, 0, 0.25),
    (13, 11, 0, 0.25),
    (12, 13, 1, 0.5),
)


def plausible(destination: np.ndarray, neutral: np.ndarray, order=ORDER, passes: int = 4) -> np.ndarray:
    """Marker positions with the face's ordering kept (see ORDER), shape (14, 2).

    Parameters are clipped to [-1, 1] but not to each other: a bottom lip at
    v = -1 is a third of the face height above its rest, through the top lip.
    No face does that; each violated pair is pushed apart symmetrically to its
    minimum gap (a few passes settle the chains), so the warp never has to
    mirror a region. Pairs already in order are untouched.
    """
    p = np.array(destination, float)
    for _ in range(passes):
        moved = False
        for i, j, ax, frac in order:
            need = frac * (neutral[j, ax] - neutral[i, ax])
            gap = p[j, ax] - p[i, ax]
            if gap < need:
                half = 0.5 * (need - gap)
                p[i, ax] -= half
                p[j, ax] += half
                moved = True
        if not moved:
            break
    return p


def head_geometry(conformation: Conformation) -> HeadGeometry:
    """The head on a face texture, estimated from its conformation points (texture pixels).

    The ellipse spans the head with its hair and ears: from a little above the
    forehead markers to a little below the bottom lip (the chin), 1.5 face
    widths wide; roll and scale pivot under the jaw, where the head sits on
    the neck.
    """
    pts = conformation.points
    fw = conformation.metrics.face_width
    ref = pts[[0, 1, 8, 9]]
    top = pts[[0, 1], 1].mean() - 0.42 * fw
    bottom = pts[13, 1] + 0.42 * fw
    centre = (float(ref[:, 0].mean()), float((top + bottom) / 2))
    pivot = (centre[0], float(bottom - 0.24 * (bottom - top) / 2))
    return HeadGeometry(centre, (0.74 * fw, float((bottom - top) / 2)), pivot, float(fw))


def head_weight(nodes: np.ndarray, geom: HeadGeometry, size: tuple[float, float]) -> np.ndarray:
    """How much of the head's motion each node follows, shape (N,): 1 over the head, 0 at the border.

    Between the head ellipse and the texture border (along each ray from the
    head's centre) the weight falls as a smooth step, using all the room there
    is, so the band stretches and squeezes as little as it can.
    """
    w, h = size
    cx, cy = geom.centre
    rx, ry = geom.radii
    a = (nodes[:, 0] - cx) / rx
    b = (nodes[:, 1] - cy) / ry
    r = np.hypot(a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        da, db = a / r, b / r
        # Normalised radius where the ray from the centre leaves the texture.
        tx = np.where(da > 0, (w - cx) / (rx * da), np.where(da < 0, -cx / (rx * da), np.inf))
        ty = np.where(db > 0, (h - cy) / (ry * db), np.where(db < 0, -cy / (ry * db), np.inf))
    rb = np.minimum(tx, ty)
    rb = np.where(np.isfinite(rb), rb, 1e9)
    r_in = np.minimum(1.0, 0.7 * rb)
    u = np.clip((r - r_in) / np.maximum(rb - r_in, 1e-9), 0.0, 1.0)
    return 1.0 - u * u * (3.0 - 2.0 * u)


def barycentric(points: np.ndarray, size: tuple[float, float], cells: int):
    """Grid nodes and weights that place texture points on the warped grid exactly as drawn.

    Returns
    -------
    idx : ndarray, shape (K, 3), node indices of the grid triangle holding each point
    wts : ndarray, shape (K, 3), its barycentric weights
    """
    w, h = size
    n = cells + 1
    g = np.asarray(points, float) / (w, h) * cells
    i0 = np.clip(np.floor(g).astype(int), 0, cells - 1)
    fx, fy = (g - i0).T
    a = i0[:, 1] * n + i0[:, 0]
    b, c, d = a + 1, a + n, a + n + 1
    upper = fx >= fy  # triangle (a, b, d), else (a, d, c)
    idx = np.where(upper[:, None], np.stack([a, b, d], 1), np.stack([a, d, c], 1))
    wts = np.where(upper[:, None], np.stack([1 - fx, fx - fy, fy], 1), np.stack([1 - fy, fx, fy - fx], 1))
    return idx, wts


class MorphFace:
    """A face texture with conformation points, warped on a ``cells x cells`` grid.

    Parameters
    ----------
    conformation : Conformation
        Marker positions on the texture (texture pixels).
    cells : int
        Grid cells per side (80 by default).
    canvas : float
        Size in pixels of the square the face is drawn into (the texture is scaled to it).
    head_motion : bool
        Whether :meth:`update` will be given head poses (without, more of the
        grid is static and drawn as merged quads).
    min_area : float
        No grid triangle gets smaller than this fraction of its rest area.
    """

    def __init__(
        self,
        conformation: Conformation,
        cells: int = 80,
        canvas: float = 512.0,
        lines=DEFAULT_LINES,
        params: WarpParams = WarpParams(),
        head_motion: bool = True,
        min_area: float = 0.1,
    ):
        self.conformation = conformation
        self.cells = cells
        w, h = conformation.image_size
        self.size = (w, h)
        self.scale = np.array([canvas / w, canvas / h])
        self.neutral = conformation.points
        self.metrics = conformation.metrics
        self.maxima = self.metrics.maxima()
        self.nodes = grid_nodes((w, h), cells)
        self.texcoords = self.nodes / (w, h)
        self.grid_triangles = grid_triangles(cells)
        self.warp_grid = BeierNeelyWarp(
            self.nodes, self.neutral, lines, scale=self.metrics.face_width, params=params
        )
        self.head = head_geometry(conformation)
        self.weight = head_weight(self.nodes, self.head, (w, h))
        static = self.warp_grid.static_nodes()
        if head_motion:
            static &= self.weight == 0
        self.triangles = draw_triangles(cells, static)
        self.guard = FoldGuard(self.nodes, self.grid_triangles, (cells + 1, cells + 1), min_area)
        top, bot = mouth_slit_edges(self.neutral)
        self._slit_idx, self._slit_w = barycentric(np.concatenate([top, bot]), (w, h), cells)
        self.teeth_height = 0.35 * abs(self.neutral[13, 1] - self.neutral[12, 1])
        self.neutral_gap = float(np.max(bot[:, 1] - top[:, 1]))
        self.warped = self.nodes
        self.positions = self.nodes * self.scale
        self.pose_fraction = 1.0

    def destination(self, params) -> np.ndarray:
        """Marker positions on the texture for parameters (14, 2), in the face's order."""
        return plausible(denormalise(params, self.neutral, self.maxima), self.neutral)

    def head_only(self, pose: Pose) -> tuple[np.ndarray, float]:
        """The rest grid moved by the head pose alone (texture pixels), and the fraction of the
        pose it shows: all of it unless the room between head and border cannot take it
        without a fold, then the largest fraction that can (bisection)."""

        def moved(p):
            return self.nodes + self.weight[:, None] * (self.head.apply(self.nodes, p) - self.nodes)

        y = moved(pose)
        if self.guard.bad(y).size == 0:
            return y, 1.0
        lo, hi, best = 0.0, 1.0, self.nodes
        for _ in range(7):
            mid = 0.5 * (lo + hi)
            y = moved(pose.scaled(mid))
            if self.guard.bad(y).size == 0:
                lo, best = mid, y
            else:
                hi = mid
        return best, lo

    def update(self, params, pose: Pose | None = None) -> np.ndarray:
        """Warp the grid for parameters and a head pose; node positions on the canvas, (N, 2)."""
        dst = self.destination(params)
        self._dst = dst
        warped = self.warp_grid.warp(dst)
        if pose is None or pose.is_neutral():
            start, target, self.pose_fraction = self.nodes, warped, 1.0
        else:
            start, k = self.head_only(pose)
            self.pose_fraction = k
            p = pose if k == 1.0 else pose.scaled(k)
            target = warped + self.weight[:, None] * (self.head.apply(warped, p) - warped)
        self.warped = self.guard.limit(start, target)
        self.positions = self.warped * self.scale
        return self.positions

    def mouth_parts(self) -> list[Part]:
        """The mouth interior and teeth behind the grid for the last update (canvas pixels).

        Its edges are the slit's edges on the warped grid, placed exactly where
        the grid draws them (barycentric in their triangles), so the interior
        fills the opening whatever the warp, the fold guard and the head did.
        """
        m = (self.positions[self._slit_idx] * self._slit_w[..., None]).sum(axis=1)
        top, bot = m[:N_MOUTH], m[N_MOUTH:]
        dv = bot - top
        gap = np.hypot(dv[:, 0], dv[:, 1])
        if gap.max() < 0.5:
            return []
        # "Down" across the mouth, along the slit's own direction (the head may roll).
        down = np.mean(dv, axis=0)
        down = down / max(np.hypot(*down), 1e-9)
        unit = np.where(gap[:, None] > 1e-6, dv / np.maximum(gap, 1e-9)[:, None], down)
        # Teeth show only as far as the lips part beyond the neutral slit.
        opening = np.maximum(gap - self.neutral_gap * self.scale[1], 0.0)
        th = np.minimum(opening, self.teeth_height * self.scale[1])
        upper = top + unit * th[:, None]
        lower_th = np.minimum(opening * 0.5, self.teeth_height * 0.8 * self.scale[1])
        lower = bot - unit * lower_th[:, None]
        inner = slice(2, -2)
        # Drawn a little wider than the gap: the opaque lips cover the margin.
        return [
            Part("mouth", MOUTH_INTERIOR, strip(top - 1.5 * unit, bot + 1.5 * unit)),
            Part("teeth", TEETH, strip(top[inner], upper[inner])),
            Part("teeth", TEETH, strip(lower[inner], bot[inner])),
        ]
