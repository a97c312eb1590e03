"""MPEG-4 Face Animation Parameters: the text FAP file format, FAPU and facecast <-> FAP conversion.

Sans-I/O: text in, text out; no files are opened here.

File format (as the Xface and Greta players read and write it)::

    # comment lines start with '#'
    2.1 NAME FPS N                   header: version, name, frame rate, frame count
    0 0 1 1 1 ... (68 entries)       mask: 1 where the FAP is present in this frame
    0 120 -35 ...                    frame number, then one value per masked FAP
    ...                              (mask line, values line) once per frame

FAPs are numbered 1..68; the mask's entry i is FAP i + 1. FAP 1 (viseme) and
FAP 2 (expression) are high-level: Xface writes 4 and 6 numbers for them,
Greta one each; the reader accepts both. Greta writes a 69th mask entry (an
unused slot); the reader accepts it. Values of low-level FAPs are in FAP units
(FAPU): lengths are fractions 1/1024 of a face distance, angles are 1e-5 rad.

FAPU from facecast face metrics (design.md; all pixels on the neutral frame):

    MW0    mouth width            = mouth_width (m10-m11), measured
    ES0    eye separation         = (face_width + brow_separation) / 2: the middle
                                    brow beads sit over the pupils, midway
                                    between the outer and the inner ones
    ENS0   eye-nose separation    = 0.55 * face_height  (estimate)
    MNS0   mouth-nose separation  = 0.25 * face_height  (estimate)
    IRISD0 iris diameter          = 0.185 * ES0         (estimate, unused here)

face_height runs from the outer brows to the mouth corners; the ratios are
adult anthropometric averages (pupil to nose base about 0.55 of it, nose base
to mouth line about 0.25, iris about 0.185 of the pupil distance). Each FAPU is
X0 / 1024; the angle unit AU is 1e-5 rad. Because maxima and FAPU both scale
with the metrics, the same relative movement gives the same FAP on any face.

The eyes (a frame's eyes block, protocol.frame.Eyes) are FAPs 19-26. The FAP
neutral face has its eyelids tangent to the iris, which is the performer's open
eye; a shut eye's top lid has come down one iris diameter onto the bottom one. So
``close_t_*_eyelid`` (19, 20: IRISD, down) is (1 - openness) x 1024, the whole
closure on the top lid (a blink is the top lid's; the bottom lids, 21 and 22, are
left at neutral and read back as part of the closure when a file gives them).
``yaw_*_eyeball`` (23, 24: AU, towards the performer's left) and
``pitch_*_eyeball`` (25, 26: AU, down) are the gaze in 1e-5 rad. An eye not
measured, or a gaze not seen (a shut eye), is left out of the frame's mask.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import shorten
from .frame import Eyes, EyeState, HeadPose
from .layout import N_MARKERS, STANDARD_NEUTRAL, FaceMetrics

N_FAPS = 68
FAP_NAMES: tuple[str, ...] = (
    "viseme",
    "expression",
    "open_jaw",
    "lower_t_midlip",
    "raise_b_midlip",
    "stretch_l_cornerlip",
    "stretch_r_cornerlip",
    "lower_t_lip_lm",
    "lower_t_lip_rm",
    "raise_b_lip_lm",
    "raise_b_lip_rm",
    "raise_l_cornerlip",
    "raise_r_cornerlip",
    "thrust_jaw",
    "shift_jaw",
    "push_b_lip",
    "push_t_lip",
    "depress_chin",
    "close_t_l_eyelid",
    "close_t_r_eyelid",
    "close_b_l_eyelid",
    "close_b_r_eyelid",
    "yaw_l_eyeball",
    "yaw_r_eyeball",
    "pitch_l_eyeball",
    "pitch_r_eyeball",
    "thrust_l_eyeball",
    "thrust_r_eyeball",
    "dilate_l_pupil",
    "dilate_r_pupil",
    "raise_l_i_eyebrow",
    "raise_r_i_eyebrow",
    "raise_l_m_eyebrow",
    "raise_r_m_eyebrow",
    "raise_l_o_eyebrow",
    "raise_r_o_eyebrow",
    "squeeze_l_eyebrow",
    "squeeze_r_eyebrow",
    "puff_l_cheek",
    "puff_r_cheek",
    "lift_l_cheek",
    "lift_r_cheek",
    "shift_tongue_tip",
    "raise_tongue_tip",
    "thrust_tongue_tip",
    "raise_tongue",
    "tongue_roll",
    "head_pitch",
    "head_yaw",
    "head_roll",
    "lower_t_midlip_o",
    "raise_b_midlip_o",
    "stretch_l_cornerlip_o",
    "stretch_r_cornerlip_o",
    "lower_t_lip_lm_o",
    "lower_t_lip_rm_o",
    "raise_b_lip_lm_o",
    "raise_b_lip_rm_o",
    "raise_l_cornerlip_o",
    "raise_r_cornerlip_o",
    "stretch_l_nose",
    "stretch_r_nose",
    "raise_nose",
    "bend_nose",
    "raise_l_ear",
    "raise_r_ear",
    "pull_l_ear",
    "pull_r_ear",
)
assert len(FAP_NAMES) == N_FAPS
FAP_NUMBER = {n: i + 1 for i, n in enumerate(FAP_NAMES)}


def _units():
    u = ["MNS"] * N_FAPS
    for n in (1, 2):
        u[n - 1] = "-"
    for n in (6, 7, 15, 43, 45, 53, 54):
        u[n - 1] = "MW"
    for n in (19, 20, 21, 22, 29, 30):
        u[n - 1] = "IRISD"
    for n in (23, 24, 25, 26, 47, 48, 49, 50):
        u[n - 1] = "AU"
    for n in (27, 28, 37, 38, 39, 40):
        u[n - 1] = "ES"
    for n in list(range(31, 37)) + [41, 42] + list(range(61, 69)):
        u[n - 1] = "ENS"
    return tuple(u)


FAP_UNITS: tuple[str, ...] = _units()  # unit of FAP number n is FAP_UNITS[n - 1]
AU = 1e-5  # radians

# Inner-lip FAP -> its outer-lip twin; readers fall back on the twin (Greta writes both).
OUTER_TWIN = {4: 51, 5: 52, 6: 53, 7: 54, 8: 55, 9: 56, 10: 57, 11: 58, 12: 59, 13: 60}

# FAPs facecast writes (the ones the beads observe).
WRITTEN_FAPS: tuple[int, ...] = (3, 4, 5, 6, 7, 12, 13, 15, 31, 32, 33, 34, 35, 36, 37, 38, 48, 49, 50)
# ... and those of the eyes, when a frame has them: top eyelids, eyeball yaw and pitch.
EYE_FAPS: tuple[int, ...] = (19, 20, 23, 24, 25, 26)


class FapFormatError(ValueError):
    """A FAP file that cannot be read; ``.line`` is the 1-based line number (0: whole file)."""

    def __init__(self, line: int, reason: str):
        self.line, self.reason = line, reason
        super().__init__(f"line {line}: {reason}" if line else reason)


@dataclass(frozen=True)
class Fapu:
    """The face distances FAP units are fractions of, in pixels (X0; the unit is X0 / 1024)."""

    irisd0: float
    es0: float
    ens0: float
    mns0: float
    mw0: float

    def unit(self, n: int) -> float:
        """Size of one unit of FAP number ``n``: pixels (or radians for angles)."""
        u = FAP_UNITS[n - 1]
        if u == "AU":
            return AU
        if u == "-":
            return 1.0
        return {"MNS": self.mns0, "MW": self.mw0, "ES": self.es0, "ENS": self.ens0, "IRISD": self.irisd0}[
            u
        ] / 1024.0


ENS_RATIO, MNS_RATIO, IRISD_RATIO = 0.55, 0.25, 0.185


def fapu_from_metrics(m: FaceMetrics) -> Fapu:
    """FAPU estimated from facecast face metrics (module docstring has the table)."""
    es0 = (m.face_width + m.brow_separation) / 2
    return Fapu(
        irisd0=IRISD_RATIO * es0,
        es0=es0,
        ens0=ENS_RATIO * m.face_height,
        mns0=MNS_RATIO * m.face_height,
        mw0=m.mouth_width,
    )


# ------------------------------------------------------------------- file format


@dataclass
class FapFrame:
    """One frame: its number and ``{FAP number: value}`` for the masked FAPs.

    High-level FAPs keep their raw numbers: ``values[1]`` / ``values[2]`` are
    tuples (viseme: 1 or 4 numbers, expression: 1 or 6 numbers).
    """

    number: int
    values: dict = field(default_factory=dict)


@dataclass
class FapFile:
    """An MPEG-4 FAP file: its header (version, name, frame rate) and its frames."""

    version: str = "2.1"
    name: str = "facecast"
    fps: float = 25.0
    frames: list[FapFrame] = field(default_factory=list)
    declared_frames: int | None = None  # the header's count, as read (may differ from len(frames))


def _fmt(x) -> str:
    if isinstance(x, tuple):
        return " ".join(_fmt(v) for v in x)
    if float(x).is_integer():
        return str(int(x))
    return f"{x:.6g}"


def format_fap(f: FapFile) -> str:
    """The FAP text of a file: header, then a mask line and a values line per frame."""
    name = "_".join(f.name.split()) or "facecast"
    fps = f"{f.fps:g}"
    lines = [f"{f.version} {name} {fps} {len(f.frames)}"]
    for fr in f.frames:
        mask = ["0"] * N_FAPS
        vals = [str(fr.number)]
        for n in sorted(fr.values):
            if not 1 <= n <= N_FAPS:
                raise ValueError(f"FAP number {n} outside 1..{N_FAPS}")
            mask[n - 1] = "1"
            vals.append(_fmt(fr.values[n]))
        lines.append(" ".join(mask))
        lines.append(" ".join(vals))
    return "\n".join(lines) + "\n"


MIN_FPS, MAX_FPS = 0.1, 1000.0  # frame rates a FAP file may declare


def _number(tok: str, line: int, what: str) -> float:
    try:
        x = float(tok)
    except ValueError:
        raise FapFormatError(line, f"{what} {shorten(tok, 40)} is not a number") from None
    if not math.isfinite(x):
        raise FapFormatError(line, f"{what} {shorten(tok, 40)} is not a finite number")
    return x


def parse_fap(text: str) -> FapFile:
    """Parse FAP text.

    Raises
    ------
    FapFormatError
        With the line number and what is wrong (bad header, a mask that is not
        68 zeros and ones, a values line whose count does not match its mask,
        a number that is not finite, a mask line with no values line).
    """
    if "\0" in text[:65536]:
        raise FapFormatError(
            0, "binary data: it is not MPEG-4 FAP text (docs/interop.md describes the format)"
        )
    rows = []
    for i, raw in enumerate(text.splitlines(), 1):
        s = raw.strip()
        if s and not s.startswith("#"):
            rows.append((i, s.split()))
    if not rows:
        raise FapFormatError(0, "empty FAP file: no header line (expected 'VERSION NAME FPS FRAMES')")
    ln, head = rows[0]
    if len(head) >= N_FAPS and all(t in ("0", "1") for t in head):
        raise FapFormatError(
            ln, "the file starts with a mask line: the header 'VERSION NAME FPS FRAMES' is missing"
        )
    if len(head) < 3:
        raise FapFormatError(ln, f"header {shorten(' '.join(head), 60)} needs 'VERSION NAME FPS FRAMES'")
    _number(head[0], ln, "header version")
    fps = _number(head[-2], ln, "header frame rate")
    if not MIN_FPS <= fps <= MAX_FPS:
        raise FapFormatError(
            ln,
            f"header frame rate {shorten(head[-2], 40)[1:-1]} must be in "
            f"[{MIN_FPS:g}, {MAX_FPS:g}] frames per second",
        )
    try:
        declared = int(head[-1])
    except ValueError:
        raise FapFormatError(ln, f"header frame count {shorten(head[-1], 40)} is not an integer") from None
    if declared < 0:
        raise FapFormatError(ln, f"header frame count {declared} is negative")
    out = FapFile(version=head[0], name=" ".join(head[1:-2]), fps=fps, declared_frames=declared)
    body = rows[1:]
    if len(body) % 2:
        raise FapFormatError(body[-1][0], "mask line without a values line after it (file truncated?)")
    for k in range(0, len(body), 2):
        (ml, mask), (vl, vals) = body[k], body[k + 1]
        out.frames.append(_parse_frame(ml, mask, vl, vals))
    return out


def _parse_frame(ml, mask, vl, vals) -> FapFrame:
    if len(mask) not in (N_FAPS, N_FAPS + 1):
        raise FapFormatError(ml, f"mask has {len(mask)} entries, expected {N_FAPS} zeros and ones")
    bad = [t for t in mask if t not in ("0", "1")]
    if bad:
        raise FapFormatError(ml, f"mask entry {shorten(bad[0], 20)} is not 0 or 1")
    on = [i + 1 for i, t in enumerate(mask) if t == "1"]  # FAP numbers (69: Greta's spare slot)
    try:
        number = int(vals[0])
    except ValueError:
        raise FapFormatError(
            vl, f"frame number {shorten(vals[0], 40)} is not an integer (is a mask line missing?)"
        ) from None
    nums = vals[1:]
    low = [n for n in on if n > 2]
    extra = len(nums) - len(low)
    high = [n for n in on if n <= 2]
    # High-level FAPs take 1 (Greta) or 4 / 6 (Xface, the standard's fields) numbers.
    widths = {(): (0,), (1,): (1, 4), (2,): (1, 6), (1, 2): (2, 10)}[tuple(high)]
    if extra not in widths:
        want = " or ".join(str(len(low) + w) for w in widths)
        raise FapFormatError(
            vl,
            f"mask selects {len(on)} FAPs, so the values line needs {want} "
            f"values after the frame number, found {len(nums)}",
        )
    fr = FapFrame(number)
    pos = 0
    for n in on:
        if n <= 2:
            w = 1 if extra in (1, 2) else (4 if n == 1 else 6)
            fr.values[n] = tuple(_number(t, vl, f"FAP {n} value") for t in nums[pos : pos + w])
            pos += w
        else:
            x = _number(nums[pos], vl, f"FAP {n} value")
            pos += 1
            if n <= N_FAPS:
                fr.values[n] = x
    return fr


# --------------------------------------------------------- facecast <-> FAP values


@dataclass(frozen=True)
class _Face:
    """Marker roles for one camera orientation (see interop.blendshapes.sides)."""

    r_corner: int
    l_corner: int
    r_brow: tuple[int, int, int]  # inner, middle, outer
    l_brow: tuple[int, int, int]
    out_l: float  # image-x sign of "outward" for the performer's left side


def _face(mirror: bool) -> _Face:
    if mirror:
        return _Face(11, 10, (5, 6, 7), (4, 3, 2), -1.0)
    return _Face(10, 11, (4, 3, 2), (5, 6, 7), +1.0)


def eyes_to_faps(eyes: Eyes | None, *, mirror: bool = False) -> dict[int, float]:
    """FAP values (integers) of a frame's eyes (module docstring): 19/20 top eyelids,
    23/24 eyeball yaw, 25/26 eyeball pitch, for the eyes and gazes measured."""
    out: dict[int, float] = {}
    if eyes is None:
        return out
    # FAP "l" is the performer's left eye: facecast's left (image right) unless mirrored
    left, right = (eyes.right, eyes.left) if mirror else (eyes.left, eyes.right)
    s = -1.0 if mirror else 1.0
    for eye, lid, yaw, pitch in ((left, 19, 23, 25), (right, 20, 24, 26)):
        if eye is None:
            continue
        out[lid] = float(round((1.0 - min(max(eye.openness, 0.0), 1.0)) * 1024))
        if eye.gaze is not None:
            out[yaw] = float(round(math.radians(s * eye.gaze[0]) / AU))
            out[pitch] = float(round(math.radians(eye.gaze[1]) / AU))
    return out


def faps_to_eyes(values: dict, *, mirror: bool = False) -> Eyes | None:
    """The eyes of one FAP frame (inverse of :func:`eyes_to_faps`); None when it has no
    eyelid FAP. Openness is 1 less both lids' closure, clamped to [0, 1]; gaze is
    clamped to what a frame packet carries."""
    from .frame import GAZE_MAX

    def num(n):
        v = values.get(n)
        return None if v is None or isinstance(v, tuple) else float(v)

    def eye(top, bottom, yaw, pitch):
        t, b = num(top), num(bottom)
        if t is None and b is None:
            return None
        openness = 1.0 - ((t or 0.0) + (b or 0.0)) / 1024.0
        gaze = None
        y, p = num(yaw), num(pitch)
        if y is not None or p is not None:
            s = -1.0 if mirror else 1.0

            def deg(a):
                return min(max(math.degrees((a or 0.0) * AU), -GAZE_MAX), GAZE_MAX)

            gaze = (s * deg(y), deg(p))
        return EyeState(min(max(openness, 0.0), 1.0), gaze)

    left, right = eye(19, 21, 23, 25), eye(20, 22, 24, 26)
    if left is None and right is None:
        return None
    return Eyes(left, right) if mirror else Eyes(right, left)


def frame_to_faps(
    params, head_pose: HeadPose | None, metrics: FaceMetrics, *, mirror: bool = False
) -> dict[int, float]:
    """FAP values (rounded to integers) of one facecast frame.

    Parameters
    ----------
    params : array_like, shape (14, 2)
        Normalised ``(h, v)`` per marker, NaN where missing.
    head_pose : HeadPose or None
        Degrees; facecast convention (yaw > 0 towards image right, pitch > 0
        chin down, roll > 0 clockwise in the image).
    metrics : FaceMetrics
        The calibration's metrics (maxima and FAPU both come from them).

    Returns
    -------
    dict
        ``{FAP number: value}`` for the FAPs whose markers are known.
    """
    p = np.asarray(params, float)
    if p.shape != (N_MARKERS, 2):
        raise ValueError(f"params must have shape (14, 2), got {p.shape}")
    d = p * metrics.maxima()  # displacements in pixels, image axes
    fu = fapu_from_metrics(metrics)
    fc = _face(mirror)
    out: dict[int, float] = {}

    def put(n, px):
        if px == px:
            out[n] = float(round(px / fu.unit(n)))

    dy13 = d[13, 1]
    if dy13 == dy13:
        put(3, max(dy13, 0.0))  # open_jaw: unidirectional, down
        put(5, max(-dy13, 0.0))  # raise_b_midlip: the bottom lip above neutral
        put(15, -fc.out_l * d[13, 0])  # shift_jaw: towards the performer's right
    put(4, d[12, 1])  # lower_t_midlip: down
    put(6, fc.out_l * d[fc.l_corner, 0])  # stretch_l_cornerlip: outward (to the left)
    put(7, -fc.out_l * d[fc.r_corner, 0])  # stretch_r_cornerlip: outward (to the right)
    put(12, -d[fc.l_corner, 1])  # raise_l_cornerlip: up
    put(13, -d[fc.r_corner, 1])
    for base, brow in ((31, fc.l_brow), (32, fc.r_brow)):  # raise_*_i/m/o_eyebrow: up
        for k, m in enumerate(brow):
            put(base + 2 * k, -d[m, 1])
    put(37, -fc.out_l * d[fc.l_brow[0], 0])  # squeeze_l_eyebrow: towards the nose
    put(38, fc.out_l * d[fc.r_brow[0], 0])
    if head_pose is not None:
        s = -1.0 if mirror else 1.0
        put(48, math.radians(head_pose.pitch))  # head_pitch: down
        put(49, math.radians(s * head_pose.yaw))  # head_yaw: the performer's left
        put(50, -math.radians(s * head_pose.roll))  # head_roll: the performer's right
    return out


def faps_to_frame(values: dict, metrics: FaceMetrics, *, mirror: bool = False):
    """Inverse of :func:`frame_to_faps`: facecast parameters and head pose of one FAP frame.

    Unmasked FAPs count as zero displacement when another FAP of the same
    marker is present; a marker none of whose FAPs is present is NaN. Inner-lip
    FAPs fall back on their outer-lip twins (51..60) when only those are given.

    Returns
    -------
    params : ndarray, shape (14, 2)
        Clamped to [-1, 1]; NaN for reference and unanimated markers.
    head_pose : HeadPose or None
        None when none of FAPs 48..50 is present.
    """
    fu = fapu_from_metrics(metrics)
    mx = metrics.maxima()
    fc = _face(mirror)

    def get(n):
        if n in values and not isinstance(values[n], tuple):
            return values[n] * fu.unit(n)
        t = OUTER_TWIN.get(n)
        if t is not None and t in values:
            return values[t] * fu.unit(n)
        return None

    disp = np.full((N_MARKERS, 2), np.nan)

    def marker(m, dx, dy):
        if dx is None and dy is None:
            return
        disp[m] = (dx or 0.0, dy or 0.0)

    jaw, raise_b, shift = get(3), get(5), get(15)
    dy13 = None if jaw is None and raise_b is None else (jaw or 0.0) - (raise_b or 0.0)
    marker(13, None if shift is None else -fc.out_l * shift, dy13)
    t = get(4)
    marker(12, None, t)
    sl, sr = get(6), get(7)
    marker(fc.l_corner, None if sl is None else fc.out_l * sl, _neg(get(12)))
    marker(fc.r_corner, None if sr is None else -fc.out_l * sr, _neg(get(13)))
    for base, brow, sq, sign in ((31, fc.l_brow, 37, -fc.out_l), (32, fc.r_brow, 38, fc.out_l)):
        for k, m in enumerate(brow):
            dx = None
            if k == 0:
                s = get(sq)
                dx = None if s is None else sign * s
            marker(m, dx, _neg(get(base + 2 * k)))
    with np.errstate(invalid="ignore"):
        params = np.clip(disp / mx, -1.0, 1.0)
    pose = None
    angles = [get(n) for n in (48, 49, 50)]
    if any(a is not None for a in angles):
        pitch, yaw, roll = (math.degrees(a or 0.0) for a in angles)
        s = -1.0 if mirror else 1.0
        pose = HeadPose(yaw=_clamp180(s * yaw), pitch=_clamp180(pitch), roll=_clamp180(-s * roll))
    return params, pose


def _neg(x):
    return None if x is None else -x


def _clamp180(a: float) -> float:
    return min(max(a, -180.0), 180.0)


# --------------------------------------------------------------- writers and readers


class FapWriter:
    """Collects frames and renders a FAP file; frames before a calibration have an empty mask.

    Use :func:`fap_writer_for`. ``add`` takes a :class:`protocol.FramePacket`
    (or None for a frame without parameters: dropped, searching, no calibration
    yet); each call is one frame at ``fps``.
    """

    def __init__(
        self, calibration=None, fps: float = 30.0, name: str = "facecast", *, mirror: bool = False, out=None
    ):
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.calibration = calibration
        self.mirror = mirror
        self.out = out
        self.file = FapFile(name=name, fps=float(fps))

    @property
    def count(self) -> int:
        """Frames added so far."""
        return len(self.file.frames)

    def add(self, packet, calibration=None) -> None:
        """Append one frame; ``calibration`` (when given) becomes the current one first."""
        if calibration is not None:
            self.calibration = calibration
        if packet is None or self.calibration is None:
            self.add_missing()
            return
        self.add_params(packet.params_array(), packet.head_pose, packet.eyes)

    def add_params(self, params, head_pose=None, eyes: Eyes | None = None) -> None:
        """Append a frame of (14, 2) parameters, an optional head pose and optional eyes as
        FAP values; ValueError before the first calibration (FAP units need the face metrics)."""
        if self.calibration is None:
            raise ValueError("no calibration yet: FAP values need the face metrics")
        vals = frame_to_faps(params, head_pose, self.calibration.metrics, mirror=self.mirror)
        vals.update(eyes_to_faps(eyes, mirror=self.mirror))
        self.file.frames.append(FapFrame(self.count, vals))

    def add_missing(self) -> None:
        """Append a frame with no values (a dropped or unknown frame keeps the timeline)."""
        self.file.frames.append(FapFrame(self.count, {}))

    def text(self) -> str:
        """The FAP file as text so far."""
        return format_fap(self.file)

    def close(self) -> str:
        """Render the file; write it to ``out`` (a text file object) when one was given."""
        t = self.text()
        if self.out is not None:
            self.out.write(t)
        return t


def fap_writer_for(calibration, fps: float, name: str, out=None, *, mirror: bool = False) -> FapWriter:
    """A :class:`FapWriter` for ``tracker-server track VIDEO --fap OUT.fap`` (``out``: a text file)."""
    return FapWriter(calibration, fps, name, mirror=mirror, out=out)


# FAP files with no facecast calibration are played with the standard face's metrics.
STANDARD_METRICS = FaceMetrics.from_neutral(STANDARD_NEUTRAL)


def fap_to_frames(text: str, calibration=None, *, mirror: bool = False):
    """Parse FAP text into ``[(params (14, 2), HeadPose or None), ...]`` for a client to play.

    ``calibration`` (a CalibrationPacket, or FaceMetrics; default
    :data:`STANDARD_METRICS`) supplies the metrics FAP units are turned back
    into parameters with; the file's frame rate is ``parse_fap(text).fps``.
    """
    if calibration is None:
        calibration = STANDARD_METRICS
    metrics = getattr(calibration, "metrics", calibration)
    return [faps_to_frame(fr.values, metrics, mirror=mirror) for fr in parse_fap(text).frames]


def fap_to_stream(
    text: str, calibration=None, *, mirror: bool = False, session_id: bytes = b"fapfile0", t0_us: int = 0
) -> bytes:
    """A facecast stream file (protocol.stream) playing FAP text: a calibration, then frames.

    So anything that plays streams (``animation-client --stream``, the VMC
    replay) plays FAP files, eyes included. Frames are stamped at the file's frame
    rate; frames with no FAP at all are left out (a gap, as a lost frame would be).
    ``calibration`` defaults to one of :data:`STANDARD_NEUTRAL` in 640x480.
    """
    import io

    from .calibration import CalibrationPacket
    from .frame import FramePacket
    from .packets import encode
    from .stream import StreamWriter

    f = parse_fap(text)
    if calibration is None:
        calibration = CalibrationPacket.from_neutral(
            session_id,
            0,
            (640, 480),
            STANDARD_NEUTRAL,
            tracker="fap-file",
            tracker_version="1",
            time_base_us=t0_us,
        )
    buf = io.BytesIO()
    w = StreamWriter(buf, flush_each=False)
    w.write(encode(calibration), t0_us)
    for i, fr in enumerate(f.frames):
        params, pose = faps_to_frame(fr.values, calibration.metrics, mirror=mirror)
        eyes = faps_to_eyes(fr.values, mirror=mirror)
        if np.isnan(params).all() and pose is None and eyes is None:
            continue
        t = t0_us + round(i * 1e6 / f.fps)
        pkt = FramePacket.from_params(i, t, calibration.epoch, params, head_pose=pose, eyes=eyes)
        w.write(encode(pkt), t)
    return buf.getvalue()


def stream_to_fap(
    binary_file,
    text_out,
    name: str = "facecast",
    fps: float | None = None,
    *,
    mirror: bool = False,
    on_truncated=None,
) -> FapWriter:
    """Convert a facecast stream file (protocol.stream) to a FAP file written to ``text_out``.

    Frames are placed on the FAP time grid by their record times: slot
    ``round((t - t_first) * fps)``; empty slots (loss, dropped frames) get an
    empty mask, frames landing on a filled slot are skipped. ``fps`` defaults to
    the stream's median frame interval. Raises ``protocol.ProtocolError``
    for a damaged stream, after which nothing is written; a truncated tail
    (``StreamTruncated``) is passed to ``on_truncated`` when given, and the
    complete records before it are converted.
    """
    from .calibration import CalibrationPacket
    from .errors import StreamTruncated
    from .frame import FramePacket
    from .packets import decode
    from .stream import iter_records

    items = []  # (t_us, packet, calibration at that time)
    cal = None
    try:
        for rec in iter_records(binary_file):
            pkt = decode(rec.data)
            if isinstance(pkt, CalibrationPacket):
                cal = pkt
            elif isinstance(pkt, FramePacket) and cal is not None:
                items.append((rec.t_us, pkt, cal))
    except StreamTruncated as e:
        if on_truncated is None:
            raise
        on_truncated(e)
    if fps is None:
        if len(items) >= 2:
            dt = float(np.median(np.diff([t for t, _, _ in items])))
            fps = round(1e6 / dt, 3) if dt > 0 else 30.0
        else:
            fps = 30.0
    w = FapWriter(None, fps, name, mirror=mirror, out=text_out)
    if items:
        t0 = items[0][0]
        for t, pkt, c in items:
            slot = round((t - t0) * fps / 1e6)
            if slot < w.count:
                continue
            while w.count < slot:
                w.add_missing()
            w.add(pkt, calibration=c)
    w.close()
    return w
