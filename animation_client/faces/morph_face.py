"""The morph face, pure: a textured mesh warped by Beier-Neely lines, its mouth's inside and its eyes.

Parameters are retargeted with the texture's own face metrics (from its
conformation points), so the morph face moves in proportion to its own shape.

The head moves the face, not the picture: the head pose turns, tilts and
rolls the mesh nodes over the head fully and those between the head and the
texture's border less and less (a smooth band down to zero at the border); its
shift and scale move the neck and shoulders below the head too, less towards
the picture's edges; so the background and the picture's frame stay where they
are. A fold guard (fold.py) keeps every mesh triangle from flipping or
collapsing, whatever the parameters and the pose.

No stretched teeth: the mesh has a thin slit where the lips meet (its edges are
rows of nodes, mesh.py). The lines of each lip act on their side of it only, so
when the lips part the slit's triangles stretch instead of the lips; what shows
there is the mouth's inside, drawn over them (:meth:`MorphFace.mouth_parts`) to
the slit's edges exactly, fading in as the lips part beyond their rest, with
teeth of a fixed height: nothing inside the mouth is a stretched copy of the
picture, and a closed mouth is the picture's own.
"""

from __future__ import annotations

import numpy as np

from animation_client.faces.cartoon import (
    MOUTH_DEEP,
    MOUTH_INTERIOR,
    TEETH,
    TEETH_SHADE,
    TONGUE,
)
from animation_client.faces.fold import FoldGuard
from animation_client.faces.head import HeadGeometry, Pose
from animation_client.faces.mesh import face_mesh
from animation_client.faces.morph import DEFAULT_LINES, BeierNeelyWarp, WarpParams, mouth_line
from animation_client.faces.morph_eyes import (
    eye_regions,
    iris_patch,
    iris_texcoords,
    lash_line,
    lid_patch,
    lid_positions,
)
from animation_client.faces.points import Conformation
from animation_client.faces.shapes import Part, mix, segments
from protocol.layout import denormalise

N_MOUTH = 17
TEETH_LOW = (228, 220, 206, 255)  # the lower teeth, in the mouth's shadow
FADE_PX = 3.0  # the mouth's inside fades in over the first pixels the lips part
UPPER_TEETH, LOWER_TEETH = 8, 6
TOOTH_DARK = (150, 132, 118, 255)  # a tooth deep in the mouth's corner
TONGUE_DEEP = (164, 58, 70, 255)


def mouth_slit_edges(points: np.ndarray, n: int = N_MOUTH) -> tuple[np.ndarray, np.ndarray]:
    """Upper and lower edges of the slit where the lips meet, shape (n, 2) each (texture px).

    Thin (0.5 px + 1.5 % of the mouth width each side of the mouth line in the
    middle, 0.5 px at the corners): closed, it shows the picture's own line
    between the lips; parted, its triangles stretch and the mouth's inside is
    drawn over them to these edges (:meth:`MorphFace.mouth_parts`).
    """
    line = mouth_line(points, n)
    width = float(np.hypot(*(points[11] - points[10])))
    u = np.linspace(0.0, 1.0, n)
    half = (0.5 + 0.015 * width * 4 * u * (1 - u))[:, None]
    return line - half * (0, 1), line + half * (0, 1)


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


def body_weight(nodes: np.ndarray, geom: HeadGeometry, size: tuple[float, float]) -> np.ndarray:
    """How much of the head's shift and scale the neck and shoulders below it follow, shape (N,).

    A performer who leans or moves in the frame moves the neck and shoulders
    with the head, not the head alone on a fixed body (the neck would shear
    into a slanted stick): below the head, within about a face width of its
    middle, nodes follow 0.8 of the shift, less towards the picture's bottom
    edge and its sides, where the picture's frame stays.
    """
    w, h = size
    cx = geom.centre[0]
    chin = geom.centre[1] + geom.radii[1]
    fw = geom.face_width
    across = _fall(np.abs(nodes[:, 0] - cx) / fw, 0.6, 1.7)
    below = np.clip((nodes[:, 1] - (chin - 0.3 * fw)) / (0.3 * fw), 0.0, 1.0)
    down = 1.0 - np.clip((nodes[:, 1] - chin) / max(h - chin, 1e-9), 0.0, 1.0) ** 2
    edge = 1.0 - _fall(np.minimum(nodes[:, 0], w - nodes[:, 0]) / fw, 0.0, 0.5)  # the frame stays
    return 0.8 * across * below * down * edge


def _fall(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """1 up to ``t0``, falling as cos^2 to 0 at ``t1``."""
    u = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return np.cos(0.5 * np.pi * u) ** 2


def nose_relief(nodes: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Extra depth of the nose over the head's relief at nodes, shape (N,): a bump between the
    cheekbones and the top lip, so that in a turn the nose moves over the cheeks."""
    fw = abs(points[2, 0] - points[7, 0])
    tip = np.array(
        [
            (points[8, 0] + points[9, 0]) / 2,
            points[8:10, 1].mean() + 0.5 * (points[12, 1] - points[8:10, 1].mean()),
        ]
    )
    d2 = ((nodes - tip) ** 2).sum(axis=1) / (0.14 * fw) ** 2
    return NOSE_DEPTH * np.exp(-0.5 * d2)


NOSE_DEPTH = 0.22  # the nose's tip over the face's front, in the head's relief units


class MorphFace:
    """A face texture with conformation points, warped on its mesh (mesh.py).

    Parameters
    ----------
    conformation : Conformation
        Marker positions on the texture (texture pixels).
    cells : int
        The mesh's detail: its finest spacing, at the mouth, is the texture's side
        over ``cells`` (80 by default); it is coarser over the face, the head and
        the background.
    canvas : float
        Size in pixels of the square panel the face is drawn into. The texture is
        scaled to cover it with its aspect ratio kept (a wide photo is not
        squashed), centred on the head as far as the picture reaches.
    head_motion : bool
        Whether :meth:`update` will be given head poses.
    min_area : float
        No mesh triangle gets smaller than this fraction of its rest area.
    image : ndarray, shape (h, w, 3 or 4), optional
        The texture, to find its eyes' irises (morph_eyes.py); without it the eyes
        are placed from the conformation points alone.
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
        image: np.ndarray | None = None,
    ):
        self.conformation = conformation
        self.cells = cells
        w, h = conformation.image_size
        self.size = (w, h)
        self.neutral = conformation.points
        self.metrics = conformation.metrics
        self.maxima = self.metrics.maxima()
        self.head = head_geometry(conformation)
        c = float(canvas)
        k = c / min(w, h)
        self.scale = np.array([k, k])
        centre = np.array(self.head.centre)
        self.offset = np.clip(c / 2 - k * centre, [c - k * w, c - k * h], [0.0, 0.0])
        (cx, cy), (rx, ry) = self.head.centre, self.head.radii
        top, bot = mouth_slit_edges(self.neutral)
        self.mesh = face_mesh((w, h), self.neutral, (cx - rx, cy - ry, cx + rx, cy + ry), (top, bot), cells)
        self.nodes = self.mesh.nodes
        self.texcoords = self.nodes / (w, h)
        self.triangles = self.mesh.triangles.astype(np.uint32)
        self.warp_grid = BeierNeelyWarp(
            self.nodes, self.neutral, lines, scale=self.metrics.face_width, params=params
        )
        self.weight = head_weight(self.nodes, self.head, (w, h))
        self.shift_weight = np.maximum(self.weight, body_weight(self.nodes, self.head, (w, h)))
        self.nose = nose_relief(self.nodes, self.neutral)
        self._rest_relief = self.head.relief(self.nodes)  # (the rest mesh's, every frame)
        # (one edge step of this mesh is about two of the 80 x 80 grid's cells: spread 1)
        self.guard = FoldGuard(self.nodes, self.mesh.triangles, self.mesh.neighbours, min_area, spread=1)
        self.teeth_height = 0.35 * abs(self.neutral[13, 1] - self.neutral[12, 1])
        self.neutral_gap = float(np.max(bot[:, 1] - top[:, 1]))
        self.warped = self.nodes
        self.positions = self.to_canvas(self.nodes)
        self.pose_fraction = 1.0
        # The eyes: an iris patch and a lid patch each, carried by the mesh.
        self.eye_regions = eye_regions(self.neutral, image)
        self.iris = [iris_patch(r) for r in self.eye_regions]
        self.lids = [lid_patch(r) for r in self.eye_regions]
        self._iris_at = [self.mesh.locate(p.rest) for p in self.iris]

    def to_canvas(self, points: np.ndarray) -> np.ndarray:
        """Texture pixels to panel pixels (the texture covering the panel, aspect kept)."""
        return np.asarray(points, float) * self.scale + self.offset

    def from_canvas(self, points: np.ndarray) -> np.ndarray:
        """Panel pixels to texture pixels."""
        return (np.asarray(points, float) - self.offset) / self.scale

    def destination(self, params) -> np.ndarray:
        """Marker positions on the texture for parameters (14, 2), in the face's order."""
        return plausible(denormalise(params, self.neutral, self.maxima), self.neutral)

    def _posed(self, points: np.ndarray, pose: Pose, relief=None) -> np.ndarray:
        """``points`` (the mesh's nodes, rest or warped) moved by the head pose: the turn, tilt
        and roll with the head's weight, the shift and scale with the head's and the body's
        (``relief``: the head's relief at ``points``, when known)."""
        from dataclasses import replace

        turned = self.head.apply(points, replace(pose, x=0.0, y=0.0, scale=1.0), self.nose, relief)
        moved = points + self.weight[:, None] * (turned - points)
        shift = self.head.apply(moved, Pose(scale=pose.scale, x=pose.x, y=pose.y))
        return moved + self.shift_weight[:, None] * (shift - moved)

    def head_only(self, pose: Pose) -> tuple[np.ndarray, float]:
        """The rest mesh moved by the head pose alone (texture pixels), and the fraction of the
        pose it shows: all of it unless the room between head and border cannot take it
        without a fold, then the largest fraction that can (bisection)."""
        y = self._posed(self.nodes, pose, self._rest_relief)
        if self.guard.bad(y).size == 0:
            return y, 1.0
        lo, hi, best = 0.0, 1.0, self.nodes
        for _ in range(7):
            mid = 0.5 * (lo + hi)
            y = self._posed(self.nodes, pose.scaled(mid), self._rest_relief)
            if self.guard.bad(y).size == 0:
                lo, best = mid, y
            else:
                hi = mid
        return best, lo

    def update(self, params, pose: Pose | None = None) -> np.ndarray:
        """Warp the mesh for parameters and a head pose; node positions on the panel, (N, 2)."""
        dst = self.destination(params)
        self._dst = dst
        warped = self.warp_grid.warp(dst)
        if pose is None or pose.is_neutral():
            start, target, self.pose_fraction = self.nodes, warped, 1.0
        else:
            start, k = self.head_only(pose)
            self.pose_fraction = k
            target = self._posed(warped, pose if k == 1.0 else pose.scaled(k))
        self.warped = self.guard.limit(start, target)
        self.positions = self.to_canvas(self.warped)
        return self.positions

    def _carried(self, located) -> np.ndarray:
        """Panel positions of points located in the mesh at rest, where the mesh now is."""
        idx, wts = located
        return (self.positions[idx] * wts[..., None]).sum(axis=1)

    def eye_layers(self, looks) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The eyes' patches for the last update and ``looks`` (eyes.py, panel left eye first):
        ``(positions (V, 2) panel px, texcoords (V, 2) in [0, 1], triangles (T, 3))`` per
        patch, iris then lid for each eye, to draw over the mesh with its texture (an eye
        looking ahead needs no iris patch, an open one no lid)."""
        size = np.asarray(self.size, float)
        out = []
        for k, look in enumerate(looks):
            region, iris, lid = self.eye_regions[k], self.iris[k], self.lids[k]
            out.append(
                (
                    self._carried(self._iris_at[k]),
                    iris_texcoords(iris, region, look.gaze) / size,
                    iris.triangles,
                )
            )
            closure = float(np.clip(look.closure, 0.0, 1.0))
            if closure > 0.01:
                at = lid_positions(lid, region, closure)
                out.append((self._carried(self.mesh.locate(at)), lid.rest / size, lid.triangles))
        return out

    def lash_parts(self, looks) -> list[Part]:
        """The lash lines of closing lids (panel px), fading in as each lid comes down."""
        parts = []
        for k, look in enumerate(looks):
            closure = float(np.clip(look.closure, 0.0, 1.0))
            if closure <= 0.05:
                continue
            region = self.eye_regions[k]
            line = self._carried(self.mesh.locate(lash_line(region, closure)))
            ry = region.radii[1] * self.scale[1]
            u = np.linspace(0.0, np.pi, len(line))
            thick = (0.35 + 0.65 * np.sin(u))[:, None] * max(0.8, 0.16 * ry) * (0, 1)
            r, g, b, _ = region.lash
            alpha = int(255 * min(1.0, 2.5 * closure))
            parts.append(Part.of_strip("lash", (r, g, b, alpha), line - 0.4 * thick, line + 0.6 * thick))
        return parts

    def mouth_parts(self) -> list[Part]:
        """The inside of the mouth for the last update, drawn over the mesh (panel pixels).

        Its outline is the slit's edges, nodes of the mesh, where the mesh draws
        them, so it fills the opening exactly whatever the warp, the fold guard and
        the head did: a cavity darker towards the back, the upper teeth (a fixed
        height, lit at their edge, shaded towards the gum), the tongue rising from
        the bottom, and the lower teeth only once the mouth is wide open. It fades
        in over the first pixels the lips part beyond their rest, so a closed
        mouth is the picture's own.
        """
        top, bot = self.positions[self.mesh.slit[0]], self.positions[self.mesh.slit[1]]
        dv = bot - top
        gap = np.hypot(dv[:, 0], dv[:, 1])
        sy = self.scale[1]
        opening = np.maximum(gap - self.neutral_gap * sy, 0.0)  # beyond the slit at rest
        fade = float(np.clip(opening.max() / FADE_PX, 0.0, 1.0))
        if fade <= 0.0:
            return []
        # "Down" across the mouth, along the slit's own direction (the head may roll).
        down = np.mean(dv, axis=0)
        down = down / max(np.hypot(*down), 1e-9)
        unit = np.where(gap[:, None] > 1e-6, dv / np.maximum(gap, 1e-9)[:, None], down)

        def faded(c):
            return c[:3] + (int(c[3] * fade),)

        cavity = np.concatenate([top, bot[::-1][1:-1]])
        parts = [Part.of_fan("mouth", faded(MOUTH_INTERIOR), cavity, faded(MOUTH_DEEP))]
        inner = slice(2, -2)
        mid = len(top) // 2
        # The tongue: a mound in the lower half of the opening, clear of the corners.
        width = np.hypot(*(top[-1] - top[0]))
        centre = bot[mid] - unit[mid] * 0.15 * gap[mid]
        tw, th = 0.34 * width, 0.45 * gap[mid]
        ang = np.linspace(0.0, 2 * np.pi, 20, endpoint=False)
        across = np.array([-unit[mid, 1], unit[mid, 0]])
        tongue = centre + np.outer(tw * np.cos(ang), across) + np.outer(th * np.sin(ang), -unit[mid])
        # (kept inside the opening: no further down than its lower edge)
        tongue = _inside_opening(tongue, top, bot, unit[mid])
        parts.append(Part.of_fan("tongue", faded(TONGUE_DEEP), tongue, faded(TONGUE)))
        # Upper teeth, one by one: their height fixed, lit at the edge, shaded at the gum
        # and more towards the corners, where the mouth's shadow and the turn of the jaw are.
        th_up = np.minimum(0.62 * opening, self.teeth_height * sy)
        upper = top + unit * th_up[:, None]
        for a, b, u in segments(top[inner], upper[inner], UPPER_TEETH, 0.07):
            side = abs(2 * u - 1) ** 1.5
            parts.append(
                Part.of_strip(
                    "teeth",
                    faded(mix(TEETH_SHADE, TOOTH_DARK, side)),
                    a,
                    b,
                    faded(mix(TEETH, TEETH_SHADE, side)),
                )
            )
        # The lower teeth show only when the mouth is wide open: the tips of a row behind
        # the lower lip, in its shadow.
        wide = opening.max() - 2.2 * self.teeth_height * sy
        if wide > 0.8:
            low = slice(5, -5)
            h = min(wide, 0.4 * self.teeth_height * sy)
            lower = bot[low] - unit[low] * h
            for a, b, u in segments(bot[low], lower, LOWER_TEETH, 0.12):
                side = abs(2 * u - 1)
                parts.append(
                    Part.of_strip(
                        "teeth",
                        faded(mix(TOOTH_DARK, MOUTH_DEEP, 0.3)),
                        a,
                        b,
                        faded(mix(TEETH_LOW, TOOTH_DARK, side)),
                    )
                )
        return parts


def _inside_opening(points: np.ndarray, top: np.ndarray, bot: np.ndarray, down: np.ndarray) -> np.ndarray:
    """Points moved up (along ``-down``) to the opening's lower edge where they are below it."""
    across = np.array([-down[1], down[0]])
    u = (points - top[0]) @ across
    ub, vb = (bot - top[0]) @ across, (bot - top[0]) @ down
    order = np.argsort(ub)
    limit = np.interp(u, ub[order], vb[order])
    v = (points - top[0]) @ down
    return points - np.maximum(v - limit, 0.0)[:, None] * down
