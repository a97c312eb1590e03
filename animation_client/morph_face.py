"""The morph face, pure: a textured grid warped by Beier-Neely lines, and its mouth interior.

Parameters are retargeted with the texture's own face metrics (from its
conformation points), so the morph face moves in proportion to its own shape.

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

from protocol.layout import denormalise

from .cartoon import MOUTH_INTERIOR, TEETH, Part, strip
from .morph import DEFAULT_LINES, BeierNeelyWarp, WarpParams, grid_nodes, grid_triangles, mouth_line
from .points import Conformation

N_MOUTH = 17


def mouth_slit_edges(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Upper and lower edges of the lips' meeting line on the texture, shape (N_MOUTH, 2) each."""
    line = mouth_line(points, N_MOUTH)
    return line - (0, 1.5), line + (0, 1.5)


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
    """

    def __init__(self, conformation: Conformation, cells: int = 80, canvas: float = 512.0,
                 lines=DEFAULT_LINES, params: WarpParams = WarpParams()):
        self.conformation = conformation
        self.cells = cells
        w, h = conformation.image_size
        self.scale = np.array([canvas / w, canvas / h])
        self.neutral = conformation.points
        self.metrics = conformation.metrics
        self.maxima = self.metrics.maxima()
        self.nodes = grid_nodes((w, h), cells)
        self.texcoords = self.nodes / (w, h)
        self.warp_grid = BeierNeelyWarp(self.nodes, self.neutral, lines,
                                        scale=self.metrics.face_width, params=params)
        self.triangles = draw_triangles(cells, self.warp_grid.static_nodes())
        top, bot = mouth_slit_edges(self.neutral)
        self.warp_mouth = BeierNeelyWarp(np.concatenate([top, bot]), self.neutral, lines,
                                         scale=self.metrics.face_width, params=params)
        self.teeth_height = 0.35 * abs(self.neutral[13, 1] - self.neutral[12, 1])
        self.neutral_gap = float(np.max(bot[:, 1] - top[:, 1]))
        self.positions = self.nodes * self.scale

    def destination(self, params) -> np.ndarray:
        """Marker positions on the texture for parameters (14, 2)."""
        return denormalise(params, self.neutral, self.maxima)

    def update(self, params) -> np.ndarray:
        """Warp the grid for parameters; returns node positions on the canvas, shape (N, 2)."""
        dst = self.destination(params)
        self._dst = dst
        self.positions = self.warp_grid.warp(dst) * self.scale
        return self.positions

    def mouth_parts(self) -> list[Part]:
        """The mouth interior and teeth behind the grid for the last update (canvas pixels)."""
        dst = getattr(self, "_dst", self.neutral)
        m = self.warp_mouth.warp(dst) * self.scale
        top, bot = m[:N_MOUTH], m[N_MOUTH:]
        gap = np.maximum(bot[:, 1] - top[:, 1], 0.0)
        if gap.max() < 0.5:
            return []
        bot = np.stack([bot[:, 0], top[:, 1] + gap], 1)
        # Teeth show only as far as the lips part beyond the neutral slit.
        opening = np.maximum(gap - self.neutral_gap * self.scale[1], 0.0)
        th = np.minimum(opening, self.teeth_height * self.scale[1])
        upper = top + np.stack([np.zeros_like(th), th], 1)
        lower_th = np.minimum(opening * 0.5, self.teeth_height * 0.8 * self.scale[1])
        lower = bot - np.stack([np.zeros_like(lower_th), lower_th], 1)
        inner = slice(2, -2)
        # Drawn a little wider than the gap: the opaque lips cover the margin.
        pad = np.array([[0, -2.0]]), np.array([[0, 2.0]])
        return [Part("mouth", MOUTH_INTERIOR, strip(top + pad[0], bot + pad[1])),
                Part("teeth", TEETH, strip(top[inner], upper[inner])),
                Part("teeth", TEETH, strip(lower[inner], bot[inner]))]
