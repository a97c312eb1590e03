"""Many different synthetic performers: a population of faces for testing calibration.

Each face is drawn from :mod:`tracker_server.vision.anthropometry` (proportions from
the adult ranges, depth, a mildly expressive neutral, beads stuck on off their
sites, +/-20 degrees of yaw and pitch, +/-30 of roll) and rendered small: a
skin tone from pale to dark, eyebrows from fair to black, lips, eyes, hair, a
wall, sometimes a second face without beads and bead-coloured things in view
(never within 15 % of the face width of a bead: nearer than that a labeller
cannot tell them from the bead and must refuse, which is tested on its own).

With ``warm=True`` the same faces wear red or orange beads in a scene that makes
warm beads hard: lips natural, tinted or in lipstick (red, pink, coral, the
bead's own colour too), reaching around the lip beads; rosy cheeks; red, copper
or auburn hair, often curly, sometimes with a fringe; red or orange clothes,
sometimes dotted; dim, warm or side light, camera blur and noise
(:class:`Look`). ``face.with_colour("green")`` puts green beads on that same scene.

Seeded and deterministic: face ``i`` of seed ``s`` is the same everywhere.

    faces = population(500, seed=1)
    for face in faces:
        image = face.render()           # (h, w, 3) uint8 BGR
        face.markers                    # (14, 2) true bead centres, px
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from protocol.layout import N_MARKERS, REFERENCE
from tracker_server.synthetic.render import draw_spheres
from tracker_server.vision import anthropometry

# (bead HSV, hsv_low, hsv_high) of the colours the population wears.
BEAD_COLOURS = {
    "green": ((62, 215, 225), (50, 120, 70), (74, 255, 255)),
    "blue": ((112, 210, 225), (100, 120, 70), (124, 255, 255)),
}
# Warm beads: (hue range, S range, V range) of the stickers a performer may own (OpenCV
# HSV; red wraps through 0), and the bounds a performer would write for them.
WARM_BEADS = {
    "red": ((171, 184), (180, 240), (170, 240)),
    "orange": ((7, 16), (200, 250), (200, 250)),
}
WARM_BOUNDS = {"red": ((164, 120, 70), (8, 255, 255)), "orange": ((2, 120, 70), (26, 255, 255))}
# Skin tones (BGR), pale to dark; lips are a redder, darker skin.
SKIN_TONES = ((172, 196, 235), (150, 180, 225), (118, 152, 205), (92, 124, 176), (62, 88, 134), (44, 62, 96))
SHIFT = 4  # cv2 drawing in 1/16 px


@dataclass(frozen=True)
class Look:
    """What a warm-bead scene adds to a face (``face(..., warm=True)``).

    Attributes
    ----------
    lips : str
        ``"natural"`` (a darker, redder skin), ``"tinted"`` or ``"lipstick"``.
    lip_bgr : tuple
    lip_matches_beads : bool
        A lipstick of the beads' own colour (a little darker or duller).
    lip_reach : float
        How far the lips reach beyond the lip beads' centres, bead radii (the beads sit
        on the lips, not on their edge).
    blush : float
        Strength 0..1 of rosy cheeks around the cheekbone beads.
    hair_bgr : tuple
    red_hair : bool
        Red, copper, auburn or strawberry hair (and not brown to black).
    curls : bool
        Curly hair: bead-sized curls of the hair's colour, lighter and darker.
    fringe : float
        How far the hair comes down the forehead towards the forehead beads, 0..0.7.
    shirt_bgr : tuple
    red_shirt : bool
        Red or orange clothes.
    shirt_dots : tuple or None
        BGR of bead-sized dots on the shirt.
    gain : float
        Light level (below 1: a dim room).
    tint : tuple
        BGR factors of the light's colour (warm indoor light: more red, less blue).
    side : float
        Side light: the face's far side is this much darker (0..0.5).
    blur : float
        Camera blur, Gaussian sigma px.
    noise : float
        Sensor noise, SD in grey levels.
    """

    lips: str
    lip_bgr: tuple
    lip_matches_beads: bool
    lip_reach: float
    blush: float
    hair_bgr: tuple
    red_hair: bool
    curls: bool
    fringe: float
    shirt_bgr: tuple
    red_shirt: bool
    shirt_dots: tuple | None
    gain: float
    tint: tuple
    side: float
    blur: float
    noise: float


@dataclass(frozen=True)
class PopulationFace:
    """One face of the population and everything needed to draw it.

    Attributes
    ----------
    index : int
    markers : ndarray, shape (14, 2)
        True bead centres ``(x, y)`` px, layout order.
    bead_radius : ndarray, shape (14,)
        Drawn bead radii, px.
    distractors : ndarray, shape (k, 3)
        Bead-coloured balls ``(x, y, radius)`` px.
    pose : ndarray, shape (3,)
        Yaw, pitch, roll, degrees.
    expression : ndarray, shape (3,)
        Smile, mouth open, brow raise.
    colour : str
        Bead colour name (:data:`BEAD_COLOURS`, or ``"red"`` / ``"orange"``).
    size : (int, int)
        Image ``(w, h)``.
    tone : int
        Index of the skin tone in :data:`SKIN_TONES` (0 palest).
    bead_hsv : tuple or None
        The beads' own HSV when they are warm (each performer's stickers differ).
    look : Look or None
        The warm scene (lips, cheeks, hair, clothes, light); None: the plain scene.
    """

    index: int
    seed: int
    markers: np.ndarray
    bead_radius: np.ndarray
    distractors: np.ndarray
    pose: np.ndarray
    expression: np.ndarray
    colour: str
    size: tuple
    skin: tuple
    brow_darkness: float
    second_face: tuple | None
    face_width: float
    outline: np.ndarray
    tone: int = 0
    bead_hsv: tuple | None = None
    look: Look | None = None

    @property
    def hsv_low(self):
        return WARM_BOUNDS[self.colour][0] if self.colour in WARM_BOUNDS else BEAD_COLOURS[self.colour][1]

    @property
    def hsv_high(self):
        return WARM_BOUNDS[self.colour][1] if self.colour in WARM_BOUNDS else BEAD_COLOURS[self.colour][2]

    @property
    def warm(self) -> bool:
        return self.colour in WARM_BOUNDS

    def with_colour(self, colour: str) -> PopulationFace:
        """The same face and scene wearing beads of another colour (``"green"``, ``"blue"``)."""
        hsv = None if colour in BEAD_COLOURS else self.bead_hsv
        return replace(self, colour=colour, bead_hsv=hsv)

    def points(self, noise_px: float = 0.4) -> tuple[np.ndarray, np.ndarray]:
        """Candidate centres as a bead detector would report them: the beads (with centroid
        noise) and the distractors, shuffled. Returns ``(points (n, 2), truth (14,))`` where
        ``truth[k]`` is the row of marker k."""
        rng = np.random.default_rng([self.seed, self.index, 1])
        pts = np.vstack([self.markers + rng.normal(0, noise_px, (N_MARKERS, 2)), self.distractors[:, :2]])
        perm = rng.permutation(len(pts))
        return pts[perm], np.argsort(perm)[:N_MARKERS]

    def render(self) -> np.ndarray:
        """The face as a camera would see it, (h, w, 3) uint8 BGR."""
        rng = np.random.default_rng([self.seed, self.index, 2])
        w, h = self.size
        wall = np.array([rng.uniform(90, 170)] * 3) * (1 + rng.uniform(-0.08, 0.08, 3))
        img = np.empty((h, w, 3), np.uint8)
        img[:] = np.clip(wall, 0, 255).astype(np.uint8)
        if self.second_face is not None:
            x, y, s = self.second_face
            _plain_face(img, (x, y), s, SKIN_TONES[int(rng.integers(len(SKIN_TONES)))])
        _face(img, self, rng)
        bead = _hsv_to_bgr(self.bead_hsv if self.bead_hsv is not None else BEAD_COLOURS[self.colour][0])
        draw_spheres(img, self.markers, self.bead_radius, bead)
        if len(self.distractors):
            draw_spheres(img, self.distractors[:, :2], self.distractors[:, 2], bead)
        if self.look is None:
            noise = rng.normal(0, 2.0, img.shape)
            return np.clip(img + noise, 0, 255).astype(np.uint8)
        return _camera(img, self, np.random.default_rng([self.seed, self.index, 4]))


def _hsv_to_bgr(hsv):
    return cv2.cvtColor(np.array([[list(hsv)]], np.uint8), cv2.COLOR_HSV2BGR)[0, 0].astype(np.float32)


def _pt(p):
    return (int(round(p[0] * 16)), int(round(p[1] * 16)))


def _plain_face(img, centre, width, skin):
    """A face without beads (another person in view): skin oval, brows, eyes, mouth."""
    cx, cy = centre
    cv2.ellipse(img, _pt((cx, cy)), _pt((0.75 * width, 1.0 * width)), 0, 0, 360, skin, -1, cv2.LINE_AA, SHIFT)
    dark = tuple(int(c * 0.35) for c in skin)
    for sx in (-1, 1):
        cv2.line(
            img,
            _pt((cx + sx * 0.1 * width, cy - 0.35 * width)),
            _pt((cx + sx * 0.45 * width, cy - 0.38 * width)),
            dark,
            max(1, int(0.05 * width)),
            cv2.LINE_AA,
            SHIFT,
        )
        cv2.ellipse(
            img,
            _pt((cx + sx * 0.25 * width, cy - 0.2 * width)),
            _pt((0.09 * width, 0.04 * width)),
            0,
            0,
            360,
            dark,
            -1,
            cv2.LINE_AA,
            SHIFT,
        )
    cv2.ellipse(
        img,
        _pt((cx, cy + 0.45 * width)),
        _pt((0.22 * width, 0.05 * width)),
        0,
        0,
        360,
        tuple(int(c * 0.7) for c in skin),
        -1,
        cv2.LINE_AA,
        SHIFT,
    )


def _face(img, f: PopulationFace, rng):
    m = f.markers
    W = f.face_width
    skin = f.skin
    look = f.look
    hair = tuple(int(v) for v in rng.uniform(15, 70) * np.array([1.0, 1.05, 1.2]))
    outline = f.outline
    # neck and shirt below, hair behind the top of the head
    chin = outline[len(outline) // 4]
    shirt = tuple(int(v) for v in rng.uniform(40, 200, 3))
    if look is not None:
        hair, shirt = look.hair_bgr, look.shirt_bgr
    cv2.rectangle(
        img,
        (int(chin[0] - 1.2 * W), int(chin[1] + 0.25 * W)),
        (int(chin[0] + 1.2 * W), img.shape[0]),
        shirt,
        -1,
    )
    cv2.rectangle(
        img,
        (int(chin[0] - 0.35 * W), int(chin[1] - 0.3 * W)),
        (int(chin[0] + 0.35 * W), int(chin[1] + 0.3 * W)),
        tuple(int(c * 0.85) for c in skin),
        -1,
    )
    top = outline[3 * len(outline) // 4]
    crown = top + (m[[2, 7]].mean(0) - top) * 0.15
    cv2.circle(img, _pt(crown), int(0.8 * W * 16), hair, -1, cv2.LINE_AA, SHIFT)
    if look is not None and look.shirt_dots is not None:
        _dots(img, chin, W, f.bead_radius[2], look.shirt_dots, rng)
    cv2.fillPoly(img, [np.round(outline * 16).astype(np.int32)], skin, cv2.LINE_AA, SHIFT)
    if look is not None:
        _warm_skin(img, f, look, crown, rng)
    # eyebrows through the brow beads: fair to black
    brow = tuple(int(c * (1 - f.brow_darkness)) for c in skin)
    thick = max(1, int(round(rng.uniform(0.035, 0.07) * W)))
    for side in ((2, 3, 4), (5, 6, 7)):
        pts = m[list(side)] + [0, 0.01 * W]
        cv2.polylines(img, [np.round(pts * 16).astype(np.int32)], False, brow, thick, cv2.LINE_AA, SHIFT)
    # eyes between brows and cheekbones
    eye = (40, 40, 45)
    for a, b, c in ((2, 4, 8), (7, 5, 9)):
        e = 0.5 * (m[a] + m[b]) * 0.7 + 0.3 * m[c]
        cv2.ellipse(
            img,
            _pt(e),
            _pt((0.11 * W, 0.04 * W)),
            float(f.pose[2]),
            0,
            360,
            (235, 235, 235),
            -1,
            cv2.LINE_AA,
            SHIFT,
        )
        cv2.circle(img, _pt(e), int(0.035 * W * 16), eye, -1, cv2.LINE_AA, SHIFT)
    # lips: a darker, redder skin around the mouth beads; the mouth opening between them
    lip = (int(skin[0] * 0.72), int(skin[1] * 0.7), int(min(255, skin[2] * 0.95)))
    mouth = m[[10, 12, 11, 13]]
    if look is None:
        cv2.fillPoly(img, [np.round(mouth * 16).astype(np.int32)], lip, cv2.LINE_AA, SHIFT)
    else:
        _lips(img, f, look)
    gap = f.expression[1]
    if gap > 0.2:
        inner = np.array(
            [
                m[10] * 0.8 + m[11] * 0.2,
                m[12] * 0.6 + m[13] * 0.4,
                m[11] * 0.8 + m[10] * 0.2,
                m[13] * 0.6 + m[12] * 0.4,
            ]
        )
        cv2.fillPoly(img, [np.round(inner * 16).astype(np.int32)], (40, 35, 60), cv2.LINE_AA, SHIFT)


def _lips(img, f: PopulationFace, look: Look):
    """Lips that reach ``look.lip_reach`` bead radii beyond the lip beads (the beads sit on
    them) and end at the mouth corners' beads."""
    m = f.markers
    r = float(f.bead_radius[12])
    ml, mr, up, lo = m[10], m[11], m[12], m[13]
    across = mr - ml
    across = across / max(float(np.linalg.norm(across)), 1e-9)
    down = np.array([-across[1], across[0]])
    reach = look.lip_reach * r
    s = np.linspace(0.0, 1.0, 13)[:, None]
    # the upper lip's edge from corner to corner through the top lip bead raised by `reach`,
    # with a cupid's bow; the lower lip's through the bottom lip bead lowered by it
    top = (1 - s) * ml + s * mr + np.sin(np.pi * s) * ((up - 0.5 * (ml + mr)) - reach * down)
    bow = 0.25 * reach * np.exp(-(((s - 0.5) / 0.08) ** 2)) * down
    bottom = (1 - s) * ml + s * mr + np.sin(np.pi * s) * ((lo - 0.5 * (ml + mr)) + reach * down)
    poly = np.concatenate([top + bow, bottom[::-1]])
    cv2.fillPoly(img, [np.round(poly * 16).astype(np.int32)], look.lip_bgr, cv2.LINE_AA, SHIFT)
    # where the lips meet: a darker line between the corners
    seam = (1 - s) * ml + s * mr + np.sin(np.pi * s) * (0.5 * (up + lo) - 0.5 * (ml + mr))
    dark = tuple(int(c * 0.55) for c in look.lip_bgr)
    cv2.polylines(img, [np.round(seam * 16).astype(np.int32)], False, dark, 1, cv2.LINE_AA, SHIFT)


def _warm_skin(img, f: PopulationFace, look: Look, crown, rng):
    """Rosy cheeks, curls and a fringe on the face just drawn."""
    m = f.markers
    W = f.face_width
    h, w = img.shape[:2]
    if look.blush > 0:
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        a = np.zeros((h, w), np.float32)
        for k in (8, 9):
            c = m[k] + (m[[10, 11]][k - 8] - m[k]) * 0.25
            a += np.exp(-0.5 * (((xx - c[0]) ** 2 + (yy - c[1]) ** 2) / (0.11 * W) ** 2))
        rosy = np.array([f.skin[0] * 0.8, f.skin[1] * 0.72, min(255.0, f.skin[2] * 1.02)], np.float32)
        a = (look.blush * np.minimum(a, 1.0))[..., None]
        img[:] = np.clip(img * (1 - a) + rosy * a, 0, 255).astype(np.uint8)
    if look.fringe > 0:
        # hair down the forehead, stopping short of the forehead beads
        brow = m[[0, 1]].mean(0)
        top = f.outline[3 * len(f.outline) // 4]
        edge = top + (brow - top) * look.fringe
        ax = (0.75 * W, max(2.0, float(np.linalg.norm(edge - top))))
        ang = float(np.degrees(np.arctan2(*(m[7] - m[2])[::-1])))
        cv2.ellipse(img, _pt(top), _pt(ax), ang, 0, 180, look.hair_bgr, -1, cv2.LINE_AA, SHIFT)
    if look.curls:
        r0 = float(f.bead_radius[2])
        hair = np.array(look.hair_bgr, float)
        for _ in range(int(rng.integers(25, 60))):
            a = rng.uniform(np.pi * 0.9, np.pi * 2.1)
            d = rng.uniform(0.55, 0.95) * 0.8 * W
            c = crown + d * np.array([np.cos(a), np.sin(a)])
            if np.linalg.norm(m - c, axis=1).min() < 0.15 * W:
                continue  # curls near a bead are a test of their own
            col = tuple(float(v) for v in np.clip(hair * rng.uniform(0.6, 1.5), 0, 255))
            cv2.circle(img, _pt(c), int(rng.uniform(0.6, 1.6) * r0 * 16), col, -1, cv2.LINE_AA, SHIFT)


def _dots(img, chin, W, r0, colour, rng):
    """Bead-sized dots on the shirt below the chin."""
    h, w = img.shape[:2]
    for _ in range(int(rng.integers(8, 30))):
        c = (chin[0] + rng.uniform(-1.1, 1.1) * W, chin[1] + rng.uniform(0.35, 1.5) * W)
        if 0 <= c[0] < w and 0 <= c[1] < h:
            cv2.circle(img, _pt(c), int(rng.uniform(0.8, 1.5) * r0 * 16), colour, -1, cv2.LINE_AA, SHIFT)


def _camera(img, f: PopulationFace, rng) -> np.ndarray:
    """Light (level, colour, a side light across the face), camera blur and sensor noise."""
    look = f.look
    assert look is not None
    h, w = img.shape[:2]
    x = (np.arange(w, dtype=np.float32) - f.markers[:, 0].mean()) / max(f.face_width, 1.0)
    side = 1.0 - look.side * np.clip(0.5 + 0.5 * x, 0.0, 1.0)  # darker towards the image right
    light = look.gain * np.asarray(look.tint, np.float32)[None, None, :] * side[None, :, None]
    out = img.astype(np.float32) * light
    if look.blur > 0:
        out = cv2.GaussianBlur(out, (0, 0), look.blur)
    out += rng.normal(0, look.noise, out.shape).astype(np.float32)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def _hsv(rng, hue, sat, val):
    """An OpenCV HSV triple drawn uniformly from ranges (hue may pass 179: it wraps)."""
    return (int(rng.uniform(*hue)) % 180, int(rng.uniform(*sat)), int(rng.uniform(*val)))


def _warm_look(rng, skin, bead_hsv) -> Look:
    """Lips, cheeks, hair, clothes and light for a warm-bead scene (proportions in docs/synthetic.md)."""
    k = rng.uniform()
    matches = False
    if k < 0.5:
        lips, lip = "natural", (skin[0] * 0.72, skin[1] * 0.7, min(255, skin[2] * 0.95))
    elif k < 0.7:
        lips, lip = "tinted", tuple(_hsv_to_bgr(_hsv(rng, (168, 190), (90, 150), (120, 220))))
    else:
        lips = "lipstick"
        matches = rng.uniform() < 0.2
        if matches:  # the beads' own colour, a little darker or duller
            h, s, v = bead_hsv
            lip = tuple(_hsv_to_bgr((h, int(s * rng.uniform(0.8, 1.0)), int(v * rng.uniform(0.7, 1.0)))))
        else:  # red, wine, pink, coral
            lip = tuple(_hsv_to_bgr(_hsv(rng, (166, 190), (130, 235), (100, 220))))
    lip_bgr = tuple(float(c) for c in lip)
    red_hair = rng.uniform() < 0.3
    if red_hair:  # red, copper, auburn, strawberry hair
        hair = _hsv_to_bgr(_hsv(rng, (174, 194), (110, 230), (60, 190)))
        curls = rng.uniform() < 0.6
    else:
        hair = rng.uniform(15, 70) * np.array([1.0, 1.05, 1.2])
        curls = rng.uniform() < 0.25
    hair_bgr = tuple(float(c) for c in hair)
    fringe = float(rng.uniform(0.2, 0.7)) if rng.uniform() < 0.3 else 0.0
    red_shirt = rng.uniform() < 0.35
    if red_shirt:  # red or orange clothes
        shirt = _hsv_to_bgr(_hsv(rng, (170, 200), (150, 250), (90, 230)))
    else:
        shirt = rng.uniform(40, 200, 3)
    dots = tuple(float(c) for c in _hsv_to_bgr(_hsv(rng, (170, 200), (170, 250), (150, 240))))
    shirt_dots = dots if rng.uniform() < 0.15 else None
    dim = rng.uniform() < 0.25
    gain = float(rng.uniform(0.45, 0.7) if dim else rng.uniform(0.8, 1.1))
    warmth = float(rng.uniform(0.0, 0.25)) if rng.uniform() < 0.5 else 0.0
    tint = (1.0 - warmth, 1.0 - 0.3 * warmth, 1.0)
    side = float(rng.uniform(0.1, 0.45)) if rng.uniform() < 0.35 else 0.0
    return Look(
        lips,
        lip_bgr,
        bool(matches),
        float(rng.uniform(0.6, 2.0)),
        float(rng.uniform(0.3, 0.8)) if rng.uniform() < 0.35 else 0.0,
        hair_bgr,
        bool(red_hair),
        bool(curls),
        fringe,
        tuple(float(c) for c in shirt),
        bool(red_shirt),
        shirt_dots,
        gain,
        tint,
        side,
        float(rng.uniform(0.4, 1.0)),
        float(rng.uniform(1.5, 4.0)),
    )


def _outline(sites2d, W):
    """Face outline (k, 2) px around the beads: an oval through temples, cheeks and chin."""
    m = sites2d
    c = 0.5 * (m[[2, 7]].mean(0) + m[[10, 11]].mean(0))
    down = m[[10, 11, 12, 13]].mean(0) - m[[2, 7]].mean(0)
    down /= max(np.linalg.norm(down), 1e-9)
    right = np.array([-down[1], down[0]])
    hw = 0.5 * np.linalg.norm(m[9] - m[8]) + 0.22 * W
    hh = np.linalg.norm(m[[12, 13]].mean(0) - m[[0, 1]].mean(0)) * 0.5 + 0.38 * W
    t = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    return c + np.outer(np.cos(t) * hw, right) + np.outer(np.sin(t) * hh, down)


def face(
    index: int, seed: int = 0, size=(320, 240), distractors: int | None = None, warm: bool = False
) -> PopulationFace:
    """Face ``index`` of the population with ``seed`` (deterministic); ``warm``: the same
    face with red or orange beads in a warm scene (:class:`Look`)."""
    rng = np.random.default_rng([seed, index])
    faces = anthropometry.sample(rng, 1)
    w, h = size
    W = rng.uniform(0.18, 0.3) * w  # brow-outer width, px
    proj = anthropometry.project(faces)[0]
    centre = np.array([w / 2, h / 2]) + rng.uniform(-0.15, 0.15, 2) * [w, h] - [0, 0.25 * W]
    markers = proj * W + centre - proj.mean(0) * W
    radius = np.full(N_MARKERS, rng.uniform(0.025, 0.035) * W)
    radius[list(REFERENCE)] *= rng.uniform(1.0, 1.3)
    # beads are solid: never larger than fits between two neighbours
    gap = np.linalg.norm(markers[:, None] - markers[None], axis=2) + np.eye(N_MARKERS) * 1e9
    radius = np.minimum(radius, 0.42 * gap.min(axis=1))
    outline = _outline(markers, W)
    second = None
    if rng.uniform() < 0.25:
        sx = 0.12 * w if markers[:, 0].mean() > w / 2 else 0.88 * w
        second = (sx, rng.uniform(0.3, 0.6) * h, rng.uniform(0.5, 0.9) * W)
    nd = int(rng.integers(0, 4)) if distractors is None else distractors
    extra: list[tuple[float, float, float]] = []  # distractor beads (x, y, radius)
    tries = 0
    while len(extra) < nd and tries < 200:
        tries += 1
        q = rng.uniform([4, 4], [w - 4, h - 4])
        if np.linalg.norm(markers - q, axis=1).min() < 0.15 * W:
            continue
        if any(np.hypot(*(q - e[:2])) < 0.1 * W for e in extra):
            continue
        extra.append((q[0], q[1], rng.uniform(0.6, 1.6) * radius[2]))
    colour = "green" if rng.uniform() < 0.6 else "blue"
    tone = int(rng.integers(len(SKIN_TONES)))
    skin_a = np.array(SKIN_TONES[tone], float)
    skin = tuple(int(v) for v in np.clip(skin_a * rng.uniform(0.9, 1.1), 0, 255))
    bead_hsv, look = None, None
    if warm:
        # its own stream: the face, its pose and its plain scene stay those of face `index`
        wr = np.random.default_rng([seed, index, 3])
        colour = "red" if wr.uniform() < 0.5 else "orange"
        bead_hsv = _hsv(wr, *WARM_BEADS[colour])
        look = _warm_look(wr, skin, bead_hsv)
    return PopulationFace(
        index,
        seed,
        markers,
        radius,
        np.array(extra, float).reshape(-1, 3),
        faces.pose[0],
        faces.expression[0],
        colour,
        tuple(size),
        skin,
        float(rng.uniform(0.25, 0.8)),
        second,
        float(W),
        outline,
        tone,
        bead_hsv,
        look,
    )


def population(n: int, seed: int = 0, size=(320, 240), warm: bool = False):
    """The first ``n`` faces of the population with ``seed`` (``warm``: see :func:`face`)."""
    return [face(i, seed, size, warm=warm) for i in range(n)]
