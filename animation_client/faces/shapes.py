"""Flat shapes the faces are drawn with: coloured triangles with anti-aliased outlines and gradients. Pure.

A :class:`Part` is a layer: an RGBA colour and triangles (K, 3, 2), built as a
*fan* (a star-shaped polygon joined to its centroid, :func:`fan`) or a *strip*
(the band between two polylines, :func:`strip`). The way it was built says
which triangle edges are its outline, so the drawing can anti-alias exactly
those: for every vertex, the distances to the outline edges of its triangle
(:func:`edge_distances`) are interpolated across the triangle (a distance to
a line is affine, so exactly), and a pixel at distance ``d`` inside the
outline is covered ``clamp(0.5 + d, 0, 1)`` (``d`` in pixels): an analytic
edge, one pixel wide, on no extra triangle. ``inner`` gives a part a gradient:
the colour at a fan's centre, or on a strip's second polyline (``b``), blended
linearly to ``colour`` on the outline (the first polyline ``a``): volume for
cheeks, lips, teeth and eyes without textures.

A browser (or any other) viewer draws the same parts from the same numbers:
each part is its kind, its colours and its polygon (a fan's outline is the
second vertex of each of its triangles; a strip's polylines are the first and
second vertices of its first half of triangles).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "NO_EDGE",
    "Part",
    "edge_distances",
    "ellipse",
    "fan",
    "mix",
    "segments",
    "smooth_curve",
    "strip",
    "through",
]

Colour = tuple[int, int, int, int]
NO_EDGE = 1e4  # the distance given to vertices of edges that are not an outline (never faded)


@dataclass(frozen=True)
class Part:
    """One layer: a name, an RGBA colour and triangles, shape (K, 3, 2).

    ``edges`` is how the triangles were made (``"fan"``, ``"strip"``, or
    ``"none"``: any triangles); ``inner`` the colour at a fan's centre or a
    strip's ``b`` side (None: flat); ``aa`` whether a fan's or strip's outline is
    anti-aliased (False for a backdrop that fills its panel).
    """

    name: str
    colour: Colour
    triangles: np.ndarray
    edges: str = "none"
    inner: Colour | None = None
    aa: bool = True

    def vertices(self) -> np.ndarray:
        return self.triangles.reshape(-1, 2)

    @classmethod
    def of_fan(cls, name: str, colour: Colour, poly: np.ndarray, inner: Colour | None = None) -> Part:
        """A filled star-shaped polygon (N, 2), anti-aliased along its outline."""
        return cls(name, colour, fan(poly), "fan", inner)

    @classmethod
    def of_strip(
        cls, name: str, colour: Colour, a: np.ndarray, b: np.ndarray, inner: Colour | None = None
    ) -> Part:
        """The band between polylines ``a`` and ``b`` (N, 2 each), anti-aliased along both."""
        return cls(name, colour, strip(a, b), "strip", inner)

    @property
    def opaque(self) -> bool:
        """Drawn without blending: opaque, flat or opaque gradient, and no edge to fade."""
        faded = self.aa and self.edges != "none"
        return self.colour[3] >= 255 and not faded and (self.inner is None or self.inner[3] >= 255)

    def moved(self, triangles: np.ndarray) -> Part:
        """The same part with other triangles (moved, placed)."""
        return Part(self.name, self.colour, triangles, self.edges, self.inner, self.aa)


def fan(poly: np.ndarray) -> np.ndarray:
    """Triangles of a star-shaped polygon (N, 2) as a fan from its centroid, shape (N, 3, 2)."""
    poly = np.asarray(poly, float)
    out = np.empty((len(poly), 3, 2))
    out[:, 0] = np.add.reduce(poly, axis=0) / len(poly)  # the mean, without its dispatch
    out[:, 1] = poly
    out[:-1, 2] = poly[1:]
    out[-1, 2] = poly[0]
    return out


def strip(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Triangles of the band between polylines a and b (same length N), shape (2N-2, 3, 2):
    first the N-1 triangles (a[i], a[i+1], b[i+1]), then the N-1 (a[i], b[i+1], b[i])."""
    k = len(a) - 1
    out = np.empty((2 * k, 3, 2))
    out[:k, 0] = out[k:, 0] = a[:-1]
    out[:k, 1] = a[1:]
    out[:k, 2] = out[k:, 1] = b[1:]
    out[k:, 2] = b[:-1]
    return out


def segments(a: np.ndarray, b: np.ndarray, count: int, gap: float = 0.08, points: int = 4):
    """The band between polylines ``a`` and ``b`` (N, 2 each) cut across into ``count`` pieces.

    Each piece is ``(a_i, b_i, u)``: its stretch of both polylines resampled to ``points``
    points, ``gap`` of a piece's length left open between pieces, and ``u`` in [0, 1]
    where the piece's middle lies along the band (a row of teeth from a lip's line).
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    t = np.linspace(0.0, 1.0, len(a))
    k = np.arange(count)[:, None]
    ts = ((k + 0.5 * gap) + np.linspace(0.0, 1.0 - gap, points)[None, :]) / count  # (count, points)
    flat = ts.ravel()
    both = np.stack([np.interp(flat, t, c) for c in (a[:, 0], a[:, 1], b[:, 0], b[:, 1])], 1)
    both = both.reshape(count, points, 4)
    return [(both[i, :, :2], both[i, :, 2:], (i + 0.5) / count) for i in range(count)]


def mix(c0, c1, t: float) -> tuple[int, int, int, int]:
    """The colour ``t`` of the way from ``c0`` to ``c1`` (RGBA)."""
    t = min(max(float(t), 0.0), 1.0)
    return tuple(int(round(x + (y - x) * t)) for x, y in zip(c0, c1))  # type: ignore[return-value]


_CIRCLES: dict[int, np.ndarray] = {}


def ellipse(cx, cy, rx, ry, n=32) -> np.ndarray:
    """Points of an ellipse, shape (n, 2), clockwise on screen (y down) from +x."""
    unit = _CIRCLES.get(n)
    if unit is None:
        t = np.linspace(0, 2 * np.pi, n, endpoint=False)
        unit = _CIRCLES[n] = np.stack([np.cos(t), np.sin(t)], axis=1)
    return unit * (rx, ry) + (cx, cy)


_BERNSTEIN: dict[int, np.ndarray] = {}


def through(p0, mid, p2, n=16) -> np.ndarray:
    """Quadratic curve from p0 to p2 passing through ``mid`` halfway, shape (n, 2)."""
    w = _BERNSTEIN.get(n)
    if w is None:
        t = np.linspace(0, 1, n)
        w = _BERNSTEIN[n] = np.stack([(1 - t) ** 2, 2 * (1 - t) * t, t * t], 1)
    p0, mid, p2 = np.asarray(p0, float), np.asarray(mid, float), np.asarray(p2, float)
    return w @ np.stack([p0, 2 * mid - (p0 + p2) / 2, p2])


def smooth_curve(points, n: int = 24) -> np.ndarray:
    """A smooth curve through control points (Catmull-Rom), shape (n, 2), ends included."""
    P = np.asarray(points, float)
    P = np.vstack([2 * P[0] - P[1], P, 2 * P[-1] - P[-2]])
    seg = len(P) - 3
    t = np.linspace(0, seg, n)
    k = np.minimum(t.astype(int), seg - 1)
    u = (t - k)[:, None]
    p0, p1, p2, p3 = P[k], P[k + 1], P[k + 2], P[k + 3]
    return 0.5 * (
        (2 * p1)
        + (-p0 + p2) * u
        + (2 * p0 - 5 * p1 + 4 * p2 - p3) * u * u
        + (-p0 + 3 * p1 - 3 * p2 + p3) * u**3
    )


def _line_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points p (..., 2) to the lines through a and b (..., 2)."""
    d = b - a
    n = np.hypot(d[..., 0], d[..., 1])
    cross = d[..., 0] * (p[..., 1] - a[..., 1]) - d[..., 1] * (p[..., 0] - a[..., 0])
    return np.where(n > 1e-9, np.abs(cross) / np.maximum(n, 1e-9), NO_EDGE)


class _Layout:
    """Where each kind of vertex of a list of parts lies, for one sequence of part shapes."""

    def __init__(self, parts: list[Part]):
        fans: list[np.ndarray] = []
        ups: list[np.ndarray] = []
        downs: list[np.ndarray] = []
        i = 0
        for p in parts:
            k = len(p.triangles)
            if p.edges == "fan":
                if p.aa:
                    fans.append(np.arange(i, i + k))
            elif p.edges == "strip":
                h = k // 2
                if p.aa:
                    ups.append(np.arange(i, i + h))
                    downs.append(np.arange(i + h, i + 2 * h))
            i += k
        self.n = i
        self.counts = np.array([len(p.triangles) for p in parts])
        cat = np.concatenate
        self.fans = cat(fans) if fans else np.zeros(0, int)
        self.ups = cat(ups) if ups else np.zeros(0, int)
        self.downs = cat(downs) if downs else np.zeros(0, int)
        self._colour_key: tuple | None = None
        self._colour = np.zeros((0, 3, 4), np.float32)

    def colours(self, parts: list[Part]) -> np.ndarray:
        """Per vertex RGBA in 0..1, shape (n, 3, 4) (:func:`vertex_colours` of every part),
        kept while the parts' colours stay those of the last call: most layers keep theirs
        from frame to frame, only the fading ones change."""
        key = tuple((p.colour, p.inner) for p in parts)
        if key == self._colour_key:
            return self._colour
        base = np.asarray([p.colour for p in parts], np.float32) / 255.0
        colour = np.repeat(base, self.counts, axis=0)[:, None, :].repeat(3, axis=1)
        i = 0
        for p, k in zip(parts, self.counts):
            if p.inner is not None:
                inner = np.asarray(p.inner, np.float32) / 255.0
                if p.edges == "strip":
                    h = k // 2
                    colour[i : i + h, 2] = inner
                    colour[i + h : i + k, 1:] = inner
                else:
                    colour[i : i + k, 0] = inner
            i += k
        colour.flags.writeable = False  # shared by the calls that find it kept
        self._colour_key, self._colour = key, colour
        return colour


_LAYOUTS: dict[tuple, _Layout] = {}


def vertex_attributes(parts: list[Part]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every vertex of ``parts``, in order: positions (V, 2), RGBA in 0..1 (V, 4) and the
    distances to its outline (V, 2) (:func:`edge_distances`), computed for all parts at once
    (the layout of a sequence of part shapes is worked out once and kept)."""
    key = tuple((p.edges, p.aa, len(p.triangles)) for p in parts)
    lay = _LAYOUTS.get(key)
    if lay is None:
        if len(_LAYOUTS) > 256:
            _LAYOUTS.clear()
        lay = _LAYOUTS[key] = _Layout(parts)
    tris = np.concatenate([p.triangles for p in parts]).reshape(-1, 3, 2)
    colour = lay.colours(parts)
    edge = np.full((lay.n, 3, 2), NO_EDGE)
    if len(lay.fans):
        t = tris[lay.fans]
        edge[lay.fans, 0, :] = _line_distance(t[:, 0], t[:, 1], t[:, 2])[:, None]
        edge[lay.fans, 1:, :] = 0.0
    if len(lay.ups):
        up, down = tris[lay.ups], tris[lay.downs]
        a0, a1, b1, b0 = up[:, 0], up[:, 1], up[:, 2], down[:, 2]
        da_b1, da_b0 = _line_distance(b1, a0, a1), _line_distance(b0, a0, a1)
        db_a0, db_a1 = _line_distance(a0, b0, b1), _line_distance(a1, b0, b1)
        z = np.zeros(len(lay.ups))
        edge[lay.ups, :, 0] = np.stack([z, z, da_b1], 1)
        edge[lay.ups, :, 1] = np.stack([db_a0, db_a1, z], 1)
        edge[lay.downs, :, 0] = np.stack([z, da_b1, da_b0], 1)
        edge[lay.downs, :, 1] = np.stack([db_a0, z, z], 1)
    return tris.reshape(-1, 2), colour.reshape(-1, 4), edge.reshape(-1, 2)


def edge_distances(part: Part) -> np.ndarray:
    """Per vertex, the distances to its triangle's outline edges, shape (K, 3, 2) (canvas units).

    Two distances (two outlines for a strip, the one outline twice for a fan), each
    affine over a triangle, so interpolating them gives every pixel its distance to
    the outline; :data:`NO_EDGE` where a triangle has no outline edge.
    """
    t = part.triangles
    out = np.full(t.shape[:2] + (2,), NO_EDGE)
    if not part.aa:
        return out
    if part.edges == "fan":
        # (centre, p_i, p_i+1): the outline is p_i -> p_i+1.
        d = _line_distance(t[:, 0], t[:, 1], t[:, 2])
        out[:, 0, :] = d[:, None]
        out[:, 1:, :] = 0.0
    elif part.edges == "strip":
        k = len(t) // 2
        up, down = t[:k], t[k:]  # (a0, a1, b1) and (a0, b1, b0)
        a0, a1, b1 = up[:, 0], up[:, 1], up[:, 2]
        b0 = down[:, 2]
        # distance to a's segment a0-a1 and to b's segment b0-b1
        da = np.stack([np.zeros(k), np.zeros(k), _line_distance(b1, a0, a1)], 1)
        db = np.stack([_line_distance(a0, b0, b1), _line_distance(a1, b0, b1), np.zeros(k)], 1)
        out[:k, :, 0], out[:k, :, 1] = da, db
        da2 = np.stack([np.zeros(k), _line_distance(b1, a0, a1), _line_distance(b0, a0, a1)], 1)
        db2 = np.stack([_line_distance(a0, b0, b1), np.zeros(k), np.zeros(k)], 1)
        out[k:, :, 0], out[k:, :, 1] = da2, db2
    return out


def vertex_colours(part: Part) -> np.ndarray:
    """Per vertex RGBA in 0..1, shape (K, 3, 4): ``colour``, or the gradient to ``inner``."""
    c = np.asarray(part.colour, np.float32) / 255.0
    k = len(part.triangles)
    out = np.broadcast_to(c, (k, 3, 4)).copy()
    if part.inner is not None:
        inner = np.asarray(part.inner, np.float32) / 255.0
        if part.edges == "strip":
            h = k // 2
            out[:h, 2] = inner  # (a0, a1, b1)
            out[h:, 1:] = inner  # (a0, b1, b0)
        else:
            out[:, 0] = inner  # a fan's centre
    return out
