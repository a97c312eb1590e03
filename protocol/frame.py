"""Frame packet: one tracked frame in at most 32 bytes (no optional blocks), 58 with all.

Layout (little-endian)::

    offset size field
    0      3    header: magic 0xFC, version, type FRAME (wire.py)
    3      1    bits 0-3 flags (FrameFlag), bits 4-7 calibration epoch mod 16
    4      2    sequence number mod 2**16 (receivers extend it, as SRTP does)
    6      4    capture timestamp, microseconds mod 2**32 (receivers unwrap it)
    10     2    marker states: ten base-3 digits, digit i for EXPRESSION[i]:
                0 missing, 1 measured, 2 predicted (values >= 3**10 invalid)
    12     20   (h, v) int8 pairs for m2..m7, m10..m13; -128 is invalid,
                a missing marker's pair is ignored (senders write 0, 0)
    32     12   head pose block, when FrameFlag.HEAD_POSE: int16 yaw, pitch,
                roll (0.01 degree), int16 x, y (0.1 px), uint16 scale (1e-4);
                FrameFlag.POSE_UNSURE (only with a pose): the tracker is unsure of it
    ..     6    eyes block, when FrameFlag.EYES: per eye, the performer's right
                then left, uint8 openness (0..200 -> 0..1, 255 not measured),
                int8 gaze yaw, pitch (0.5 degree; -128 in both: iris not seen)
    ..     8    authentication tag, when FrameFlag.AUTH (auth.py)

Why so tight: 20 bytes are the parameters, leaving 12 for everything else. The
sequence number and timestamp wrap (RTP does the same); the epoch only has to
tell the current calibration from the previous ones, which arrive over TCP.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntFlag
from typing import NamedTuple

import numpy as np

from .errors import FieldOutOfRange, TrailingBytes, Truncated
from .layout import EXPRESSION, N_MARKERS
from .quantise import SCALE, quantise_array
from .wire import CURRENT_VERSION, PacketType


class FrameFlag(IntFlag):
    """The frame packet's flag bits.

    HEAD_POSE: a head-pose block follows. AUTH: an auth tag ends the packet.
    POSE_UNSURE: the tracker is unsure of this head pose (set only with HEAD_POSE).
    EYES: an eyes block follows the head pose.

    POSE_UNSURE and EYES are the negotiated parts (:data:`EXTENSIONS`): a receiver
    written before them rejects those bits, so a daemon sends them only to a client
    whose SUBSCRIBE asked for them by name.
    """

    HEAD_POSE = 0x1
    AUTH = 0x2
    POSE_UNSURE = 0x4
    EYES = 0x8


KNOWN_FLAGS = int(FrameFlag.HEAD_POSE | FrameFlag.AUTH | FrameFlag.POSE_UNSURE | FrameFlag.EYES)
EXTENSIONS = {"pose_unsure": FrameFlag.POSE_UNSURE, "eyes": FrameFlag.EYES}
"""The optional parts a SUBSCRIBE names in its ``ext`` list, and their flag bits."""
ALL_EXTENSIONS = int(FrameFlag.POSE_UNSURE | FrameFlag.EYES)


def extension_bits(names) -> int:
    """The FrameFlag bits of the optional parts named in ``names`` (unknown names ignored)."""
    bits = 0
    for n in names:
        bits |= EXTENSIONS.get(n, 0)
    return bits


N_EXPRESSION = len(EXPRESSION)
_EXPRESSION_ROWS = np.array(EXPRESSION)
_BITS = 1 << np.arange(N_EXPRESSION)  # bit i of a mask: EXPRESSION[i]
SEQ_MOD = 1 << 16
TIME_MOD = 1 << 32
EPOCH_MOD = 16
TAG_SIZE = 8

FRAME_FIXED = struct.Struct("<BBBBHIH20s")
HEAD_POSE = struct.Struct("<hhhhhH")
EYES = struct.Struct("<Bbb")  # one eye: openness, gaze yaw, gaze pitch
EYES_SIZE = 2 * EYES.size
assert FRAME_FIXED.size == 32
OPENNESS_SCALE = 200  # openness steps of 1/200
OPENNESS_UNKNOWN = 255
GAZE_SCALE = 2  # gaze steps of 0.5 degree
GAZE_UNKNOWN = -128
GAZE_MAX = 127 / GAZE_SCALE

_FRAME = int(PacketType.FRAME)
_new = tuple.__new__
STATES_LIMIT = 3**N_EXPRESSION
MISSING, MEASURED, PREDICTED = 0, 1, 2


def _half_tables():
    # Five markers per half: 3**5 = 243 codes <-> (valid, predicted) 5-bit masks.
    dec, enc = [], {}
    for code in range(243):
        v = p = 0
        c = code
        for i in range(5):
            c, d = divmod(c, 3)
            if d:
                v |= 1 << i
            if d == PREDICTED:
                p |= 1 << i
        dec.append((v, p))
        enc[(v, p)] = code
    return tuple(dec), enc


_DEC, _ENC = _half_tables()


def pack_states(valid: int, predicted: int) -> int:
    """Base-3 marker states from 10-bit masks (predicted must be a subset of valid)."""
    return _ENC[(valid & 31, predicted & 31)] + 243 * _ENC[(valid >> 5, predicted >> 5)]


def unpack_states(code: int) -> tuple[int, int]:
    """The 10-bit ``(valid, predicted)`` masks of a base-3 state code (inverse of :func:`pack_states`)."""
    hi, lo = divmod(code, 243)
    vl, pl = _DEC[lo]
    vh, ph = _DEC[hi]
    return vl | (vh << 5), pl | (ph << 5)


@dataclass(frozen=True, slots=True)
class HeadPose:
    """Head pose relative to calibration: angles in degrees, shift in pixels, scale as a ratio."""

    yaw: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0
    x: float = 0.0
    y: float = 0.0
    scale: float = 1.0

    def pack(self) -> bytes:
        """The 12-byte head-pose block: angles in 0.01 degree, shift in 0.1 px, scale in 1e-4.

        Raises FieldOutOfRange for a value the block cannot carry.
        """
        vals = (
            round(self.yaw * 100),
            round(self.pitch * 100),
            round(self.roll * 100),
            round(self.x * 10),
            round(self.y * 10),
            round(self.scale * 10000),
        )
        for name, v, lo, hi in zip(
            ("yaw", "pitch", "roll", "x", "y", "scale"),
            vals,
            (-18000, -18000, -18000, -32768, -32768, 1),
            (18000, 18000, 18000, 32767, 32767, 65535),
        ):
            if not lo <= v <= hi:
                raise FieldOutOfRange(f"head_pose.{name}", getattr(self, name), _POSE_RANGES[name])
        return HEAD_POSE.pack(*vals)

    @classmethod
    def unpack(cls, data: bytes, offset: int) -> HeadPose:
        """The head pose of the 12-byte block at ``offset`` of ``data``; FieldOutOfRange for impossible angles or a zero scale."""
        yaw, pitch, roll, x, y, scale = HEAD_POSE.unpack_from(data, offset)
        for name, v in (("yaw", yaw), ("pitch", pitch), ("roll", roll)):
            if not -18000 <= v <= 18000:
                raise FieldOutOfRange(f"head_pose.{name}", v / 100, _POSE_RANGES[name])
        if scale == 0:
            raise FieldOutOfRange("head_pose.scale", 0.0, _POSE_RANGES["scale"])
        return cls(yaw / 100, pitch / 100, roll / 100, x / 10, y / 10, scale / 10000)


_POSE_RANGES = {
    "yaw": "[-180, 180] degrees",
    "pitch": "[-180, 180] degrees",
    "roll": "[-180, 180] degrees",
    "x": "[-3276.8, 3276.7] px",
    "y": "[-3276.8, 3276.7] px",
    "scale": "(0, 6.5535]",
}


class EyeState(NamedTuple):
    """One measured eye.

    ``openness`` is 0 shut .. 1 as open as the performer's eye at calibration
    (steps of 1/200 on the wire). ``gaze`` is ``(yaw, pitch)`` in degrees, eye in
    head: yaw > 0 looks towards the image right, pitch > 0 looks down (the head
    pose's signs), steps of 0.5 degree within +-63.5; None while the iris is not
    seen (a shut eye).
    """

    openness: float
    gaze: tuple[float, float] | None = None


class Eyes(NamedTuple):
    """Both eyes of one frame, the performer's own: ``right`` is on the image left.

    None for an eye that was not measured this frame (out of view, glare, turned
    away): a receiver then does not animate that eye from the stream.
    """

    right: EyeState | None = None
    left: EyeState | None = None

    def pack(self) -> bytes:
        """The 6-byte eyes block; FieldOutOfRange for a value it cannot carry."""
        return _pack_eye(self.right, "right") + _pack_eye(self.left, "left")

    @classmethod
    def unpack(cls, data: bytes, offset: int) -> Eyes:
        """The eyes of the 6-byte block at ``offset``; FieldOutOfRange for impossible codes."""
        return cls(_unpack_eye(data, offset, "right"), _unpack_eye(data, offset + EYES.size, "left"))


def _pack_eye(eye: EyeState | None, side: str) -> bytes:
    if eye is None:
        return EYES.pack(OPENNESS_UNKNOWN, GAZE_UNKNOWN, GAZE_UNKNOWN)
    o = eye.openness
    if not 0.0 <= o <= 1.0:  # also refuses NaN
        raise FieldOutOfRange(f"eyes.{side}.openness", o, "[0, 1]")
    if eye.gaze is None:
        return EYES.pack(round(o * OPENNESS_SCALE), GAZE_UNKNOWN, GAZE_UNKNOWN)
    yaw, pitch = eye.gaze
    for name, v in (("yaw", yaw), ("pitch", pitch)):
        if not -GAZE_MAX <= v <= GAZE_MAX:
            raise FieldOutOfRange(f"eyes.{side}.gaze.{name}", v, f"[-{GAZE_MAX}, {GAZE_MAX}] degrees")
    return EYES.pack(round(o * OPENNESS_SCALE), round(yaw * GAZE_SCALE), round(pitch * GAZE_SCALE))


def _unpack_eye(data: bytes, offset: int, side: str) -> EyeState | None:
    o, yaw, pitch = EYES.unpack_from(data, offset)
    unseen = (yaw == GAZE_UNKNOWN) + (pitch == GAZE_UNKNOWN)
    if unseen == 1:
        raise FieldOutOfRange(
            f"eyes.{side}.gaze", (yaw, pitch), "-128 in both bytes (iris not seen) or in neither"
        )
    if o == OPENNESS_UNKNOWN:
        if not unseen:
            raise FieldOutOfRange(f"eyes.{side}.gaze", (yaw, pitch), "-128, -128 for an eye not measured")
        return None
    if o > OPENNESS_SCALE:
        raise FieldOutOfRange(f"eyes.{side}.openness", o, f"[0, {OPENNESS_SCALE}] or {OPENNESS_UNKNOWN}")
    gaze = None if unseen else (yaw / GAZE_SCALE, pitch / GAZE_SCALE)
    return EyeState(o / OPENNESS_SCALE, gaze)


class FramePacket(NamedTuple):
    """A decoded frame packet. Fields hold wire values (wrapped seq, time and epoch).

    A NamedTuple rather than a frozen dataclass: immutable and dict-free alike,
    but three to four times cheaper to build, and building it is most of the
    cost of decoding a frame.

    ``q`` is the 20 quantised bytes as sent; use :attr:`params` for floats.
    ``valid`` and ``predicted`` are 10-bit masks over :data:`layout.EXPRESSION`.
    ``eyes`` is None when the packet has no eyes block; ``pose_unsure`` is True
    when the tracker flagged ``head_pose`` as unsure (only with a head pose).
    """

    seq: int
    t_us: int
    epoch: int
    valid: int
    predicted: int
    q: bytes
    head_pose: HeadPose | None = None
    tag: bytes | None = None
    version: int = CURRENT_VERSION
    eyes: Eyes | None = None
    pose_unsure: bool = False

    @classmethod
    def from_params(
        cls,
        seq: int,
        t_us: int,
        epoch: int,
        params,
        predicted=None,
        head_pose: HeadPose | None = None,
        *,
        eyes: Eyes | None = None,
        pose_unsure: bool = False,
    ) -> FramePacket:
        """Build a packet from full-layout parameters.

        Parameters
        ----------
        seq, t_us, epoch : int
            Full counters; they are wrapped to their wire widths here.
        params : array_like, shape (14, 2)
            ``(h, v)`` per marker; NaN rows are missing markers. Reference rows are ignored.
        predicted : array_like of bool, shape (14,), optional
            True where the marker position was estimated rather than measured.
        head_pose : HeadPose, optional
            The head pose block; ``pose_unsure`` flags it as unsure (ignored without one).
        eyes : Eyes, optional
            The eyes block.
        """
        p = np.asarray(params, dtype=float)
        if p.shape != (N_MARKERS, 2):
            raise ValueError(f"params must have shape (14, 2), got {p.shape}")
        e = p[_EXPRESSION_ROWS]
        ok = ~np.isnan(e).any(axis=1)
        q = quantise_array(np.where(ok[:, None], e, 0.0))
        valid = int(_BITS @ ok)
        pred = 0
        if predicted is not None:
            pr = np.asarray(predicted, dtype=bool)[_EXPRESSION_ROWS] & ok
            pred = int(_BITS @ pr)
        return cls(
            seq % SEQ_MOD,
            t_us % TIME_MOD,
            epoch % EPOCH_MOD,
            valid,
            pred,
            q.tobytes(),
            head_pose,
            eyes=eyes,
            pose_unsure=pose_unsure and head_pose is not None,
        )

    @property
    def params(self) -> list[list[float] | None]:
        """Decoded parameters in full layout order: ``[h, v]`` or None, 14 entries."""
        out: list[list[float] | None] = [None] * N_MARKERS
        q = self.q
        valid = self.valid
        for i, m in enumerate(EXPRESSION):
            if valid >> i & 1:
                h, v = q[2 * i], q[2 * i + 1]
                out[m] = [(h - 256 if h > 127 else h) / SCALE, (v - 256 if v > 127 else v) / SCALE]
        return out

    def params_array(self) -> np.ndarray:
        """Parameters as a (14, 2) float array, NaN where missing or reference."""
        out = np.full((N_MARKERS, 2), np.nan)
        e = np.frombuffer(self.q, dtype=np.int8).reshape(N_EXPRESSION, 2) / SCALE
        mask = (self.valid & _BITS) != 0
        out[_EXPRESSION_ROWS[mask]] = e[mask]
        return out

    def predicted_flags(self) -> list[bool]:
        """Per marker, in layout order (14 entries), whether its value is a prediction."""
        out = [False] * N_MARKERS
        for i, m in enumerate(EXPRESSION):
            out[m] = bool(self.predicted >> i & 1)
        return out

    def flags(self) -> int:
        """The flag bits (:class:`FrameFlag`) this packet is encoded with."""
        return (
            (0 if self.head_pose is None else 1)
            | (0 if self.tag is None else 2)
            | (4 if self.pose_unsure else 0)
            | (0 if self.eyes is None else 8)
        )

    def without(self, extensions: int) -> FramePacket:
        """This packet with the negotiated parts in ``extensions`` (FrameFlag bits) left out."""
        p = self
        if extensions & FrameFlag.EYES and p.eyes is not None:
            p = p._replace(eyes=None)
        if extensions & FrameFlag.POSE_UNSURE and p.pose_unsure:
            p = p._replace(pose_unsure=False)
        return p


def encode_frame(p: FramePacket, *, with_tag: bool = True) -> bytes:
    """Encode; ``with_tag=False`` gives the bytes an auth tag is computed over."""
    if not 0 <= p.seq < SEQ_MOD:
        raise FieldOutOfRange("seq", p.seq, f"[0, {SEQ_MOD - 1}]; wrap it with % {SEQ_MOD}")
    if not 0 <= p.t_us < TIME_MOD:
        raise FieldOutOfRange("t_us", p.t_us, f"[0, {TIME_MOD - 1}]; wrap it with % 2**32")
    if not 0 <= p.epoch < EPOCH_MOD:
        raise FieldOutOfRange("epoch", p.epoch, "[0, 15]; wrap it with % 16")
    if p.valid >> N_EXPRESSION or p.predicted & ~p.valid:
        raise FieldOutOfRange("predicted", p.predicted, f"a subset of valid mask {p.valid:#x}")
    if len(p.q) != 2 * N_EXPRESSION or 0x80 in p.q:
        raise FieldOutOfRange("q", p.q, "20 bytes, none equal to -128")
    pose, tag, eyes = p.head_pose, p.tag, p.eyes
    if p.pose_unsure and pose is None:
        raise FieldOutOfRange("pose_unsure", True, "only with a head pose")
    flags = (
        (0 if pose is None else 1)
        | (2 if tag is not None or not with_tag else 0)
        | (4 if p.pose_unsure else 0)
        | (0 if eyes is None else 8)
    )
    out = FRAME_FIXED.pack(
        0xFC, p.version, _FRAME, flags | (p.epoch << 4), p.seq, p.t_us, pack_states(p.valid, p.predicted), p.q
    )
    if pose is not None:
        out += pose.pack()
    if eyes is not None:
        out += eyes.pack()
    if with_tag and tag is not None:
        if len(tag) != TAG_SIZE:
            raise FieldOutOfRange("tag", tag, f"exactly {TAG_SIZE} bytes")
        out += tag
    return out


def decode_frame(data: bytes, version: int) -> FramePacket:
    """Decode a frame packet whose 3-byte header was already checked."""
    n = len(data)
    if n < 32:
        raise Truncated("frame packet", 32, n)
    _, _, _, fe, seq, t_us, states, q = FRAME_FIXED.unpack_from(data)
    flags = fe & 0x0F
    if flags & ~KNOWN_FLAGS:
        raise FieldOutOfRange("flags", flags, f"known flag bits {KNOWN_FLAGS:#x}")
    if flags & 4 and not flags & 1:
        raise FieldOutOfRange("flags", flags, "the pose-unsure bit 0x4 only with a head pose 0x1")
    if states >= STATES_LIMIT:
        raise FieldOutOfRange("marker states", states, f"< 3**10 = {STATES_LIMIT}")
    if 0x80 in q:
        i = q.index(0x80)
        raise FieldOutOfRange(f"q[{i}]", -128, "[-127, 127]")
    expected = 32
    if flags & 1:
        expected += HEAD_POSE.size
    if flags & 8:
        expected += EYES_SIZE
    if flags & 2:
        expected += TAG_SIZE
    if n < expected:
        raise Truncated("frame packet", expected, n)
    if n > expected:
        raise TrailingBytes("frame packet", n - expected)
    pose = HeadPose.unpack(data, 32) if flags & 1 else None
    eyes = Eyes.unpack(data, 44 if flags & 1 else 32) if flags & 8 else None
    tag = bytes(data[-TAG_SIZE:]) if flags & 2 else None
    hi, lo = divmod(states, 243)
    vl, pl = _DEC[lo]
    vh, ph = _DEC[hi]
    return _new(
        FramePacket,
        (seq, t_us, fe >> 4, vl | (vh << 5), pl | (ph << 5), q, pose, tag, version, eyes, bool(flags & 4)),
    )


def unwrap(value: int, reference: int, modulus: int) -> int:
    """The integer nearest ``reference`` whose residue mod ``modulus`` is ``value``."""
    d = (value - reference) % modulus
    if d >= modulus // 2:
        d -= modulus
    return reference + d
