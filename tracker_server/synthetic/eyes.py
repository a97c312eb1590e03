"""The synthetic performer's eyes: blinks, winks and glances with exact truth, and their drawing.

Each eye is an almond opening between two lids over an eyeball that turns in the
head, in the head frame of :mod:`tracker_server.synthetic.face` (mm, x right, y
down, z into the head). The right eye is the performer's own, on the image left.

**Script** (:class:`EyeScript`, seeded, random access): after the neutral hold
(open eyes looking straight ahead, where calibration happens) the eyes fixate
targets for 0.5-2 s, up to 25 degrees aside and 15 up or 20 down, with
three-frame saccades between; both blink every 2-5 s (a fast close, one or two
shut frames, a slower open); every fourth eye event is a wink instead, each eye's
in turn (shut for 7-13 frames), the other eye staying open. The lids follow the eye as real ones do: the upper lid
drops as the eye looks down (a third of the opening at 40 degrees, as the
literature measures), and a smile pushes the lower lid up (a squint, never a
blink).

**Truth** (:class:`EyeTruth` per eye and frame): ``openness`` is the opening
between the lids over the open eye's, the same at every point across the eye
(so any eye-aspect ratio gives it); ``gaze`` the eyeball's (yaw, pitch) in the
head, degrees (yaw > 0 towards the image right, pitch > 0 down); ``iris`` the
iris centre's image position in the eye's frame as the real-face development set
defines it (origin midway between the projected corners, x along them to the image
right, y perpendicular and down, in half corner-to-corner distances), None while
shut (openness below 0.2).

Proportions are an adult's: the eyes 60 mm apart, the opening 32 mm corner to
corner and 10 mm high, the iris 11.7 mm across, the eyeball turning about a
centre 11.9 mm behind the iris (so the iris moves sin(angle) / 1.35 half widths,
as an adult's does).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from tracker_server.synthetic import face as sf

# Eye centres (head frame mm, the corner line's middle), right eye (image left) first.
EYE_CENTRES = ((-30.0, -17.0), (30.0, -17.0))
HALF_WIDTH = 16.0  # mm: corner to corner 32
UPPER, LOWER = 5.6, 4.4  # mm: the lids' distance from the corner line at the middle, open
EYEBALL_RADIUS = HALF_WIDTH / 1.35  # the iris's turning radius
IRIS_RADIUS, PUPIL_RADIUS = 5.85, 2.2
IRIS_ABOVE = 0.08  # the iris looking straight ahead, above the corner line (half widths)
SHUT = 0.2  # openness below which the iris counts as not seen
# The upper lid follows the eye (the levator keeps its margin near the iris's top): it
# moves this share of the iris's vertical travel, looking down (the opening narrows by a
# third at 40 degrees down, as measured on adults) and looking up.
DOWN_FOLLOW, UP_FOLLOW = 0.45, 0.8
SMILE_SQUINT = 0.35  # share of the opening a full smile's lower lid covers

SCLERA_BGR = (214, 220, 230)
IRIS_BGR = (80, 92, 104)  # grey-brown: like every surface but the beads, saturation under 75
PUPIL_BGR = (14, 14, 18)
LASH_BGR = (28, 30, 38)
RIM_BGR = (190, 190, 196)


@dataclass(frozen=True)
class EyeTruth:
    """One eye's truth in one frame (module docstring)."""

    openness: float
    gaze: tuple[float, float]
    iris: tuple[float, float] | None


@dataclass(frozen=True)
class EyeState:
    """What the script says of one eye: lid openings (shares of the open ones) and gaze."""

    upper: float  # the upper lid's height over the corner line, share of UPPER (below it: < 0)
    lower: float  # the lower lid's depth, share of LOWER
    yaw: float
    pitch: float

    @property
    def openness(self) -> float:
        """The opening over the open eye's looking ahead, at most 1 (an eye looking up,
        its lid raised with it, is as open as open)."""
        return min((self.upper * UPPER + self.lower * LOWER) / (UPPER + LOWER), 1.0)


def _ease(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return 0.5 - 0.5 * math.cos(math.pi * x)


class EyeScript:
    """The eyes' seeded script (module docstring); ``state(t, smile)`` is random access.

    Parameters
    ----------
    seed : int
    neutral_hold : float
        Seconds of open eyes looking straight ahead at the start.
    duration : float
        Seconds scripted; after that the eyes stay open and straight.
    fps : float
        The frame rate blinks are timed in (a blink lasts frames, not seconds).
    winks : bool
        Whether some eye events are winks.
    """

    def __init__(
        self,
        seed: int = 0,
        neutral_hold: float = 2.0,
        duration: float = 180.0,
        fps: float = 30.0,
        winks: bool = True,
    ):
        rng = np.random.default_rng([seed, 3])
        self.neutral_hold, self.duration, self.fps = neutral_hold, duration, fps
        # blinks and winks: (start s, closing frames, shut frames, opening frames, eyes mask)
        self.blinks: list[tuple[float, int, int, int, tuple[bool, bool]]] = []
        t = neutral_hold + float(rng.uniform(0.5, 2.0))
        n = 0
        while t < duration:
            # every fourth eye event a wink, of each eye in turn
            wink = winks and n % 4 == 2
            eyes = (True, True) if not wink else ((True, False) if n % 8 == 2 else (False, True))
            n += 1
            shut = int(rng.integers(1, 3)) + (int(rng.integers(6, 12)) if wink else 0)
            self.blinks.append((t, 2, shut, int(rng.integers(3, 5)), eyes))
            t += float(rng.uniform(2.0, 5.0))
        # fixations: (start s, yaw, pitch)
        self.fixations: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0)]
        t = neutral_hold + float(rng.uniform(0.2, 1.0))
        while t < duration:
            r = rng.random()
            if r < 0.15:
                yaw, pitch = float(rng.uniform(-10, 10)), float(rng.uniform(14, 20))  # a look down
            elif r < 0.3:
                yaw, pitch = 0.0, 0.0
            else:
                yaw, pitch = float(rng.uniform(-25, 25)), float(rng.uniform(-15, 12))
            self.fixations.append((t, yaw, pitch))
            t += float(rng.uniform(0.5, 2.0))
        self._blink_starts = np.array([b[0] for b in self.blinks] or [math.inf])
        self._fix_starts = np.array([f[0] for f in self.fixations])

    def gaze(self, t: float) -> tuple[float, float]:
        """(yaw, pitch) degrees at ``t`` s: the fixation's, eased over a three-frame saccade."""
        if t < self.neutral_hold or t >= self.duration:
            return 0.0, 0.0
        i = int(np.searchsorted(self._fix_starts, t, side="right")) - 1
        start, yaw, pitch = self.fixations[i]
        _, y0, p0 = self.fixations[i - 1] if i > 0 else (0.0, 0.0, 0.0)
        u = _ease((t - start) * self.fps / 3.0)
        return y0 + (yaw - y0) * u, p0 + (pitch - p0) * u

    def closure(self, t: float) -> tuple[float, float]:
        """How shut each eye's upper lid is at ``t`` s (0 open, 1 on the lower lid), right eye first."""
        if t < self.neutral_hold:
            return 0.0, 0.0
        i = int(np.searchsorted(self._blink_starts, t, side="right")) - 1
        if i < 0:
            return 0.0, 0.0
        start, close, shut, opening, eyes = self.blinks[i]
        f = (t - start) * self.fps  # frames into the blink
        if f < close:
            c = _ease(f / close)
        elif f < close + shut:
            c = 1.0
        elif f < close + shut + opening:
            c = 1.0 - _ease((f - close - shut) / opening)
        else:
            c = 0.0
        return (c if eyes[0] else 0.0), (c if eyes[1] else 0.0)

    def state(self, t: float, smile: float = 0.0) -> tuple[EyeState, EyeState]:
        """Both eyes at ``t`` s, the face smiling ``smile`` (0..1)."""
        yaw, pitch = self.gaze(t)
        travel = EYEBALL_RADIUS * math.sin(math.radians(pitch)) / UPPER  # the iris's, in UPPERs
        down = 1.0 - (DOWN_FOLLOW if pitch > 0 else UP_FOLLOW) * travel  # the lid follows it
        squint = 1.0 - SMILE_SQUINT * min(max(smile, 0.0), 1.0) * (UPPER + LOWER) / LOWER
        lower = max(squint, 0.0)
        out = []
        for c in self.closure(t):
            # the upper lid comes down onto the lower one (below the corner line)
            upper = down * (1.0 - c) - c * lower * LOWER / UPPER
            out.append(EyeState(upper, lower, yaw, pitch))
        return out[0], out[1]


def _skin3(xy):
    return sf.skin_points(np.asarray(xy, float))


def _lid_curves(k: int, st: EyeState, n: int = 15):
    """Head-frame (x, y) mm of the upper and lower lid margins, corner to corner, (n, 2) each."""
    cx, cy = EYE_CENTRES[k]
    s = np.linspace(-1.0, 1.0, n)
    shape = np.sqrt(np.maximum(1.0 - s * s, 0.0))
    x = cx + HALF_WIDTH * s
    up = np.stack([x, cy - UPPER * st.upper * shape**0.8], axis=1)
    if st.upper < 0:  # come down past the corner line: follow the lower lid's curve
        up[:, 1] = cy - UPPER * st.upper * shape
    lo = np.stack([x, cy + LOWER * st.lower * shape], axis=1)
    return up, lo


def _iris_centre(k: int, st: EyeState) -> np.ndarray:
    """Head-frame point (3,) mm of the iris centre on the turned eyeball."""
    cx, cy = EYE_CENTRES[k]
    top = _skin3([cx, cy - IRIS_ABOVE * HALF_WIDTH])
    ball = top + np.array([0.0, 0.0, EYEBALL_RADIUS])
    y, p = math.radians(st.yaw), math.radians(st.pitch)
    return ball + EYEBALL_RADIUS * np.array(
        [math.sin(y) * math.cos(p), math.sin(p), -math.cos(y) * math.cos(p)]
    )


def truth(model: sf.FaceModel, pose: sf.Pose, states) -> tuple[EyeTruth, EyeTruth]:
    """Both eyes' truth under ``pose`` for the script's ``states`` (right eye first)."""
    out = []
    for k, st in enumerate(states):
        cx, cy = EYE_CENTRES[k]
        corners = model.camera.project(pose.to_camera(_skin3([[cx - HALF_WIDTH, cy], [cx + HALF_WIDTH, cy]])))
        iris = model.camera.project(pose.to_camera(_iris_centre(k, st)[None]))[0]
        mid = corners.mean(axis=0)
        d = corners[1] - corners[0]
        half = 0.5 * float(np.hypot(*d))
        u = d / (2 * half)
        v = np.array([-u[1], u[0]])
        o = float(st.openness)
        at = None if o < SHUT else (float(np.dot(iris - mid, u) / half), float(np.dot(iris - mid, v) / half))
        out.append(EyeTruth(o, (float(st.yaw), float(st.pitch)), at))
    return out[0], out[1]


def draw_eyes(img, model: sf.FaceModel, pose: sf.Pose, states, shade: float = 1.0) -> None:
    """Draw both eyes in place: sclera and iris inside the opening between the lids, the lash
    line along the upper lid and a fainter line along the lower one. ``shade`` scales the
    eyes' colours (the light on the face)."""
    cam = model.camera
    h, w = img.shape[:2]
    for k, st in enumerate(states):
        up, lo = _lid_curves(k, st)
        ring = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        centre = _iris_centre(k, st)
        # the iris and pupil as circles on the eyeball, facing out of it
        y, p = math.radians(st.yaw), math.radians(st.pitch)
        normal = np.array([math.sin(y) * math.cos(p), math.sin(p), -math.cos(y) * math.cos(p)])
        a = np.cross(normal, [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(normal, a)
        iris = centre + IRIS_RADIUS * (np.cos(ring)[:, None] * a + np.sin(ring)[:, None] * b)
        pupil = centre + PUPIL_RADIUS * (np.cos(ring)[:, None] * a + np.sin(ring)[:, None] * b)
        pts = np.concatenate([_skin3(up), _skin3(lo), iris, pupil])
        px = cam.project(pose.to_camera(pts))
        nu = len(up)
        up_px, lo_px = px[:nu], px[nu : 2 * nu]
        iris_px, pupil_px = px[2 * nu : 2 * nu + 24], px[2 * nu + 24 :]
        x0 = int(max(0, np.floor(px[:, 0].min()) - 3))
        y0 = int(max(0, np.floor(px[:, 1].min()) - 3))
        x1 = int(min(w, np.ceil(px[:, 0].max()) + 4))
        y1 = int(min(h, np.ceil(px[:, 1].max()) + 4))
        if x1 <= x0 or y1 <= y0:
            continue
        off = np.array([x0, y0], float)

        def poly(q, off=off):
            return [np.round((q - off) * 16).astype(np.int32)]

        roi = img[y0:y1, x0:x1]
        opening = np.concatenate([up_px, lo_px[::-1]])
        mask = np.zeros(roi.shape[:2], np.uint8)
        cv2.fillPoly(mask, poly(opening), 255, cv2.LINE_AA, 4)
        layer = np.empty_like(roi)
        shade = min(shade, 1.1)
        layer[:] = tuple(min(255, int(c * shade)) for c in SCLERA_BGR)
        cv2.fillPoly(layer, poly(iris_px), tuple(min(255, int(c * shade)) for c in IRIS_BGR), cv2.LINE_AA, 4)
        cv2.fillPoly(layer, poly(pupil_px), PUPIL_BGR, cv2.LINE_AA, 4)
        m = (mask.astype(np.float32) / 255.0)[..., None]
        roi[:] = (roi * (1.0 - m) + layer * m + 0.5).astype(np.uint8)
        pxmm = cam.f / float(pose.to_camera(_skin3([EYE_CENTRES[k]]))[0, 2])
        lash = max(1, int(round(1.1 * pxmm)))
        cv2.polylines(roi, poly(up_px), False, LASH_BGR, lash, cv2.LINE_AA, 4)
        faint = tuple(int(0.5 * c + 0.5 * s) for c, s in zip(LASH_BGR, (130, 140, 170)))
        cv2.polylines(roi, poly(lo_px), False, faint, 1, cv2.LINE_AA, 4)


def draw_glasses(img, model: sf.FaceModel, pose: sf.Pose, glare: float = 0.0) -> None:
    """Thin metal rims round both eyes and a bridge, in place; ``glare`` (0..1) adds a
    bright reflection on each lens, part over the eye."""
    cam = model.camera
    ring = np.linspace(0, 2 * np.pi, 40)
    lenses = []
    for cx, cy in EYE_CENTRES:
        xy = np.stack([cx + 1.45 * HALF_WIDTH * np.cos(ring), cy + 0.5 + 13.0 * np.sin(ring)], axis=1)
        p = _skin3(xy)
        p[:, 2] -= 9.0  # the lenses stand in front of the face
        lenses.append(cam.project(pose.to_camera(p)))
    pxmm = cam.f / float(pose.t[2])
    thick = max(1, int(round(0.8 * pxmm)))
    for q in lenses:
        cv2.polylines(img, [np.round(q * 16).astype(np.int32)], True, RIM_BGR, thick, cv2.LINE_AA, 4)
    bridge = np.array([lenses[0][0], lenses[1][20]])
    cv2.polylines(img, [np.round(bridge * 16).astype(np.int32)], False, RIM_BGR, thick, cv2.LINE_AA, 4)
    if glare > 0:
        for q in lenses:
            c = q.mean(axis=0) + np.array([0.35, -0.45]) * (q.max(axis=0) - q.min(axis=0)) * 0.5
            r = 0.12 * float(q[:, 0].max() - q[:, 0].min())
            h, w = img.shape[:2]
            x0, y0 = int(max(0, c[0] - 2 * r)), int(max(0, c[1] - 2 * r))
            x1, y1 = int(min(w, c[0] + 2 * r + 1)), int(min(h, c[1] + 2 * r + 1))
            if x1 <= x0 or y1 <= y0:
                continue
            yy, xx = np.mgrid[y0:y1, x0:x1]
            a = glare * np.exp(-(((xx - c[0]) / r) ** 2 + ((yy - c[1]) / (0.6 * r)) ** 2))[..., None]
            roi = img[y0:y1, x0:x1].astype(np.float32)
            img[y0:y1, x0:x1] = np.clip(roi + (255.0 - roi) * a, 0, 255).astype(np.uint8)
