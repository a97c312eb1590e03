"""Many different synthetic performers: a population of faces for testing calibration.

Each face is drawn from :mod:`tracker_server.vision.anthropometry` (proportions from
the adult ranges, depth, a mildly expressive neutral, beads stuck on off their
sites, +/-20 degrees of yaw and pitch, +/-30 of roll) and rendered small: a
skin tone from pale to dark, eyebrows from fair to black, lips, eyes, hair, a
wall, sometimes a second face without beads and bead-coloured things in view
(never within 15 % of the face width of a bead: nearer than that a labeller
cannot tell them from the bead and must refuse, which is tested on its own).

Seeded and deterministic: face ``i`` of seed ``s`` is the same everywhere.

    faces = population(500, seed=1)
    for face in faces:
        image = face.render()           # (h, w, 3) uint8 BGR
        face.markers                    # (14, 2) true bead centres, px
"""

from __future__ import annotations

from dataclasses import dataclass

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
# Skin tones (BGR), pale to dark; lips are a redder, darker skin.
SKIN_TONES = ((172, 196, 235), (150, 180, 225), (118, 152, 205), (92, 124, 176), (62, 88, 134), (44, 62, 96))
SHIFT = 4  # cv2 drawing in 1/16 px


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
        Bead colour name (:data:`BEAD_COLOURS`).
    size : (int, int)
        Image ``(w, h)``.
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

    @property
    def hsv_low(self):
        return BEAD_COLOURS[self.colour][1]

    @property
    def hsv_high(self):
        return BEAD_COLOURS[self.colour][2]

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
        bead = _hsv_to_bgr(BEAD_COLOURS[self.colour][0])
        draw_spheres(img, self.markers, self.bead_radius, bead)
        if len(self.distractors):
            draw_spheres(img, self.distractors[:, :2], self.distractors[:, 2], bead)
        noise = rng.normal(0, 2.0, img.shape)
        return np.clip(img + noise, 0, 255).astype(np.uint8)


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
    hair = tuple(int(v) for v in rng.uniform(15, 70) * np.array([1.0, 1.05, 1.2]))
    outline = f.outline
    # neck and shirt below, hair behind the top of the head
    chin = outline[len(outline) // 4]
    shirt = tuple(int(v) for v in rng.uniform(40, 200, 3))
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
    cv2.circle(
        img, _pt(top + (m[[2, 7]].mean(0) - top) * 0.15), int(0.8 * W * 16), hair, -1, cv2.LINE_AA, SHIFT
    )
    cv2.fillPoly(img, [np.round(outline * 16).astype(np.int32)], skin, cv2.LINE_AA, SHIFT)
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
    cv2.fillPoly(img, [np.round(mouth * 16).astype(np.int32)], lip, cv2.LINE_AA, SHIFT)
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


def face(index: int, seed: int = 0, size=(320, 240), distractors: int | None = None) -> PopulationFace:
    """Face ``index`` of the population with ``seed`` (deterministic)."""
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
    skin_a = np.array(SKIN_TONES[int(rng.integers(len(SKIN_TONES)))], float)
    skin = tuple(int(v) for v in np.clip(skin_a * rng.uniform(0.9, 1.1), 0, 255))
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
    )


def population(n: int, seed: int = 0, size=(320, 240)):
    """The first ``n`` faces of the population with ``seed``."""
    return [face(i, seed, size) for i in range(n)]
