"""The synthetic performer: a rendered face wearing the 14 beads, with exact ground truth.

Tests, benchmarks and the daemon's default live source use it. A 3-D head
(:mod:`tracker_server.synthetic.face`) wearing shaded spherical beads is posed
by a seeded head-motion script, its expression beads slide over the skin as
:class:`tracker_server.synthetic.expressions.ExpressionScript` dictates, and the frame is
drawn (:mod:`tracker_server.synthetic.render`) with the scenario's lighting
drift, motion blur, occluding hand, distractor, sensor noise and JPEG loss.

Ground truth (see docs/synthetic.md):

- ``neutral``: image positions of the bead centres at frame 0 (frontal,
  unmoved, neutral expression); ``FaceMetrics.from_neutral(neutral)`` gives
  the maxima used for the parameters.
- ``params`` of frame i: the script's parameters ``P`` at ``t = i / fps``.
  Each expression bead is moved over the skin to the point whose bead centre,
  seen in the frame-0 pose, projects at ``neutral + P * maxima``; so a perfect
  tracker on a frontal unmoved head measures exactly ``P`` (to 1e-6 px).
- ``markers``: the perspective projection of each bead sphere's 3-D centre
  under the frame's head pose. The bead is drawn as the disk of radius
  ``f * r / Z`` around that point (the sphere's silhouette, whose centre
  differs from the projected centre by under 0.01 px at these distances).
- ``head_pose``: yaw, pitch, roll in degrees relative to frame 0 (see
  :func:`tracker_server.synthetic.face.rotation` for the signs); ``x, y`` the
  image shift in px of the face centre, the centroid of the four projected
  reference beads (what a 2-D tracker measures); ``scale`` the apparent size
  ratio, calibration depth / current depth of the reference beads' 3-D centroid.

Command line (for humans)::

    python -m tracker_server.synthetic SCENARIO OUT.avi [--frames N] [--seed S]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from protocol.frame import HeadPose
from protocol.layout import N_MARKERS, FaceMetrics
from tracker_server.synthetic import eyes as se
from tracker_server.synthetic import face as sf
from tracker_server.synthetic import render as sr
from tracker_server.synthetic.expressions import SEGMENTS, ExpressionScript


@dataclass(frozen=True)
class Scenario:
    """What a synthetic sequence contains. Pixel amounts are for ``size``; they scale with width.

    ``hsv_low``/``hsv_high`` are OpenCV HSV bounds (H 0..179) of the bead
    colour; ``hsv_low[0] > hsv_high[0]`` means the hue range wraps through 0
    (red): H >= hsv_low[0] or H <= hsv_high[0].
    """

    name: str
    description: str
    size: tuple[int, int] = (640, 480)
    n_frames: int | None = 300
    neutral_hold: float = 2.0  # s of neutral, frontal, unlit-drift start
    yaw: float = 5.0  # deg amplitudes
    pitch: float = 5.0
    roll: float = 5.0
    shift: tuple[float, float] = (12.0, 8.0)  # px amplitudes at `size`
    scale: float = 0.03  # apparent size amplitude (ratio - 1)
    light: float = 0.08  # brightness gain amplitude
    motion_hz: tuple[float, float] = (0.12, 0.3)
    noise: float = 2.0  # sensor noise sigma, grey levels
    blur: float = 0.0  # exposure as a fraction of the frame time (0: none)
    jpeg: int | None = None  # JPEG round-trip quality
    distractor: bool = False  # a bead-coloured ball on the wall
    hand: tuple[int, int] | None = None  # (first frame, frame count) of a hand passing over the face
    bead_hsv: tuple[int, int, int] = (62, 215, 235)
    hsv_low: tuple[int, int, int] = (50, 120, 70)
    hsv_high: tuple[int, int, int] = (74, 255, 255)
    expression_kinds: tuple[str, ...] = SEGMENTS
    expression_intensity: float = 1.0
    loop: float | None = None  # demo: seconds after which script and motion repeat
    brow_offset: float = 0.0  # mm the brows lie below the brow beads (0: centred under them)
    brow_tone: float = 1.0  # brow colour scale (below 1: darker hair)
    eyes: bool = True  # the eyes blink and look around (synthetic/eyes.py); False: open, ahead
    winks: bool = True  # some eye events are one eye's
    glasses: bool = False  # thin rims round the eyes
    glare: float = 0.0  # a reflection on each lens, 0..1
    # How far the reference beads' skin moves with expression, mm at full strength (0: rigid
    # reference beads). A broad smile's cheek raiser lifts the skin over the cheekbone by
    # about 3-6 mm (and pushes it a little out towards the camera); frontalis lifts the
    # forehead 13-31 mm above the brows by about half the brows' own rise, and the frown
    # (corrugator, procerus) draws it a little down.
    cheek_raise_mm: float = 0.0
    forehead_raise_mm: float = 0.0


# hard_brows is hard with the brows of brows: built from it so the two cannot drift apart.
_HARD = Scenario(
    "hard",
    "320x240, motion blur, strong noise, a bead-coloured ball on the wall, a hand "
    "passing over the face, JPEG",
    size=(320, 240),
    yaw=14.0,
    pitch=8.0,
    roll=8.0,
    shift=(22.0, 14.0),
    scale=0.08,
    light=0.2,
    motion_hz=(0.3, 0.6),
    noise=9.0,
    blur=1.0,
    jpeg=55,
    distractor=True,
    hand=(150, 12),
)


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("calm", "frontal face, +/-5 deg head motion, mild noise"),
        Scenario(
            "turns",
            "+/-25 deg yaw, +/-12 pitch and roll, +/-70 px shift, +/-15 % scale, +/-30 % lighting",
            yaw=25.0,
            pitch=12.0,
            roll=12.0,
            shift=(70.0, 45.0),
            scale=0.15,
            light=0.30,
            noise=3.0,
        ),
        _HARD,
        Scenario(
            "colour",
            "like calm with red beads; the hue range wraps through 0",
            bead_hsv=(176, 215, 230),
            hsv_low=(168, 140, 70),
            hsv_high=(8, 255, 255),
        ),
        # Held out: evaluated with seeds the tracker was not tuned on (scripts/eval_tracker.py);
        # beads on the brows' upper edge, over darker hair, as beads are stuck on real brows.
        Scenario(
            "brows",
            "like calm with the brow beads on the upper edge of darker brows",
            brow_offset=2.4,
            brow_tone=0.6,
        ),
        replace(
            _HARD,
            name="hard_brows",
            description="like hard with the brow beads on the upper edge of darker brows",
            brow_offset=2.4,
            brow_tone=0.6,
        ),
        # The eyes' own: blinks, winks and glances (every scenario's eyes move; these
        # are long enough for many blinks and are what scripts/eval_eyes.py scores).
        Scenario(
            "blinks",
            "like calm, 20 s: blinks, winks, glances aside and down, smiles",
            n_frames=600,
            yaw=8.0,
            pitch=6.0,
            roll=6.0,
        ),
        replace(_HARD, name="blinks_hard", description="like hard, 20 s, for the eyes", n_frames=600),
        Scenario(
            "glasses",
            "like blinks, wearing thin-rimmed glasses with reflections on the lenses",
            n_frames=600,
            yaw=8.0,
            pitch=6.0,
            roll=6.0,
            glasses=True,
            glare=0.7,
        ),
        # Real faces' reference beads are not rigid: a still head that smiles broadly and
        # raises its brows (what a bead-only head pose reads as a nod).
        Scenario(
            "smiles",
            "a still head (+/-1 deg) smiling broadly and raising its brows; cheekbones rise "
            "4.5 mm with a smile, the forehead 4 mm with raised brows",
            yaw=1.0,
            pitch=1.0,
            roll=1.0,
            shift=(4.0, 3.0),
            scale=0.01,
            expression_kinds=("smile", "brows", "smile_talk", "surprise", "neutral"),
            cheek_raise_mm=4.5,
            forehead_raise_mm=4.0,
        ),
        Scenario(
            "demo",
            "endless live source: moderate motion and expressions, looping",
            n_frames=None,
            yaw=12.0,
            pitch=8.0,
            roll=6.0,
            shift=(40.0, 25.0),
            scale=0.08,
            light=0.1,
            noise=2.5,
            loop=120.0,
        ),
    )
}


@dataclass(frozen=True)
class SyntheticFrame:
    """One rendered frame and its exact ground truth (fields as in docs/synthetic.md)."""

    index: int
    t_us: int
    image: np.ndarray  # (h, w, 3) uint8 BGR
    markers: np.ndarray  # (14, 2) projected bead centres (x, y) px
    visible: np.ndarray  # (14,) bool: whole bead inside the image and not under the hand
    params: np.ndarray  # (14, 2) ground-truth parameters, NaN reference rows
    head_pose: HeadPose  # relative to frame 0
    occluded: bool  # the hand overlaps the face
    radii: np.ndarray | None = None  # (14,) projected bead radii px
    eyes: tuple[se.EyeTruth, se.EyeTruth] | None = None  # the eyes' truth, right eye first


@dataclass(frozen=True)
class _Scene:
    t: float
    params: np.ndarray
    motion: tuple  # yaw, pitch, roll, dx, dy, scale
    light: float
    pose: sf.Pose
    skin_xy: np.ndarray
    markers: np.ndarray
    radii: np.ndarray
    facing: np.ndarray
    eyes: tuple[se.EyeState, se.EyeState]


def _ease(x):
    x = min(max(x, 0.0), 1.0)
    return 0.5 - 0.5 * math.cos(math.pi * x)


class SyntheticPerformer:
    """A deterministic synthetic performance; ``frame(i)`` is random access.

    Parameters
    ----------
    scenario : str or Scenario
        A key of :data:`SCENARIOS`, or a :class:`Scenario` (e.g. one made with
        ``dataclasses.replace(SCENARIOS["hard"], noise=0.0)`` for clean renders).
    seed : int
        Varies the expression script, head motion, lighting and noise.
    size : (int, int), optional
        Image ``(w, h)``; default the scenario's. Framing scales with width.
    fps : float
        Frame rate; frame i is at ``t = i / fps``.
    n_frames : int, optional
        Length; default the scenario's (None: endless, as for ``"demo"``).

    Raises
    ------
    ValueError
        Unknown scenario, bad size, fps or frame count (one-line message).
    """

    def __init__(self, scenario="calm", *, seed=0, size=None, fps=30.0, n_frames=None):
        if isinstance(scenario, Scenario):
            spec = scenario
        elif scenario in SCENARIOS:
            spec = SCENARIOS[scenario]
        else:
            raise ValueError(f"unknown synthetic scenario {scenario!r}; choose one of {', '.join(SCENARIOS)}")
        if size is None:
            size = spec.size
        try:
            w, h = (int(v) for v in size)
        except (TypeError, ValueError):
            raise ValueError(f"size must be (width, height) in pixels, got {size!r}") from None
        if w < 64 or h < 48:
            raise ValueError(f"size {w}x{h} is too small for a synthetic face; use at least 64x48")
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        if n_frames is None:
            n_frames = spec.n_frames
        elif int(n_frames) < 0:
            raise ValueError(f"n_frames must be >= 0 or None (endless), got {n_frames!r}")
        self.spec = spec
        self.scenario = spec.name
        self.seed = int(seed)
        self.size = (w, h)
        self.fps = float(fps)
        self.n_frames = None if n_frames is None else int(n_frames)
        self.hsv_low = tuple(int(v) for v in spec.hsv_low)
        self.hsv_high = tuple(int(v) for v in spec.hsv_high)
        self._px = w / spec.size[0]  # scenario pixel amounts -> this size
        self.model = sf.FaceModel(self.size)
        self.neutral = self.model.neutral.copy()
        self.neutral.setflags(write=False)
        self.metrics = FaceMetrics.from_neutral(self.neutral)
        self.maxima = self.metrics.maxima()
        if spec.loop:
            duration = spec.neutral_hold + spec.loop + 10.0
        else:
            duration = max(60.0, (self.n_frames or 0) / self.fps + 5.0)
        self.script = ExpressionScript(
            seed=self.seed,
            neutral_hold=spec.neutral_hold,
            duration=duration,
            kinds=spec.expression_kinds,
            intensity=spec.expression_intensity,
        )
        self._loop: float | None = None  # script seconds after the neutral hold that repeat
        if spec.loop:
            # Loop at a segment boundary (envelope zero there) so the repeat is seamless.
            starts = [s.start for s in self.script.segments if s.start >= spec.neutral_hold + spec.loop]
            self._loop = (starts[0] if starts else self.script.segments[-1].start) - spec.neutral_hold
        rng = np.random.default_rng([self.seed, 2])
        lo, hi = spec.motion_hz
        # Per degree of freedom: two sinusoids (frequencies, phases) mixed 3:1.
        self._waves = [
            (
                rng.uniform(lo, hi),
                rng.uniform(2 * lo, 2 * hi),
                rng.uniform(0, 2 * np.pi),
                rng.uniform(0, 2 * np.pi),
            )
            for _ in range(7)
        ]
        self.eye_script = se.EyeScript(
            seed=self.seed,
            neutral_hold=spec.neutral_hold,
            duration=duration if spec.eyes else 0.0,
            fps=self.fps,
            winks=spec.winks,
        )
        self._bead_bgr = sr._hsv_to_bgr(spec.bead_hsv)
        self._bank = sr.noise_bank(self.size, float(spec.noise), self.seed) if spec.noise > 0 else None

    # --- script -------------------------------------------------------------------------
    def _script_time(self, t):
        hold = self.spec.neutral_hold
        if self._loop and t > hold:
            return hold + (t - hold) % self._loop
        return t

    def _wave(self, k, tau):
        f1, f2, p1, p2 = self._waves[k]
        return 0.75 * math.sin(2 * math.pi * f1 * tau + p1) + 0.25 * math.sin(2 * math.pi * f2 * tau + p2)

    def _motion(self, t):
        s = self.spec
        tau = t - s.neutral_hold
        if tau <= 0:
            return (0.0, 0.0, 0.0, 0.0, 0.0, 1.0), 1.0
        # Motion and lighting drift fade in over 1 s (so the pose leaves frame 0's
        # smoothly) and then wander within +/- the scenario's amplitudes.
        env = _ease(tau / 1.0)
        v = [env * self._wave(k, tau) for k in range(7)]
        sx, sy = s.shift
        motion = (
            s.yaw * v[0],
            s.pitch * v[1],
            s.roll * v[2],
            sx * self._px * v[3],
            sy * self._px * v[4],
            1.0 + s.scale * v[5],
        )
        return motion, 1.0 + s.light * v[6]

    def _scene(self, t) -> _Scene:
        ts = self._script_time(t)
        params = self.script.params(ts)
        eyes = self.eye_script.state(ts, self.script.channels(ts)["smile"])
        motion, light = self._motion(t)
        m = self.model
        pose = m.pose(*motion)
        skin_xy = m.expression_skin_xy(params * self.maxima)
        if self.spec.cheek_raise_mm or self.spec.forehead_raise_mm:
            # the reference beads' skin moves with expression too (image up is -y)
            ch = self.script.channels(ts)
            skin_xy[[8, 9], 1] -= self.spec.cheek_raise_mm * ch["smile"]
            lift = self.spec.forehead_raise_mm
            skin_xy[0, 1] -= lift * (ch["brow_l"] - 0.3 * ch["frown"])
            skin_xy[1, 1] -= lift * (ch["brow_r"] - 0.3 * ch["frown"])
        centres = sf.bead_centres(skin_xy, m.radii)
        cam_pts = pose.to_camera(centres)
        markers = m.camera.project(cam_pts)
        radii = m.camera.f * m.radii / cam_pts[:, 2]
        normals = sf.surface_normal(sf.skin_points(skin_xy)) @ pose.R.T
        view = -cam_pts / np.linalg.norm(cam_pts, axis=1, keepdims=True)
        facing = np.sum(normals * view, axis=1) > 0.1
        return _Scene(t, params, motion, light, pose, skin_xy, markers, radii, facing, eyes)

    # --- hand and distractor -------------------------------------------------------------
    def _hand_cover(self, i, scene):
        if self.spec.hand is None:
            return None
        first, count = self.spec.hand
        k = i - first
        if not 0 <= k < count:
            return None
        m = self.model
        pxmm = m.camera.f / scene.pose.t[2]
        centre0 = m.camera.project(scene.pose.t)
        u = (k + 0.5) / count
        cx = centre0[0] + pxmm * (-135 + 270 * u)
        cy = centre0[1] + pxmm * (40 - 10 * math.sin(math.pi * u))
        return sr.hand_mask(self.size, (cx, cy), 88 * pxmm, angle_deg=-15 + 30 * u)

    def _distractor(self, t):
        w, h = self.size
        r = 1.15 * sf.REFERENCE_BEAD_RADIUS * self.model.camera.f / self.model.distance
        a = 2 * math.pi * t / 4.0
        return (0.12 * w + 0.02 * w * math.cos(a), 0.2 * h + 0.02 * w * math.sin(a)), r

    # --- frames --------------------------------------------------------------------------
    def _check_index(self, i):
        if (
            not isinstance(i, (int, np.integer))
            or i < 0
            or (self.n_frames is not None and i >= self.n_frames)
        ):
            raise IndexError(
                f"frame index {i!r} out of range for {self.n_frames} frames"
                if self.n_frames is not None
                else f"frame index {i!r} must be >= 0"
            )
        return int(i)

    def truth(self, i):
        """Ground truth of frame ``i`` without rendering: ``(markers, radii, params, head_pose)``."""
        i = self._check_index(i)
        sc = self._scene(i / self.fps)
        return sc.markers, sc.radii, sc.params, HeadPose(*sc.motion)

    def frame(self, i) -> SyntheticFrame:
        """Render frame ``i`` (deterministic in scenario, seed and i)."""
        i = self._check_index(i)
        spec = self.spec
        t = i / self.fps
        sc = self._scene(t)
        img = sr.background(self.size).copy()
        sr._draw_body(img, self.model, sc.pose)
        if spec.distractor:
            c, r = self._distractor(t)
            sr.draw_sphere(img, c, r, self._bead_bgr)
        dist, box = sr.render_head(img, self.model, sc.pose)
        sr.draw_features(img, self.model, sc.pose, sc.skin_xy, spec.brow_offset, spec.brow_tone)
        se.draw_eyes(img, self.model, sc.pose, sc.eyes, self._eye_shade(sc.pose))
        if spec.glasses:
            se.draw_glasses(img, self.model, sc.pose, spec.glare)
        visible = sr.draw_spheres(img, sc.markers, sc.radii, self._bead_bgr) & sc.facing
        occluded = False
        cover = self._hand_cover(i, sc)
        if cover is not None:
            for k in range(N_MARKERS):
                x, y, r = sc.markers[k, 0], sc.markers[k, 1], sc.radii[k]
                y0, y1 = max(int(y - r - 1), 0), min(int(y + r + 2), self.size[1])
                x0, x1 = max(int(x - r - 1), 0), min(int(x + r + 2), self.size[0])
                if y1 > y0 and x1 > x0:
                    yy, xx = np.mgrid[y0:y1, x0:x1]
                    disk = np.hypot(xx - x, yy - y) <= r + 0.5
                    if np.any(cover[y0:y1, x0:x1][disk] > 0.02):
                        visible[k] = False
            x0, y0, x1, y1 = box
            if dist.size:
                alpha = np.clip(dist + 0.5, 0.0, 1.0)
                occluded = bool(np.any(cover[y0:y1, x0:x1] * alpha > 0.1))
            sr.draw_hand(img, cover)
        if spec.blur > 0:
            dt = 0.5 / self.fps
            before = self._scene(t - dt).markers
            after = self._scene(t + dt).markers
            img = sr.motion_blur(img, np.mean(after - before, axis=0), spec.blur)
        rng = np.random.default_rng([self.seed, i, 1])
        img = sr.light_and_noise(img, sc.light, self._bank, rng)
        if spec.jpeg:
            img = sr.jpeg_round_trip(img, spec.jpeg)
        for a in (img, sc.markers, visible, sc.params, sc.radii):
            a.setflags(write=False)
        return SyntheticFrame(
            index=i,
            t_us=int(round(t * 1e6)),
            image=img,
            markers=sc.markers,
            visible=visible,
            params=sc.params,
            head_pose=HeadPose(*map(float, sc.motion)),
            occluded=occluded,
            radii=sc.radii,
            eyes=se.truth(self.model, sc.pose, sc.eyes),
        )

    def _eye_shade(self, pose) -> float:
        """The key light's Lambert shading at the eyes (as the skin there is shaded)."""
        n = sf.surface_normal(sf.skin_points(np.array([[0.0, -17.0]]))) @ pose.R.T
        return float(sr._shade(n)[0])

    def eye_truth(self, i) -> tuple[se.EyeTruth, se.EyeTruth]:
        """The eyes' truth of frame ``i`` without rendering."""
        i = self._check_index(i)
        sc = self._scene(i / self.fps)
        return se.truth(self.model, sc.pose, sc.eyes)

    def eyes_truth(self, n_frames: int | None = None) -> dict:
        """The eyes' truth of frames ``0..n_frames-1`` as the real-face set writes it (and
        synthetic.eye_score reads): ``{"frames": [{"frame", "face", "openness": {side: o},
        "iris": {side: [x, y] or None}, "gaze_deg": {side: [yaw, pitch]}}]}``."""
        n = self.n_frames if n_frames is None else n_frames
        if n is None:
            raise ValueError("the performer is endless; give n_frames")
        frames = []
        for i in range(int(n)):
            right, left = self.eye_truth(i)
            frames.append(
                {
                    "frame": i,
                    "face": True,
                    "openness": {"right": right.openness, "left": left.openness},
                    "iris": {"right": _xy(right.iris), "left": _xy(left.iris)},
                    "gaze_deg": {"right": list(right.gaze), "left": list(left.gaze)},
                }
            )
        return {"frames": frames}

    def __iter__(self):
        i = 0
        while self.n_frames is None or i < self.n_frames:
            yield self.frame(i)
            i += 1

    def __len__(self):
        if self.n_frames is None:
            raise TypeError("an endless synthetic performer has no length")
        return self.n_frames


def _xy(v):
    return None if v is None else [float(v[0]), float(v[1])]


def write_video(performer: SyntheticPerformer, path, codec="FFV1", n_frames=None) -> Path:
    """Write frames ``0..n_frames-1`` to a lossless AVI (FFV1, falling back to PNG-in-AVI).

    Raises
    ------
    ValueError
        Endless performer without ``n_frames``, or no lossless codec available.
    """
    path = Path(path)
    if n_frames is None:
        n_frames = performer.n_frames
    if n_frames is None:
        raise ValueError("the performer is endless; pass n_frames to write a video")
    if not path.parent.is_dir():
        raise ValueError(f"cannot write {path}: directory {path.parent} does not exist")
    w, h = performer.size
    tried = []
    # FFmpeg stores PNG-in-AVI under the tag MPNG; asking for it directly avoids its warning.
    for fourcc in dict.fromkeys([codec, "FFV1", "MPNG"]):
        fourcc = "MPNG" if fourcc.strip() == "PNG" else fourcc
        writer = cv2.VideoWriter(
            str(path), cv2.VideoWriter.fourcc(*fourcc[:4].ljust(4)), performer.fps, (w, h), True
        )
        if writer.isOpened():
            break
        tried.append(fourcc.strip())
        writer.release()
    else:
        raise ValueError(f"cannot open a lossless video writer for {path} (tried {', '.join(tried)})")
    try:
        for i in range(int(n_frames)):
            writer.write(np.ascontiguousarray(performer.frame(i).image))
    finally:
        writer.release()
    return path
