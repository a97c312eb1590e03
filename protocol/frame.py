"""Frame packet: one tracked frame in at most 32 bytes (no optional blocks).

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
                roll (0.01 degree), int16 x, y (0.1 px), uint16 scale (1e-4)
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
    """The frame packet's flag bits: a head-pose block follows, an auth tag follows."""

    HEAD_POSE = 0x1
    AUTH = 0x2


KNOWN_FLAGS = int(FrameFlag.HEAD_POSE | FrameFlag.AUTH)
N_EXPRESSION = len(EXPRESSION)
_EXPRESSION_ROWS = np.array(EXPRESSION)
_BITS = 1 << np.arange(N_EXPRESSION)  # bit i of a mask: EXPRESSION[i]
SEQ_MOD = 1 << 16
TIME_MOD = 1 << 32
EPOCH_MOD = 16
TAG_SIZE = 8

FRAME_FIXED = struct.Struct("<BBBBHIH20s")
HEAD_POSE = struct.Struct("<hhhhhH")
assert FRAME_FIXED.size == 32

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


class FramePacket(NamedTuple):
    """A decoded frame packet. Fields hold wire values (wrapped seq, time and epoch).

    A NamedTuple rather than a frozen dataclass: immutable and dict-free alike,
    but three to four times cheaper to build, and building it is most of the
    cost of decoding a frame.

    ``q`` is the 20 quantised bytes as sent; use :attr:`params` for floats.
    ``valid`` and ``predicted`` are 10-bit masks over :data:`layout.EXPRESSION`.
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

    @classmethod
    def from_params(
        cls, seq: int, t_us: int, epoch: int, params, predicted=None, head_pose: HeadPose | None = None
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
        return cls(seq % SEQ_MOD, t_us % TIME_MOD, epoch % EPOCH_MOD, valid, pred, q.tobytes(), head_pose)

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
        return (0 if self.head_pose is None else 1) | (0 if self.tag is None else 2)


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
    pose, tag = p.head_pose, p.tag
    flags = (0 if pose is None else 1) | (2 if tag is not None or not with_tag else 0)
    out = FRAME_FIXED.pack(
        0xFC, p.version, _FRAME, flags | (p.epoch << 4), p.seq, p.t_us, pack_states(p.valid, p.predicted), p.q
    )
    if pose is not None:
        out += pose.pack()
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
    if states >= STATES_LIMIT:
        raise FieldOutOfRange("marker states", states, f"< 3**10 = {STATES_LIMIT}")
    if 0x80 in q:
        i = q.index(0x80)
        raise FieldOutOfRange(f"q[{i}]", -128, "[-127, 127]")
    expected = 32
    if flags & 1:
        expected += HEAD_POSE.size
    if flags & 2:
        expected += TAG_SIZE
    if n < expected:
        raise Truncated("frame packet", expected, n)
    if n > expected:
        raise TrailingBytes("frame packet", n - expected)
    pose = HeadPose.unpack(data, 32) if flags & 1 else None
    tag = bytes(data[-TAG_SIZE:]) if flags & 2 else None
    hi, lo = divmod(states, 243)
    vl, pl = _DEC[lo]
    vh, ph = _DEC[hi]
    return _new(FramePacket, (seq, t_us, fe >> 4, vl | (vh << 5), pl | (ph << 5), q, pose, tag, version))


def unwrap(value: int, reference: int, modulus: int) -> int:
    """The integer nearest ``reference`` whose residue mod ``modulus`` is ``value``."""
    d = (value - reference) % modulus
    if d >= modulus // 2:
        d -= modulus
    return reference + d
