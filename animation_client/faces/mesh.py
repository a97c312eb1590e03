"""The morph face's mesh: fine where the face moves most, coarse where it barely moves. Pure.

A software rasteriser (Mesa's llvmpipe) pays for every triangle it sets up, about
a microsecond each on one core, so the uniform 80 x 80 grid of the first client
(12 800 triangles) cost more than filling the whole panel. This mesh keeps that
grid's spacing only where the warp needs it and is several times coarser
elsewhere, in three nested zones laid out from the conformation points (sizes in
face widths ``fw``; ``detail`` scales every spacing):

    mouth      corners +- 0.25 fw, top lip - 0.16 fw .. bottom lip + 0.34 fw   2 s
    head       the head ellipse and 0.1 fw around it, down to the chin's reach 2.7 s
    picture    everything, and the border                                   10 s

where ``s = picture side / detail`` (6.4 px for the default 512 px face at the
default detail of 80): about 1 200 triangles. The head's zone is as fine as the face's: a turn moves
the head's outline and cheeks the most unevenly (head.py's relief falls off
there), and coarser triangles would show as kinks in the jaw line. Each zone is a square lattice of nodes; a
coarser zone's nodes closer than half its spacing to a finer zone are left out,
and the nodes are joined by a Delaunay triangulation (well-shaped triangles
without slivers at the changes of spacing). The slit where the lips meet (the
transparent cut of the texture, :func:`animation_client.faces.morph_face.mouth_slit_edges`)
is part of the mesh: its upper and lower edges are rows of nodes, so that when the
lips part the opening is bounded exactly by them and the mouth interior is drawn
to those nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay

from animation_client.faces.fold import mesh_neighbours

__all__ = ["FaceMesh", "face_mesh"]


@dataclass(frozen=True)
class FaceMesh:
    """Nodes and triangles of a face texture's mesh, at rest.

    Attributes
    ----------
    nodes : ndarray, shape (N, 2)
        Node positions, texture pixels (x right, y down).
    triangles : ndarray, shape (T, 3), int64
        Node indices, each triangle with positive signed area (x right, y down).
    slit : ndarray, shape (2, K), int64
        Node indices of the slit's upper and lower edges, corner to corner.
    neighbours : tuple of ndarray
        ``(indptr, indices)``: the nodes joined to each node by an edge (CSR), except
        across the slit: the lips are two sides that part, and smoothing one with the
        other (the fold guard's relaxation) would close the mouth.
    """

    nodes: np.ndarray
    triangles: np.ndarray
    slit: np.ndarray
    neighbours: tuple[np.ndarray, np.ndarray]
    _delaunay: Delaunay

    def locate(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The triangle holding each point (at rest) and its barycentric weights.

        Returns
        -------
        idx : ndarray, shape (K, 3)
            Node indices of the triangle holding each point.
        wts : ndarray, shape (K, 3)
            Weights summing to 1 (points outside the mesh take the nearest triangle's,
            extrapolated).
        """
        pts = np.asarray(points, float)
        d = self._delaunay
        s = d.find_simplex(pts)
        if (s < 0).any():  # outside: the triangle whose centroid is nearest
            cent = self.nodes[self.triangles].mean(axis=1)
            far = np.flatnonzero(s < 0)
            s[far] = np.argmin(((pts[far, None] - cent[None]) ** 2).sum(-1), axis=1)
        T = d.transform[s]
        b = np.einsum("kij,kj->ki", T[:, :2], pts - T[:, 2])
        wts = np.column_stack([b, 1.0 - b.sum(axis=1)])
        return self._ordered[s], wts

    @property
    def _ordered(self) -> np.ndarray:
        # The Delaunay simplices in their own vertex order (the weights refer to it).
        return self._delaunay.simplices


def _lattice(box, spacing: float) -> np.ndarray:
    x0, y0, x1, y1 = box
    nx = max(1, int(round((x1 - x0) / spacing)))
    ny = max(1, int(round((y1 - y0) / spacing)))
    xs, ys = np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1)
    return np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)


def _inside(points: np.ndarray, box, margin: float) -> np.ndarray:
    x0, y0, x1, y1 = box
    x, y = points[:, 0], points[:, 1]
    return (x > x0 - margin) & (x < x1 + margin) & (y > y0 - margin) & (y < y1 + margin)


def _clip(box, w: float, h: float):
    x0, y0, x1, y1 = box
    return max(0.0, x0), max(0.0, y0), min(w, x1), min(h, y1)


def face_mesh(
    size: tuple[float, float],
    points: np.ndarray,
    head_box: tuple[float, float, float, float],
    slit: tuple[np.ndarray, np.ndarray],
    detail: int = 80,
) -> FaceMesh:
    """The mesh of a face texture (see the module docstring).

    Parameters
    ----------
    size : (w, h)
        Texture size, pixels.
    points : ndarray, shape (14, 2)
        Conformation points (texture pixels, marker order).
    head_box : (x0, y0, x1, y1)
        The head ellipse's bounding box, texture pixels.
    slit : (upper, lower)
        The mouth slit's edges, shape (K, 2) each, corner to corner.
    detail : int
        The finest spacing is ``max(w, h) / detail`` pixels.
    """
    w, h = float(size[0]), float(size[1])
    p = np.asarray(points, float)
    fw = float(abs(p[2, 0] - p[7, 0]))
    s = max(w, h) / max(2, int(detail))
    mouth = (
        p[10, 0] - 0.25 * fw,
        min(p[12, 1], p[10, 1], p[11, 1]) - 0.16 * fw,
        p[11, 0] + 0.25 * fw,
        p[13, 1] + 0.34 * fw,
    )
    hx0, hy0, hx1, hy1 = head_box
    # Down to where the chin's morph line reaches (morph.py: the chin 0.35 fw below the
    # bottom lip, its line acting 0.6 fw around it).
    head = (hx0 - 0.1 * fw, hy0 - 0.1 * fw, hx1 + 0.1 * fw, max(hy1 + 0.1 * fw, p[13, 1] + 1.0 * fw))
    zones = [((0.0, 0.0, w, h), 10.0 * s), (head, 2.7 * s), (mouth, 2.0 * s)]
    zones = [(_clip(b, w, h), sp) for b, sp in zones]
    upper, lower = (np.asarray(e, float) for e in slit)
    parts = []
    for k, (box, sp) in enumerate(zones):
        g = _lattice(box, sp)
        if k + 1 < len(zones):
            g = g[~_inside(g, zones[k + 1][0], 0.5 * sp)]
        parts.append(g)
    # Near the slit only its own nodes: none between its edges, none closer than half the
    # finest spacing to them (no sliver joins an edge to a lattice node beside it).
    g = parts[-1]
    edge = np.concatenate([upper, lower])
    near = np.min(np.hypot(*(g[:, None] - edge[None]).transpose(2, 0, 1)), axis=1) < 0.6 * s
    between = (g[:, 0] > upper[0, 0]) & (g[:, 0] < upper[-1, 0])
    ui = np.interp(g[:, 0], upper[:, 0], upper[:, 1])
    li = np.interp(g[:, 0], lower[:, 0], lower[:, 1])
    inside_slit = between & (g[:, 1] > ui - 0.5 * s) & (g[:, 1] < li + 0.5 * s)
    parts[-1] = g[~(near | inside_slit)]
    # The picture's border, at the coarsest spacing (corners included).
    b = zones[0][1]
    xs = np.linspace(0, w, max(2, int(round(w / b))) + 1)
    ys = np.linspace(0, h, max(2, int(round(h / b))) + 1)
    border = np.concatenate(
        [np.column_stack([xs, np.zeros_like(xs)]), np.column_stack([xs, np.full_like(xs, h)])]
        + [np.column_stack([np.zeros_like(ys), ys]), np.column_stack([np.full_like(ys, w), ys])]
    )
    # Inner nodes keep clear of the border (a node a pixel from it makes a sliver).
    inner = np.concatenate(parts)
    margin = 0.45 * np.concatenate([np.full(len(g), sp) for g, (_, sp) in zip(parts, zones)])
    clear = (
        (inner[:, 0] >= margin)
        & (inner[:, 0] <= w - margin)
        & (inner[:, 1] >= margin)
        & (inner[:, 1] <= h - margin)
    )
    lattice = np.concatenate([inner[clear], border])
    # Coincident nodes (zones meeting on the border) are one node.
    lattice = np.unique(np.round(lattice, 6), axis=0)
    nodes = np.concatenate([lattice, upper, lower])
    k = len(upper)
    slit_idx = np.stack([len(lattice) + np.arange(k), len(lattice) + k + np.arange(k)])
    d = Delaunay(nodes)
    tri = d.simplices.astype(np.int64)
    q = nodes[tri]
    area = 0.5 * (
        (q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1])
        - (q[:, 1, 1] - q[:, 0, 1]) * (q[:, 2, 0] - q[:, 0, 0])
    )
    flip = area < 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    indptr, nb = mesh_neighbours(tri, len(nodes))
    side = np.zeros(len(nodes), np.int8)
    side[slit_idx[0]], side[slit_idx[1]] = 1, 2
    owner = np.repeat(np.arange(len(nodes)), np.diff(indptr))
    keep = ~(((side[owner] == 1) & (side[nb] == 2)) | ((side[owner] == 2) & (side[nb] == 1)))
    # (the corners' two nodes stay joined: the lips meet there)
    corners = {int(slit_idx[0, 0]), int(slit_idx[1, 0]), int(slit_idx[0, -1]), int(slit_idx[1, -1])}
    keep |= np.isin(owner, list(corners)) & np.isin(nb, list(corners))
    counts = np.bincount(owner[keep], minlength=len(nodes))
    indptr = np.concatenate([[0], np.cumsum(counts)])
    return FaceMesh(nodes, tri, slit_idx, (indptr, nb[keep]), d)
