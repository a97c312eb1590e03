"""The cartoon face: layered polygons whose shape and motion follow the expression parameters.

The cartoon has its own conformation (head size, eye spacing, mouth width...),
set at initialisation. From it come the cartoon's neutral marker positions and,
through the face metrics of design.md, its own maxima: parameters are applied
as ``neutral + params * maxima * gain`` (``protocol.layout.denormalise``), so one
stream drives a narrow and a wide cartoon alike, each moving in proportion.

Every part is computed from those marker positions each frame and returned as
triangles, drawn back to front: hair behind the head, ears, face, jaw and
chin, cheeks, hair in front (volume over the crown, a fringe, no brim), nose,
mouth interior with teeth and tongue, lips, eyes (whites, pupils, lids),
eyebrows (tapered, thickest over the middle). :meth:`CartoonFace.frame` adds
the body (shoulders and a neck, which stay while the head moves: the neck's
top follows the head, its base does not) and places the head on the panel
moved by the head pose (head.py: roll, scale, shift, and a 2.5-D turn in which
the nose, standing out of the face, moves furthest). The bottom lip going down
moves the lip, the chin and the jaw; the mouth opens and shuts when the lips
part past a threshold (with hysteresis); the eyes blink at random.

Coordinates are cartoon canvas pixels, x right and y down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from animation_client.faces.head import HeadGeometry, Pose
from protocol.layout import FaceMetrics, denormalise

# Exact colours (RGBA) so screenshots can be measured by colour.
SKIN = (240, 196, 150, 255)
SKIN_SHADE = (226, 178, 132, 255)
HAIR = (90, 52, 30, 255)
HAIR_SHADE = (66, 38, 22, 255)  # the hair behind the head
HAIR_SHINE = (124, 78, 46, 255)
EAR = (232, 184, 140, 255)
NECK = (214, 166, 124, 255)
SHIRT = (60, 96, 140, 255)
COLLAR = (238, 238, 232, 255)
TONGUE = (200, 84, 96, 255)
CHEEK = (244, 170, 150, 255)
NOSE = (222, 170, 126, 255)
MOUTH_INTERIOR = (96, 18, 36, 255)
TEETH = (252, 250, 236, 255)
LIP = (204, 72, 84, 255)
LIP_LINE = (140, 40, 52, 255)
EYE_WHITE = (250, 250, 250, 255)
PUPIL = (40, 70, 120, 255)
BROW = (64, 36, 20, 255)
BACKGROUND = (200, 224, 236, 255)


@dataclass(frozen=True)
class Conformation:
    """The cartoon's own shape, canvas pixels (the canvas is ``size`` square)."""

    size: int = 512
    head_width: float = 300.0
    head_height: float = 380.0
    eye_spacing: float = 120.0
    eye_width: float = 52.0
    eye_height: float = 30.0
    eye_y: float = 230.0
    brow_gap: float = 36.0  # brow above eye centre
    brow_length: float = 70.0
    brow_thickness: float = 12.0
    mouth_width: float = 110.0
    mouth_y: float = 370.0
    lip_thickness: float = 14.0  # each lip, top to bottom
    jaw_width: float = 240.0
    gain: float = 1.0  # expressiveness: scales the maxima

    def neutral(self) -> np.ndarray:
        """The cartoon's neutral marker positions, shape (14, 2)."""
        c = self.size / 2
        ey, by = self.eye_y, self.eye_y - self.brow_gap
        el, er = c - self.eye_spacing / 2, c + self.eye_spacing / 2
        bl = self.brow_length / 2
        t = self.lip_thickness / 2
        p = np.array(
            [
                [c - self.eye_spacing * 0.4, by - 70],
                [c + self.eye_spacing * 0.4, by - 70],
                [el - bl, by + 4],
                [el, by - 6],
                [el + bl, by + 2],
                [er - bl, by + 2],
                [er, by - 6],
                [er + bl, by + 4],
                [el - 8, ey + 60],
                [er + 8, ey + 60],
                [c - self.mouth_width / 2, self.mouth_y],
                [c + self.mouth_width / 2, self.mouth_y],
                [c, self.mouth_y - t],
                [c, self.mouth_y + t],
            ],
            dtype=float,
        )
        return p


PRESETS = {
    "standard": Conformation(),
    "narrow": Conformation(
        head_width=220,
        head_height=420,
        eye_spacing=92,
        eye_width=40,
        eye_height=28,
        brow_length=52,
        mouth_width=76,
        jaw_width=170,
        mouth_y=385,
        eye_y=225,
    ),
    "wide": Conformation(
        head_width=400,
        head_height=330,
        eye_spacing=170,
        eye_width=64,
        eye_height=30,
        brow_length=96,
        mouth_width=170,
        jaw_width=360,
        mouth_y=360,
        eye_y=240,
        brow_thickness=14,
    ),
}


@dataclass(frozen=True)
class Part:
    """One layer: a name, an RGBA colour and triangles, shape (K, 3, 2)."""

    name: str
    colour: tuple[int, int, int, int]
    triangles: np.ndarray

    def vertices(self) -> np.ndarray:
        return self.triangles.reshape(-1, 2)


# -- triangulation helpers (pure numpy) ----------------------------------------


def fan(poly: np.ndarray) -> np.ndarray:
    """Triangles of a star-shaped polygon (N, 2) as a fan from its centroid, shape (N, 3, 2)."""
    c = poly.mean(axis=0)
    nxt = np.roll(poly, -1, axis=0)
    return np.stack([np.broadcast_to(c, poly.shape), poly, nxt], axis=1)


def strip(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Triangles of the band between polylines a and b (same length N), shape (2N-2, 3, 2)."""
    a0, a1, b0, b1 = a[:-1], a[1:], b[:-1], b[1:]
    return np.concatenate([np.stack([a0, a1, b1], 1), np.stack([a0, b1, b0], 1)])


def ellipse(cx, cy, rx, ry, n=32) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([cx + rx * np.cos(t), cy + ry * np.sin(t)], axis=1)


def through(p0, mid, p2, n=16) -> np.ndarray:
    """Quadratic curve from p0 to p2 passing through ``mid`` halfway, shape (n, 2)."""
    p0, mid, p2 = (np.asarray(p, float) for p in (p0, mid, p2))
    ctrl = 2 * mid - (p0 + p2) / 2
    t = np.linspace(0, 1, n)[:, None]
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * ctrl + t * t * p2


# -- behaviour -----------------------------------------------------------------


class Blinker:
    """Random blinks: intervals ``min + Exponential(mean - min)`` seconds, from an injected RNG.

    ``closure(now)`` is 0 with the eye open and 1 fully shut; time is passed in.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        mean_interval: float = 7.0,
        min_interval: float = 1.5,
        close_s: float = 0.07,
        shut_s: float = 0.08,
        open_s: float = 0.12,
    ):
        self.rng = rng
        self.mean_interval, self.min_interval = mean_interval, min_interval
        self.close_s, self.shut_s, self.open_s = close_s, shut_s, open_s
        self._next: float | None = None
        self.blinks = 0

    def _after(self, t: float) -> float:
        """When the next blink starts, drawn for one that may start from ``t`` on."""
        return t + self.min_interval + float(self.rng.exponential(self.mean_interval - self.min_interval))

    def closure(self, now: float) -> float:
        start = self._after(now) if self._next is None else self._next
        dt = now - start
        total = self.close_s + self.shut_s + self.open_s
        if dt >= total:
            self.blinks += 1
            start = self._after(start + total)
            dt = now - start
        self._next = start
        if dt < 0:
            return 0.0
        if dt < self.close_s:
            return dt / self.close_s
        if dt < self.close_s + self.shut_s:
            return 1.0
        return max(0.0, 1.0 - (dt - self.close_s - self.shut_s) / self.open_s)


class MouthLatch:
    """Open when lip separation exceeds ``open_at``, shut again only below ``close_at``."""

    def __init__(self, open_at: float = 0.15, close_at: float = 0.08):
        if not close_at < open_at:
            raise ValueError("close_at must be below open_at for hysteresis")
        self.open_at, self.close_at = open_at, close_at
        self.open = False

    def update(self, separation: float) -> bool:
        if self.open and separation < self.close_at:
            self.open = False
        elif not self.open and separation > self.open_at:
            self.open = True
        return self.open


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


# Depth above the head's dome per part (head.py), in dome heights: the nose stands out,
# so a turn moves it furthest; the ears and the hair behind sit back.
DEPTH = {"nose": 0.3, "nostril": 0.3, "hair_back": -0.1, "ear": -0.05}
# Parts that do not move with the head at all, and the part whose top follows it.
BODY = ("shoulders", "collar", "neck")


class CartoonFace:
    """A cartoon with its own conformation; ``parts(params, now)`` gives the layers to draw.

    Parameters
    ----------
    conformation : Conformation
    rng : numpy Generator, optional
        Drives the blinks (seed it for reproducible runs).
    """

    def __init__(self, conformation: Conformation = Conformation(), rng: np.random.Generator | None = None):
        self.conformation = c = conformation
        self.neutral = c.neutral()
        self.metrics = FaceMetrics.from_neutral(self.neutral)  # raises DegenerateFace
        self.maxima = self.metrics.maxima() * c.gain
        self.blinker = Blinker(rng if rng is not None else np.random.default_rng())
        self.mouth = MouthLatch()
        self.lip_separation = 0.0
        # On the panel the head is drawn at LAYOUT scale below a small margin, leaving room
        # under the chin for the neck and shoulders.
        self.chin_y = c.eye_y + c.head_height * 0.62
        top = self.chin_y - c.head_height * 1.1  # hair volume above the head
        self.layout_scale = k = min(
            1.0, 0.70 * c.size / (1.1 * c.head_height), 0.80 * c.size / (1.15 * c.head_width)
        )
        self.layout_offset = np.array([c.size / 2 * (1 - k), 0.04 * c.size - top * k])
        head_cy = self.chin_y - c.head_height / 2
        # Roll and scale pivot under the jaw, where the head sits on the neck.
        pivot = (c.size / 2, self.chin_y - 0.12 * c.head_height)
        self.head = HeadGeometry(
            (c.size / 2, head_cy), (c.head_width / 2, c.head_height / 2), pivot, self.metrics.face_width
        ).scaled(k, k)
        self._back, self._front = self._static_parts()
        self.head = HeadGeometry(
            tuple(np.add(self.head.centre, self.layout_offset)),
            self.head.radii,
            tuple(np.add(self.head.pivot, self.layout_offset)),
            self.head.face_width,
            self.head.depth,
        )

    def place(self, points) -> np.ndarray:
        """Conformation coordinates to panel coordinates (the layout, no head motion)."""
        return np.asarray(points, float) * self.layout_scale + self.layout_offset

    def positions(self, params) -> np.ndarray:
        """Marker positions on this cartoon for parameters (14, 2): its own retargeting."""
        return denormalise(params, self.neutral, self.maxima)

    def frame(self, params, now: float, pose: Pose | None = None) -> list[Part]:
        """Everything to draw on the panel, back to front: the body, then the head's parts
        placed by the layout and moved by the head pose (head.py)."""
        pose = pose if pose is not None else Pose()
        head = self.parts(params, now)
        # One pass over all the head's vertices (each part with its own depth).
        tris = np.concatenate([p.triangles for p in head])
        depth = np.concatenate([np.full(p.triangles.shape[:2], DEPTH.get(p.name, 0.0)) for p in head])
        moved = self.head.apply(self.place(tris), pose, depth)
        ends = np.cumsum([len(p.triangles) for p in head])[:-1]
        return self.body(pose) + [Part(p.name, p.colour, t) for p, t in zip(head, np.split(moved, ends))]

    def body(self, pose: Pose) -> list[Part]:
        """Shoulders (fixed) and the neck, whose top follows the head (panel coordinates)."""
        c = self.conformation
        size = float(c.size)
        cx = size / 2
        chin = self.place([[cx, self.chin_y]])[0]
        k = self.layout_scale
        jw = c.jaw_width / 2 * k
        neck_w = 0.36 * jw
        shoulder_y = chin[1] + 0.55 * (size - chin[1])
        parts = []
        sh = np.concatenate(
            [
                smooth_curve(
                    [
                        (cx - size * 0.62, size + 4),
                        (cx - size * 0.40, shoulder_y + 26),
                        (cx - neck_w * 1.9, shoulder_y),
                        (cx, shoulder_y - 6),
                        (cx + neck_w * 1.9, shoulder_y),
                        (cx + size * 0.40, shoulder_y + 26),
                        (cx + size * 0.62, size + 4),
                    ],
                    40,
                )
            ]
        )
        base = np.stack([sh[:, 0], np.full(len(sh), size + 4)], 1)
        parts.append(Part("shoulders", SHIRT, strip(sh, base)))
        # The neck: its top (hidden behind the jaw) moves with the head, its base stays.
        top_y = chin[1] - 0.30 * (chin[1] - self.place([[cx, c.mouth_y]])[0][1])
        top = np.array([[cx - neck_w, top_y], [cx + neck_w, top_y]])
        top = self.head.rigid(top, pose)
        bot = np.array([[cx - neck_w * 1.12, shoulder_y + 4], [cx + neck_w * 1.12, shoulder_y + 4]])
        n = 8
        t = np.linspace(0, 1, n)[:, None]
        left = top[0] + t * (bot[0] - top[0])
        right = top[1] + t * (bot[1] - top[1])
        # A slight inward curve at mid height.
        bend = np.sin(np.pi * t) * neck_w * 0.08
        left[:, 0] += bend[:, 0]
        right[:, 0] -= bend[:, 0]
        parts.append(Part("neck", NECK, strip(left, right)))
        collar = np.concatenate(
            [
                [[bot[0, 0] - neck_w * 0.25, shoulder_y + 2]],
                [[cx, shoulder_y + neck_w * 0.9]],
                [[bot[1, 0] + neck_w * 0.25, shoulder_y + 2]],
                [[cx, shoulder_y + neck_w * 0.55]],
            ]
        )
        parts.append(Part("collar", COLLAR, fan(collar)))
        return parts

    def _static_parts(self) -> tuple[list[Part], list[Part]]:
        """The parts no parameter moves, made once: behind the jaw (hair behind the head,
        ears, face) and in front of it (hair, nose)."""
        c = self.conformation
        cx = c.size / 2
        chin_y = self.chin_y
        hw, hh = c.head_width / 2, c.head_height / 2
        head_cy = chin_y - hh
        parts: list[Part] = []
        # Hair behind the head: volume above the crown and down the sides to the ears.
        hair_back = ellipse(cx, head_cy - 0.06 * hh, hw * 1.13, hh * 1.02, 48)
        hair_back[:, 1] = np.minimum(hair_back[:, 1], c.eye_y + 0.25 * (c.mouth_y - c.eye_y))
        parts.append(Part("hair_back", HAIR_SHADE, fan(hair_back)))
        # Ears, level with the eyes and the nose.
        ear_y = c.eye_y + 0.30 * (c.mouth_y - c.eye_y)
        ear_h = 0.42 * (c.mouth_y - c.eye_y)
        for sx in (-1, 1):
            parts.append(Part("ear", EAR, fan(ellipse(cx + sx * hw * 0.98, ear_y, hw * 0.13, ear_h / 2, 20))))

        # Face: the head above the jaw line.
        head = ellipse(cx, head_cy, hw, hh, 48)
        jaw_top = c.mouth_y - 30
        head[:, 1] = np.minimum(head[:, 1], jaw_top + 40)
        parts.append(Part("face", SKIN, fan(head)))

        back, parts = parts, []
        # Hair in front: volume over the crown to the temples, its lower edge a fringe
        # swept from a parting; the forehead stays clear for the brows to rise.
        fringe_y = c.eye_y - c.brow_gap - 52
        temple_y = c.eye_y - 0.9 * c.brow_gap
        m = 33
        a = np.linspace(np.pi + 0.20, -0.20, m)
        outer = np.stack([cx + hw * 1.07 * np.cos(a), head_cy - 0.02 * hh - hh * 1.06 * np.sin(a)], 1)
        outer[:, 1] = np.minimum(outer[:, 1], temple_y)
        inner = smooth_curve(
            [
                (cx - hw * 1.02, temple_y + 2),
                (cx - hw * 0.86, fringe_y + 8),
                (cx - hw * 0.45, fringe_y + 2),
                (cx - hw * 0.12, fringe_y - 16),
                (cx + hw * 0.30, fringe_y + 4),
                (cx + hw * 0.80, fringe_y + 2),
                (cx + hw * 1.02, temple_y + 2),
            ],
            m,
        )
        parts.append(Part("hair", HAIR, strip(outer, inner)))
        # A lighter sweep over the crown gives the hair its volume.
        sa = np.linspace(np.pi * 0.72, np.pi * 0.45, 12)
        shine = np.stack([cx + hw * 0.78 * np.cos(sa), head_cy - hh * 0.93 * np.sin(sa)], 1)
        width = (0.05 * hh * np.sin(np.linspace(0, np.pi, 12)))[:, None]
        parts.append(Part("hair_shine", HAIR_SHINE, strip(shine - (0, 1) * width, shine + (0, 1) * width)))

        # Nose: a rounded wedge with nostrils (no marker moves it).
        nose = smooth_curve(
            [
                (cx - 3, c.eye_y + 8),
                (cx - 10, c.eye_y + 50),
                (cx - 20, c.eye_y + 78),
                (cx - 8, c.eye_y + 88),
                (cx + 8, c.eye_y + 88),
                (cx + 20, c.eye_y + 78),
                (cx + 10, c.eye_y + 50),
                (cx + 3, c.eye_y + 8),
            ],
            28,
        )
        parts.append(Part("nose", NOSE, fan(nose)))
        for sx in (-1, 1):
            parts.append(Part("nostril", LIP_LINE, fan(ellipse(cx + sx * 8, c.eye_y + 82, 4, 2.5, 12))))

        return back, parts

    def parts(self, params, now: float) -> list[Part]:
        """The head's layers, back to front, for one display frame.

        The static layers (hair behind, ears, face; hair in front, nose) are made
        once; around them the jaw and chin follow the bottom lip, the cheeks rise
        with a smile, the mouth is a line or, once the lips part past the
        :class:`MouthLatch`'s threshold, an opening with teeth and tongue; the eyes
        open wider with raised brows, narrow with a smile and close with the
        :class:`Blinker`; the brows pass through their three markers.

        Parameters
        ----------
        params : array_like, shape (14, 2)
            Normalised marker parameters (h, v) in [-1, 1] as the protocol carries
            them; NaN rows (reference markers, missing ones) count as neutral.
        now : float
            Seconds on any monotonic clock (blinks are timed with it).

        Returns
        -------
        list of Part
            Each part's triangles (K, 3, 2) in conformation coordinates: the
            canvas of ``conformation.size`` px square, (x, y) with y down, before
            the head pose (:meth:`frame` applies it). Also updates
            :attr:`lip_separation` and the mouth latch.
        """
        """The head's layers in conformation coordinates, back to front."""
        c = self.conformation
        n = self.neutral
        p = self.positions(params)
        cx = c.size / 2
        t = c.lip_thickness / 2
        # Lip separation beyond neutral, in units of the bottom lip's vertical maximum.
        sep = ((p[13, 1] - p[12, 1]) - (n[13, 1] - n[12, 1])) / self.maxima[13, 1]
        self.lip_separation = float(sep)
        is_open = self.mouth.update(sep)
        drop = p[13] - n[13]  # the bottom lip pulls the chin and jaw
        drop[1] = max(drop[1], -0.5 * t)  # the chin barely rises above neutral
        chin_y = self.chin_y
        parts: list[Part] = list(self._back)
        jaw_top = c.mouth_y - 30

        # Jaw and chin: the lower face; vertices move with the bottom lip, more towards the chin.
        jw = c.jaw_width / 2
        ang = np.linspace(np.pi, 0, 25)
        jaw = np.stack([cx + jw * np.cos(ang), jaw_top + (chin_y - jaw_top) * np.sin(ang)], 1)
        k = np.sin(ang)[:, None] ** 2  # 0 at the jaw hinges, 1 at the chin
        jaw = jaw + k * drop
        jaw = np.concatenate([[[cx - jw, jaw_top - 40]], jaw, [[cx + jw, jaw_top - 40]]])
        parts.append(Part("jaw", SKIN, fan(jaw)))
        chin = ellipse(cx, chin_y - 22, c.jaw_width * 0.12, 9, 20) + drop
        parts.append(Part("chin", SKIN_SHADE, fan(chin)))
        # Cheeks: a soft blush that rises with a smile.
        for corner, sx in ((10, -1), (11, 1)):
            lift = min(0.0, p[corner, 1] - n[corner, 1]) * 0.5
            parts.append(
                Part(
                    "cheek",
                    CHEEK,
                    fan(
                        ellipse(
                            cx + sx * (c.mouth_width / 2 + 0.12 * c.head_width),
                            c.mouth_y - 38 + lift,
                            0.09 * c.head_width,
                            0.035 * c.head_height,
                            20,
                        )
                    ),
                )
            )

        parts += self._front

        # Mouth: corners, lips (each bead at its lip's centre), interior when open.
        L, R = p[10], p[11]
        top_outer = through(L, p[12] + (0, -t), R)
        bot_outer = through(L, p[13] + (0, t), R)
        if is_open:
            top_inner = through(L, p[12] + (0, t), R)
            bot_inner = through(L, p[13] + (0, -t), R)
            gap = bot_inner - top_inner
            # Keep the inner edges from crossing where the lips are still together.
            bot_inner = np.where(gap[:, 1:] < 0, top_inner, bot_inner)
            parts.append(Part("mouth", MOUTH_INTERIOR, strip(top_inner, bot_inner)))
            teeth_h = np.minimum(bot_inner[:, 1] - top_inner[:, 1], c.lip_thickness * 0.7)
            teeth_bot = top_inner + np.stack([np.zeros_like(teeth_h), teeth_h], 1)
            inset = slice(2, -2)
            # The tongue: the lower part of the opening, away from the corners.
            depth = bot_inner[:, 1] - top_inner[:, 1]
            tongue_top = bot_inner - np.stack([np.zeros_like(depth), 0.45 * depth], 1)
            tongue_top = np.maximum(tongue_top, teeth_bot)
            parts.append(Part("tongue", TONGUE, strip(tongue_top[3:-3], bot_inner[3:-3])))
            parts.append(Part("teeth", TEETH, strip(top_inner[inset], teeth_bot[inset])))
        else:
            meet = through(L, (p[12] + p[13]) / 2, R)
            top_inner = bot_inner = meet
            line = meet + (0, 1.5)
            parts.append(Part("mouth_line", LIP_LINE, strip(meet - (0, 1.5), line)))
        parts.append(Part("lip_top", LIP, strip(top_outer, top_inner)))
        parts.append(Part("lip_bottom", LIP, strip(bot_inner, bot_outer)))

        # Eyes: whites, pupils, then lids closing from the top with the blink.
        # Raised brows open the eyes wider, lowered ones narrow them; a smile
        # (mouth corner up) pushes the lower lid up.
        closure = self.blinker.closure(now)
        q = np.nan_to_num(np.asarray(params, float))
        for ex, brow, corner in (
            (cx - c.eye_spacing / 2, (2, 3, 4), 10),
            (cx + c.eye_spacing / 2, (5, 6, 7), 11),
        ):
            rx, ry0 = c.eye_width / 2, c.eye_height / 2
            raise_ = -float(q[list(brow), 1].mean())
            ry = ry0 * float(np.clip(1 + 0.3 * raise_, 0.6, 1.3))
            lower = c.eye_y + ry * (1 - 0.45 * float(np.clip(-q[corner, 1], 0, 1)))
            white = ellipse(ex, c.eye_y, rx, ry, 28)
            white[:, 1] = np.minimum(white[:, 1], lower)
            parts.append(Part("eye_white", EYE_WHITE, fan(white)))
            pupil = ellipse(ex, c.eye_y + 2, ry0 * 0.55, min(ry0, ry) * 0.55, 20)
            pupil[:, 1] = np.minimum(pupil[:, 1], lower)
            parts.append(Part("pupil", PUPIL, fan(pupil)))
            if closure > 0:
                lid = ellipse(ex, c.eye_y, rx + 1.5, ry + 1.5, 28)
                lid[:, 1] = np.minimum(lid[:, 1], c.eye_y - ry - 1.5 + closure * (2 * ry + 3))
                parts.append(Part("lid", SKIN_SHADE, fan(lid)))

        # Eyebrows: through the three brow markers, thickest over the middle and
        # tapering to the outer end.
        bt = c.brow_thickness
        for a, b, d in ((2, 3, 4), (7, 6, 5)):  # outer, middle, inner
            mid = through(p[a], p[b], p[d], 16)
            w = bt * (0.25 + 0.75 * np.sin(np.linspace(0.35, 2.2, 16)))[:, None]
            parts.append(
                Part(
                    "brow",
                    BROW,
                    strip(mid + np.hstack([0 * w, -0.55 * w]), mid + np.hstack([0 * w, 0.45 * w])),
                )
            )
        return parts


def preset(name: str) -> Conformation:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown cartoon shape {name!r}: choose from {', '.join(PRESETS)}") from None
