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

from dataclasses import dataclass, replace

import numpy as np

from animation_client.faces.eyes import Blinker, EyeDriver, EyeLook
from animation_client.faces.head import HeadGeometry, Pose
from animation_client.faces.shapes import Part, ellipse, fan, mix, segments, smooth_curve, strip, through
from protocol.layout import FaceMetrics, denormalise

__all__ = ["PRESETS", "Blinker", "CartoonFace", "Conformation", "MouthLatch", "Part", "preset"]

# Shapes of the strokes made every frame, computed once: half a sine wave (a stroke
# thickest in its middle) over n points, and the brows' taper.
_ARCH = {n: np.sin(np.linspace(0, np.pi, n)) for n in (10, 14)}
_BROW_TAPER = (0.25 + 0.75 * np.sin(np.linspace(0.35, 2.2, 12)))[:, None]
_K30 = 1.0 / np.sin(np.radians(30))  # a gaze of 30 degrees reaches the iris's full travel


def _clamp(x, lo: float, hi: float) -> float:
    """``x`` limited to [lo, hi], as a float (np.clip's dispatch costs more on a scalar)."""
    return float(min(max(x, lo), hi))


# Colours (RGBA). Parts with a gradient go from ``colour`` on their outline to ``inner``.
SKIN = (240, 196, 150, 255)
SKIN_LIT = (250, 212, 170, 255)  # the middle of the face, where the light falls
SKIN_SHADE = (226, 178, 132, 255)
HAIR = (90, 52, 30, 255)
HAIR_SHADE = (66, 38, 22, 255)  # the hair behind the head
HAIR_SHINE = (124, 78, 46, 255)
EAR = (232, 184, 140, 255)
NECK = (206, 158, 118, 255)
NECK_LIT = (218, 168, 126, 255)
SHADOW = (120, 60, 40, 70)  # the jaw's shadow on the neck
SHIRT = (60, 96, 140, 255)
SHIRT_SHADE = (44, 72, 108, 255)
COLLAR = (238, 238, 232, 255)
TONGUE = (200, 84, 96, 255)
TONGUE_LIT = (226, 118, 126, 255)
CHEEK = (244, 150, 140, 0)
CHEEK_GLOW = (244, 150, 140, 150)
NOSE = (222, 170, 126, 255)
MOUTH_INTERIOR = (96, 18, 36, 255)
MOUTH_DEEP = (52, 8, 20, 255)  # the back of the mouth
TEETH = (252, 250, 236, 255)
TEETH_SHADE = (214, 206, 196, 255)  # teeth towards the gums and the corners
TOOTH_DARK = (160, 140, 126, 255)  # a tooth deep in the mouth's corner
GUM = (196, 92, 100, 255)
LIP = (204, 72, 84, 255)
LIP_LIT = (226, 104, 112, 255)
LIP_TOP = (180, 60, 74, 255)  # the top lip, turned away from the light
LIP_LINE = (140, 40, 52, 255)
LIP_SHINE = (255, 236, 236, 90)
EYE_WHITE = (250, 250, 250, 255)
EYE_SHADE = (212, 214, 222, 255)  # the eye's white under the lid
IRIS = (70, 112, 160, 255)
IRIS_DEEP = (42, 74, 118, 255)
PUPIL = (40, 70, 120, 255)
PUPIL_DARK = (22, 22, 30, 255)
GLINT = (255, 255, 255, 230)
LASH = (48, 28, 20, 255)
LID = SKIN_SHADE
BROW = (64, 36, 20, 255)
CHIN = (200, 140, 110, 80)
BACKGROUND = (200, 224, 236, 255)
BACKGROUND_TOP = (176, 206, 226, 255)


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


# -- behaviour -----------------------------------------------------------------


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


# Depth above the head's relief per part (head.py), in relief heights: the nose stands
# out, so a turn moves it furthest; the ears and the hair behind sit back.
DEPTH = {"nose": 0.3, "nostril": 0.3, "nose_shade": 0.3, "hair_back": -0.1, "ear": -0.05}
LID_POINTS = 12  # points along an eye's lid line
BODY_FOLLOWS = 0.8  # of the head's shift and scale the shoulders follow (the performer leans)
BODY_ROLL = 0.2  # of the head's roll the shoulders follow
NECK_TURNS = 0.35  # of the head's turn and tilt the neck's top follows (the jaw turns over it)


def _shift(poly: np.ndarray, d) -> np.ndarray:
    return poly + np.asarray(d, float)


class CartoonFace:
    """A cartoon with its own conformation; ``frame(params, now, pose, eyes)`` gives the layers.

    The geometry is a pure function of the parameters, the head pose, the eyes and
    the time (the blinks when no eyes are measured): every part is a polygon or a
    band of :mod:`~animation_client.faces.shapes` with its colours, in panel
    pixels, back to front. The layout (all sizes are the conformation's):

    * body: shoulders and collar, which follow ``BODY_FOLLOWS`` of the head's
      shift and scale (the performer leaning) and ``BODY_ROLL`` of its roll; the
      neck joins them to the head: its top, hidden under the jaw, moves with the
      head (``NECK_TURNS`` of its turn: the jaw turns over it), its base with the
      shoulders, and its sides leave both upright (cubic curves), so it bends but
      never shears into a slanted stick and the head never floats off it; the
      jaw's shadow on it.
    * head (moved by head.py's map): hair behind, ears, the face (one outline: the
      skull's ellipse over the jaw, whose curve follows the bottom lip), cheeks
      (a blush that rises with a smile), the chin's crease, hair in front, the
      nose, the mouth (a line when shut; open: the cavity, the tongue and the upper
      teeth, one by one, each shaded), the lips (the top
      one darker, the bottom one lit, with a shine), the eyes (whites shaded
      under the lid, irises that look where the gaze says, pupils with a glint,
      upper lids that close with the blink and carry the lash line, a lower
      lid's line), the brows.

    Parameters
    ----------
    conformation : Conformation
    rng : numpy Generator, optional
        Drives the blinks (seed it for reproducible runs).
    eyes : EyeDriver, optional
        The eyes, shared with the other faces of the same performer (they blink together).
    """

    def __init__(
        self,
        conformation: Conformation = Conformation(),
        rng: np.random.Generator | None = None,
        eyes: EyeDriver | None = None,
    ):
        self.conformation = c = conformation
        self.neutral = c.neutral()
        self.metrics = FaceMetrics.from_neutral(self.neutral)  # raises DegenerateFace
        self.maxima = self.metrics.maxima() * c.gain
        self.eyes = eyes if eyes is not None else EyeDriver(rng)
        self.blinker = self.eyes.blinker
        self.mouth = MouthLatch()
        self.lip_separation = 0.0
        self.looks = (EyeLook(), EyeLook())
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
        self._body = self._body_parts()
        # Shapes the eyes reuse every frame.
        u = np.linspace(0, 1, LID_POINTS)
        self._lash_thick = {
            s: ((0.8 + 2.4 * (u if s > 0 else 1 - u) ** 1.5)[:, None] * (0, 1)) for s in (-1, 1)
        }
        self._flick = {s: np.array([[0.0, -1.5], [s * 6.0, -4.5]]) for s in (-1, 1)}
        a = np.linspace(np.arccos(0.85), np.pi - np.arccos(0.85), 8)[::-1]
        self._low_lid = np.stack([np.cos(a), np.sin(a)], 1)

    def place(self, points) -> np.ndarray:
        """Conformation coordinates to panel coordinates (the layout, no head motion)."""
        return np.asarray(points, float) * self.layout_scale + self.layout_offset

    def positions(self, params) -> np.ndarray:
        """Marker positions on this cartoon for parameters (14, 2): its own retargeting."""
        return denormalise(params, self.neutral, self.maxima)

    def frame(self, params, now: float, pose: Pose | None = None, eyes=None) -> list[Part]:
        """Everything to draw on the panel, back to front: the body, then the head's parts
        placed by the layout and moved by the head pose (head.py).

        ``eyes`` are playback's eye rows (eyes.py; None: not measured, so the eyes blink
        by themselves)."""
        pose = pose if pose is not None else Pose()
        head = self.parts(params, now, eyes)
        # One pass over all the head's vertices (each part with its own depth).
        counts = [len(p.triangles) for p in head]
        tris = np.concatenate([p.triangles for p in head])
        depth = np.repeat([DEPTH.get(p.name, 0.0) for p in head], counts)[:, None]
        moved = self.head.apply(tris * self.layout_scale + self.layout_offset, pose, depth)
        out, i = self.body(pose), 0
        for p, k in zip(head, counts):
            out.append(p.moved(moved[i : i + k]))
            i += k
        return out

    # -- the body --------------------------------------------------------------------

    def _body_frame(self):
        """The shoulders' and the neck's rest geometry on the panel."""
        c = self.conformation
        size = float(c.size)
        cx = size / 2
        chin = self.place([[cx, self.chin_y]])[0]
        jw = c.jaw_width / 2 * self.layout_scale
        neck_w = 0.36 * jw
        shoulder_y = chin[1] + 0.55 * (size - chin[1])
        mouth = self.place([[cx, c.mouth_y]])[0]
        neck_top = chin[1] - 0.45 * (chin[1] - mouth[1])
        return cx, size, chin, neck_w, shoulder_y, neck_top

    def _body_parts(self) -> list[Part]:
        """Shoulders and collar at rest (moved as a whole by :meth:`body`)."""
        cx, size, chin, neck_w, shoulder_y, _ = self._body_frame()
        sh = smooth_curve(
            [
                (cx - size * 0.62, size + 4),
                (cx - size * 0.40, shoulder_y + 26),
                (cx - neck_w * 1.9, shoulder_y),
                (cx, shoulder_y - 6),
                (cx + neck_w * 1.9, shoulder_y),
                (cx + size * 0.40, shoulder_y + 26),
                (cx + size * 0.62, size + 4),
            ],
            20,
        )
        base = np.stack([sh[:, 0], np.full(len(sh), size + 40)], 1)
        parts = [Part.of_strip("shoulders", SHIRT, sh, base, SHIRT_SHADE)]
        bx = neck_w * 1.12
        collar = np.array(
            [
                [cx - bx - neck_w * 0.25, shoulder_y + 2],
                [cx - bx * 0.5, shoulder_y + neck_w * 0.35],
                [cx, shoulder_y + neck_w * 0.9],
                [cx + bx * 0.5, shoulder_y + neck_w * 0.35],
                [cx + bx + neck_w * 0.25, shoulder_y + 2],
                [cx, shoulder_y + neck_w * 0.55],
            ]
        )
        parts.append(Part.of_fan("collar", COLLAR, collar))
        return parts

    def body_map(self, points, pose: Pose) -> np.ndarray:
        """Panel points of the body moved as the performer's shoulders move with the head:
        ``BODY_FOLLOWS`` of its shift and scale, ``BODY_ROLL`` of its roll, about the
        bottom of the panel."""
        size = float(self.conformation.size)
        k = BODY_FOLLOWS
        a = np.radians(pose.roll * BODY_ROLL)
        sc = 1.0 + (pose.scale - 1.0) * k
        ca, sa = np.cos(a) * sc, np.sin(a) * sc
        pts = np.asarray(points, float)
        d = pts - (size / 2, size)
        out = np.empty_like(pts)
        fw = self.head.face_width
        out[..., 0] = size / 2 + ca * d[..., 0] - sa * d[..., 1] + k * pose.x * fw
        out[..., 1] = size + sa * d[..., 0] + ca * d[..., 1] + k * pose.y * fw
        return out

    def body(self, pose: Pose) -> list[Part]:
        """The shoulders and collar, and the neck joining them to the head (panel coordinates)."""
        cx, size, chin, neck_w, shoulder_y, neck_top = self._body_frame()
        moving = not pose.is_neutral()
        parts = []
        # The neck: its top (under the jaw) moves with the head's roll, scale and shift and a
        # third of its turn (the jaw turns over it); its base with the shoulders; cubic sides
        # leave both upright, so the neck bends, never shears.
        top = np.array([[cx - neck_w, neck_top], [cx + neck_w, neck_top]])
        base = np.array([[cx - neck_w * 1.12, shoulder_y + 6], [cx + neck_w * 1.12, shoulder_y + 6]])
        if moving:
            top = self.head.apply(
                top, replace(pose, yaw=pose.yaw * NECK_TURNS, pitch=pose.pitch * NECK_TURNS)
            )
            base = self.body_map(base, pose)
        n = 10
        t = np.linspace(0.0, 1.0, n)[:, None]
        sides = []
        for k in range(2):
            p0, p3 = top[k], base[k]
            h = (p3[1] - p0[1]) / 2.5
            p1, p2 = p0 + (0.0, h), p3 - (0.0, h)
            sides.append((1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t * t * p2 + t**3 * p3)
        left, right = sides
        mid = (left + right) / 2
        parts.append(Part.of_strip("neck", NECK, left, mid + (0.5, 0), NECK_LIT))
        parts.append(Part.of_strip("neck", NECK, right, mid - (0.5, 0), NECK_LIT))
        # The jaw's shadow on the neck: the head drawn over it leaves a band under the chin.
        shade = ellipse(
            cx,
            neck_top + 0.55 * (chin[1] - neck_top) + 10,
            neck_w * 1.25,
            0.5 * (chin[1] - neck_top) + 10,
            24,
        )
        shade = self.head.apply(shade, pose) if moving else shade
        parts.append(Part("jaw_shadow", SHADOW[:3] + (0,), fan(shade), "fan", SHADOW, aa=False))
        body = self._body
        if moving:
            body = [p.moved(self.body_map(p.triangles, pose)) for p in body]
        return body[:1] + parts + body[1:]

    # -- the head ----------------------------------------------------------------------

    def _static_parts(self) -> tuple[list[Part], list[Part]]:
        """The parts no parameter moves, made once: behind the face (hair behind the head,
        ears) and in front of it (hair, nose)."""
        c = self.conformation
        cx = c.size / 2
        chin_y = self.chin_y
        hw, hh = c.head_width / 2, c.head_height / 2
        head_cy = chin_y - hh
        parts: list[Part] = []
        # Hair behind the head: volume above the crown and down the sides to the ears.
        hair_back = ellipse(cx, head_cy - 0.06 * hh, hw * 1.13, hh * 1.02, 36)
        hair_back[:, 1] = np.minimum(hair_back[:, 1], c.eye_y + 0.25 * (c.mouth_y - c.eye_y))
        parts.append(Part.of_fan("hair_back", HAIR_SHADE, hair_back))
        # Ears, level with the eyes and the nose, with their hollow.
        ear_y = c.eye_y + 0.30 * (c.mouth_y - c.eye_y)
        ear_h = 0.42 * (c.mouth_y - c.eye_y)
        for sx in (-1, 1):
            ex = cx + sx * hw * 0.98
            parts.append(Part.of_fan("ear", EAR, ellipse(ex, ear_y, hw * 0.13, ear_h / 2, 14), SKIN_SHADE))
            parts.append(
                Part.of_fan(
                    "ear",
                    SKIN_SHADE[:3] + (0,),
                    ellipse(ex + sx * hw * 0.02, ear_y, hw * 0.06, ear_h * 0.3, 10),
                    (190, 130, 100, 170),
                )
            )

        back, parts = parts, []
        # Hair in front: volume over the crown to the temples, its lower edge a fringe
        # swept from a parting; the forehead stays clear for the brows to rise.
        fringe_y = c.eye_y - c.brow_gap - 52
        temple_y = c.eye_y - 0.9 * c.brow_gap
        m = 25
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
        parts.append(Part.of_strip("hair", HAIR, outer, inner, HAIR_SHINE))
        # A lighter sweep over the crown gives the hair its volume.
        sa = np.linspace(np.pi * 0.72, np.pi * 0.45, 12)
        shine = np.stack([cx + hw * 0.78 * np.cos(sa), head_cy - hh * 0.93 * np.sin(sa)], 1)
        width = (0.05 * hh * np.sin(np.linspace(0, np.pi, 12)))[:, None]
        parts.append(
            Part.of_strip(
                "hair_shine", HAIR_SHINE[:3] + (200,), shine - (0, 1) * width, shine + (0, 1) * width
            )
        )

        # Nose: a rounded wedge, lit on the left, with nostrils (no marker moves it).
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
            20,
        )
        parts.append(Part.of_fan("nose", NOSE[:3] + (0,), nose, NOSE))
        side = smooth_curve([(cx + 2, c.eye_y + 24), (cx + 10, c.eye_y + 60), (cx + 17, c.eye_y + 84)], 10)
        parts.append(
            Part(
                "nose_shade",
                SKIN_SHADE[:3] + (110,),
                strip(side, side + (9, 0)),
                "strip",
                SKIN_SHADE[:3] + (0,),
                aa=False,
            )
        )
        tip = ellipse(cx, c.eye_y + 80, 12, 8, 12)
        parts.append(Part.of_fan("nose", (240, 196, 160, 0), tip, (252, 218, 186, 160)))
        for sx in (-1, 1):
            parts.append(Part.of_fan("nostril", LIP_LINE, ellipse(cx + sx * 8, c.eye_y + 84, 4.5, 2.6, 8)))

        return back, parts

    def _face_outline(self, drop: np.ndarray) -> np.ndarray:
        """The face's outline (conformation coordinates): the skull's ellipse above the jaw
        hinges, then the jaw's curve around the chin, moved by the bottom lip (``drop``:
        the chin fully, the jaw corners less, the hinges not at all)."""
        c = self.conformation
        cx = c.size / 2
        hw, hh = c.head_width / 2, c.head_height / 2
        head_cy = self.chin_y - hh
        jaw_top = c.mouth_y - 30
        jw = c.jaw_width / 2
        # The hinges: where the skull's ellipse is at the height of the jaw's top.
        yh = min(jaw_top, head_cy + 0.95 * hh)
        th = np.arcsin(np.clip((yh - head_cy) / hh, -1, 1))
        skull_a = np.linspace(np.pi - th, 2 * np.pi + th, 30)  # left hinge, over the top, right hinge
        skull = np.stack([cx + hw * np.cos(skull_a), head_cy + hh * np.sin(skull_a)], 1)
        hinge_r, hinge_l = skull[-1], skull[0]
        corner = 0.62
        jaw_pts = np.array(
            [
                hinge_r,
                (cx + jw * 0.98, jaw_top + (self.chin_y - jaw_top) * 0.45),
                (cx + jw * corner, self.chin_y - 0.10 * (self.chin_y - jaw_top)),
                (cx, self.chin_y),
                (cx - jw * corner, self.chin_y - 0.10 * (self.chin_y - jaw_top)),
                (cx - jw * 0.98, jaw_top + (self.chin_y - jaw_top) * 0.45),
                hinge_l,
            ]
        )
        weight = np.array([0.0, 0.35, 0.8, 1.0, 0.8, 0.35, 0.0])[:, None]
        jaw = smooth_curve(jaw_pts + weight * drop, 20)
        return np.concatenate([skull[:-1], jaw[:-1]])

    def _mouth(self, p: np.ndarray, is_open: bool) -> list[Part]:
        """The mouth for marker positions ``p``: the lips, and the inside when open."""
        c = self.conformation
        t = c.lip_thickness / 2
        L, R = p[10], p[11]
        top_outer = through(L, p[12] + (0, -t), R, 14)
        bot_outer = through(L, p[13] + (0, t), R, 14)
        parts: list[Part] = []
        if is_open:
            top_inner = through(L, p[12] + (0, t), R, 14)
            bot_inner = through(L, p[13] + (0, -t), R, 14)
            # Keep the inner edges from crossing where the lips are still together.
            bot_inner = np.where((bot_inner - top_inner)[:, 1:] < 0, top_inner, bot_inner)
            opening = np.concatenate([top_inner, bot_inner[::-1][1:-1]])
            parts.append(Part.of_fan("mouth", MOUTH_INTERIOR, opening, MOUTH_DEEP))
            depth = bot_inner[:, 1] - top_inner[:, 1]
            # The tongue: a rounded mound in the lower part of the opening, clear of the corners.
            mid = (bot_inner[7] + top_inner[7]) / 2
            tw = 0.36 * np.hypot(*(R - L))
            th = 0.42 * depth.max()
            tongue = ellipse(mid[0], bot_inner[7, 1] - 0.2 * th, tw, th, 18)
            tongue[:, 1] = np.minimum(
                tongue[:, 1], np.interp(tongue[:, 0], bot_inner[:, 0], bot_inner[:, 1]) + 2
            )
            parts.append(Part.of_fan("tongue", TONGUE, tongue, TONGUE_LIT))
            # Upper teeth, one by one: their height fixed, the edge lit and the gum side
            # shaded, darker towards the corners (the mouth's shadow, the jaw turning away).
            teeth_h = np.minimum(depth * 0.7, c.lip_thickness * 0.75)
            inset = slice(2, -2)
            gum = top_inner[inset] - (0, 1.0)
            edge = top_inner[inset] + np.stack([np.zeros_like(teeth_h[inset]), teeth_h[inset]], 1)
            for a, b, u in segments(gum, edge, 6, 0.07):
                side = abs(2 * u - 1) ** 1.5
                parts.append(
                    Part.of_strip(
                        "teeth", mix(TEETH_SHADE, TOOTH_DARK, side), a, b, mix(TEETH, TEETH_SHADE, side)
                    )
                )
        else:
            meet = through(L, (p[12] + p[13]) / 2, R, 14)
            top_inner = bot_inner = meet
        parts.append(Part.of_strip("lip_top", LIP_TOP, top_outer, top_inner, LIP))
        parts.append(Part.of_strip("lip_bottom", LIP, bot_inner, bot_outer, LIP_LIT))
        if not is_open:  # where the lips meet: a line, thickest in the middle
            half = (0.5 + 1.1 * _ARCH[14])[:, None] * (0, 1)
            parts.append(Part.of_strip("mouth_line", LIP_LINE, meet - half, meet + half))
        # A soft shine on the bottom lip.
        m = (p[13] + (0, 0.3 * t)) * 0.8 + 0.2 * (L + R) / 2
        parts.append(
            Part(
                "lip_shine",
                LIP_SHINE[:3] + (0,),
                fan(ellipse(m[0], m[1], 0.16 * (R[0] - L[0]), 0.3 * t, 10)),
                "fan",
                LIP_SHINE,
                aa=False,
            )
        )
        return parts

    def _eye(self, ex: float, ey: float, look: EyeLook, raise_: float, squint: float) -> list[Part]:
        """One eye at (ex, ey) (conformation coordinates): white, iris, pupil, glint, lids."""
        c = self.conformation
        rx, ry0 = c.eye_width / 2, c.eye_height / 2
        ry = ry0 * _clamp(1 + 0.3 * raise_ - 0.25 * min(look.closure, 0.0), 0.6, 1.35)
        lower = ey + ry * (1 - 0.45 * squint)  # a smile pushes the lower lid up
        white = ellipse(ex, ey, rx, ry, 20)
        np.minimum(white[:, 1], lower, out=white[:, 1])
        parts = [Part.of_fan("eye_white", EYE_SHADE, white, EYE_WHITE)]
        # The iris looks where the gaze says, kept inside the white: the iris, pupil, its
        # dark middle and the glint, each pulled in to the white's outline where it leaves it.
        yaw, pitch = look.gaze
        k30 = _K30
        gx = _clamp(rx * 0.62 * np.sin(np.radians(yaw)) * k30, -0.55 * rx, 0.55 * rx)
        gy = _clamp(ry0 * 0.55 * np.sin(np.radians(pitch)) * k30, -0.5 * ry, 0.5 * ry)
        ri = 0.62 * ry0
        ix, iy = ex + gx, ey + 1 + gy
        rings = np.concatenate(
            [
                ellipse(ix, iy, ri, ri, 16),
                ellipse(ix, iy, ri * 0.5, ri * 0.5, 12),
                ellipse(ix - 0.32 * ri, iy - 0.36 * ri, 0.2 * ri, 0.2 * ri, 6),
            ]
        )
        d = (rings - (ex, ey)) / (rx, ry)
        r = np.hypot(d[:, 0], d[:, 1])
        rings = (ex, ey) + (rings - (ex, ey)) * np.minimum(1.0, 0.97 / np.maximum(r, 1e-9))[:, None]
        np.minimum(rings[:, 1], lower, out=rings[:, 1])
        iris, pupil, glint = rings[:16], rings[16:28], rings[28:]
        parts += [
            Part.of_fan("iris", IRIS_DEEP, iris, IRIS),
            Part.of_fan("pupil", PUPIL, pupil, PUPIL_DARK),
            Part.of_fan("glint", GLINT, glint),
        ]
        # The upper lid: down from above the eye to its line, which sags with the closure.
        closure = _clamp(look.closure, 0.0, 1.0)
        lid_y = (ey - ry) + closure * (lower - (ey - ry) + 1.5)
        line = through((ex - rx - 1.5, ey), (ex, lid_y), (ex + rx + 1.5, ey), LID_POINTS)
        if closure > 0.02:
            # The lid's top: the eye's outline a little above, over the line's span.
            u = np.clip((line[:, 0] - ex) / (rx + 2.5), -1.0, 1.0)
            top = ey - (ry + 3.0) * np.sqrt(1.0 - u * u)
            lid_top = np.stack([line[:, 0], np.minimum(top, line[:, 1])], 1)
            parts.append(Part.of_strip("lid", LID, lid_top, line, SKIN))
        # The lash line along the lid's edge, thickest at the outer corner, with a flick there.
        outer = 1 if ex > c.size / 2 else -1
        thick = self._lash_thick[outer]
        parts.append(Part.of_strip("lash", LASH, line - 0.6 * thick, line + 0.4 * thick))
        corner = line[-1] if outer > 0 else line[0]
        flick = corner + self._flick[outer]
        parts.append(Part.of_strip("lash", LASH, flick - (0, 1.0), flick + (0, 1.0)))
        # The lower lid's line, faint.
        low = self._low_lid * (rx, ry) + (ex, ey)
        np.minimum(low[:, 1], lower, out=low[:, 1])
        parts.append(Part.of_strip("lid_line", (150, 100, 80, 110), low, low + (0, 1.2)))
        return parts

    def parts(self, params, now: float, eyes=None) -> list[Part]:
        """The head's layers, back to front, for one display frame.

        The static layers (hair behind, ears; hair in front, nose) are made once;
        around them the face's outline and the chin follow the bottom lip, the
        cheeks rise with a smile, the mouth is a line or, once the lips part past
        the :class:`MouthLatch`'s threshold, an opening with the tongue and teeth;
        the eyes open wider with raised brows, narrow with a smile, look and close
        as ``eyes`` say (or blink by themselves); the brows pass through their
        three markers.

        Parameters
        ----------
        params : array_like, shape (14, 2)
            Normalised marker parameters (h, v) in [-1, 1] as the protocol carries
            them; NaN rows (reference markers, missing ones) count as neutral.
        now : float
            Seconds on any monotonic clock (blinks are timed with it).
        eyes : array_like, shape (3, 2), optional
            Playback's eye rows (:mod:`~animation_client.faces.eyes`); None or NaN:
            not measured.

        Returns
        -------
        list of Part
            Each part's triangles (K, 3, 2) in conformation coordinates: the
            canvas of ``conformation.size`` px square, (x, y) with y down, before
            the head pose (:meth:`frame` applies it). Also updates
            :attr:`lip_separation`, the mouth latch and :attr:`looks`.
        """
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
        parts: list[Part] = list(self._back)
        outline = self._face_outline(drop)
        lit = np.array([cx - 0.12 * c.head_width, c.eye_y + 0.3 * (c.mouth_y - c.eye_y)])
        # The face, lit a little left of the middle: its fan's centre is the light's spot.
        tris = fan(outline)
        tris[:, 0] = lit + 0.15 * drop
        parts.append(Part("face", SKIN_SHADE, tris, "fan", SKIN_LIT))
        # Cheeks: a soft blush that rises with a smile.
        for corner, sx in ((10, -1), (11, 1)):
            lift = min(0.0, p[corner, 1] - n[corner, 1]) * 0.5
            blush = ellipse(
                cx + sx * (c.mouth_width / 2 + 0.12 * c.head_width),
                c.mouth_y - 40 + lift,
                0.10 * c.head_width,
                0.045 * c.head_height,
                14,
            )
            parts.append(Part("cheek", CHEEK, fan(blush), "fan", CHEEK_GLOW, aa=False))
        # The chin: a soft crease under the bottom lip.
        crease = through((cx - 0.11 * c.jaw_width, 0), (cx, 4), (cx + 0.11 * c.jaw_width, 0), 10)
        crease = crease + (0, p[13, 1] + t + 0.35 * (self.chin_y - c.mouth_y)) + (drop[0], 0)
        w = (1.6 * _ARCH[10])[:, None] * (0, 1)
        parts.append(Part.of_strip("chin", CHIN, crease - w, crease + w))

        parts += self._front
        parts += self._mouth(p, is_open)

        # Eyes: raised brows open them wider, lowered ones narrow them; a smile (mouth
        # corner up) pushes the lower lid up.
        self.looks = self.eyes.update(eyes, now)
        q = np.nan_to_num(np.asarray(params, float))
        for k, (ex, brow, corner) in enumerate(
            ((cx - c.eye_spacing / 2, (2, 3, 4), 10), (cx + c.eye_spacing / 2, (5, 6, 7), 11))
        ):
            raise_ = -float(q[list(brow), 1].mean())
            squint = _clamp(-float(q[corner, 1]), 0.0, 1.0)
            parts += self._eye(ex, c.eye_y, self.looks[k], raise_, squint)

        # Eyebrows: through the three brow markers, thickest over the middle and
        # tapering to the outer end.
        bt = c.brow_thickness
        for a, b, d in ((2, 3, 4), (7, 6, 5)):  # outer, middle, inner
            mid = through(p[a], p[b], p[d], 12)
            w = bt * _BROW_TAPER
            parts.append(
                Part.of_strip(
                    "brow", BROW, mid + np.hstack([0 * w, -0.55 * w]), mid + np.hstack([0 * w, 0.45 * w])
                )
            )
        return parts


def preset(name: str) -> Conformation:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown cartoon shape {name!r}: choose from {', '.join(PRESETS)}") from None
