"""Calibration packet: everything a receiver needs to interpret frame packets.

Layout: the 3-byte header (wire.py) with type CALIBRATION, then a msgpack map.
The schema only grows by appending optional fields; receivers ignore keys they
do not know. Required keys (protocol v1)::

    v        int       protocol version (equals the header's)
    sid      bin[8]    session id
    epoch    int       calibration epoch, 0..2**32-1 (frames carry it mod 16)
    layout   int       marker layout id (1: the 14-bead layout of design.md)
    size     [w, h]    image size in pixels
    neutral  14 x [x, y]   neutral marker positions, image pixels
    metrics  map       face_width, face_height, forehead_height, mouth_width,
                       brow_separation (pixels)
    maxima   14 x ([h, v] | nil)   normalisation maxima, nil for reference
    ref      [int]     reference marker indices (0, 1, 8, 9)
    expr     [int]     expression marker indices in frame order
    tracker  str       tracker name
    tver     str       tracker version

Optional keys: ``t0`` (int, full capture time in microseconds at calibration,
the base receivers unwrap 32-bit frame timestamps against).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .body import Fields, check_float, check_point, pack_body, unpack_body
from .errors import FieldOutOfRange, MalformedBody
from .layout import EXPRESSION, LAYOUT_ID, METRIC_NAMES, N_MARKERS, REFERENCE, FaceMetrics
from .wire import CURRENT_VERSION, PacketType, pack_header

SESSION_ID_SIZE = 8
# Plausible ranges (pixels): a face a few pixels wide is no face, and the head-pose
# and normalisation arithmetic divides by these, so 5e-324 would make everything inf.
METRIC_RANGE = (1.0, 1e5)
MAXIMUM_RANGE = (1e-3, 1e5)


@dataclass(frozen=True, slots=True)
class CalibrationPacket:
    """A calibration: neutral positions, face metrics and maxima of one session epoch."""

    session_id: bytes
    epoch: int
    image_size: tuple[int, int]
    neutral: tuple[tuple[float, float], ...]
    metrics: FaceMetrics
    maxima: tuple[tuple[float, float] | None, ...]
    tracker: str = "facecast"
    tracker_version: str = "0"
    time_base_us: int | None = None
    layout: int = LAYOUT_ID
    reference: tuple[int, ...] = REFERENCE
    expression: tuple[int, ...] = EXPRESSION
    version: int = CURRENT_VERSION
    extra: dict = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def from_neutral(cls, session_id: bytes, epoch: int, image_size, neutral, **kw):
        """Measure metrics and maxima from neutral positions, shape (14, 2)."""
        n = np.asarray(neutral, float)
        metrics = FaceMetrics.from_neutral(n)
        mx = metrics.maxima()
        maxima = tuple(
            None if i in REFERENCE else (float(mx[i, 0]), float(mx[i, 1])) for i in range(N_MARKERS)
        )
        return cls(
            session_id,
            epoch,
            (int(image_size[0]), int(image_size[1])),
            tuple((float(x), float(y)) for x, y in n),
            metrics,
            maxima,
            **kw,
        )

    def neutral_array(self) -> np.ndarray:
        """The neutral bead positions as a (14, 2) float array of (x, y) image px."""
        return np.asarray(self.neutral, dtype=float)

    def maxima_array(self) -> np.ndarray:
        """The normalisation maxima as a (14, 2) float array of (h, v), NaN rows for reference markers."""
        return np.asarray([(math.nan, math.nan) if m is None else m for m in self.maxima], float)


def encode_calibration(p: CalibrationPacket) -> bytes:
    """The calibration packet's bytes: header and msgpack body (layout in docs/protocol.md).

    Raises FieldOutOfRange for a session id that is not 8 bytes or an epoch outside 32 bits.
    """
    if len(p.session_id) != SESSION_ID_SIZE:
        raise FieldOutOfRange("session_id", p.session_id, f"exactly {SESSION_ID_SIZE} bytes")
    if not 0 <= p.epoch < 2**32:
        raise FieldOutOfRange("epoch", p.epoch, "[0, 2**32 - 1]")
    body = {
        "v": p.version,
        "sid": p.session_id,
        "epoch": p.epoch,
        "layout": p.layout,
        "size": list(p.image_size),
        "neutral": [list(xy) for xy in p.neutral],
        "metrics": p.metrics.as_dict(),
        "maxima": [None if m is None else list(m) for m in p.maxima],
        "ref": list(p.reference),
        "expr": list(p.expression),
        "tracker": p.tracker,
        "tver": p.tracker_version,
    }
    if p.time_base_us is not None:
        body["t0"] = int(p.time_base_us)
    return pack_header(PacketType.CALIBRATION, p.version) + pack_body(body)


def decode_calibration(data: bytes, version: int) -> CalibrationPacket:
    """Decode a whole calibration packet (header included) of ``version``, checking every
    field against the layout; a ProtocolError subclass names what is wrong."""
    what = "calibration packet"
    f = Fields(unpack_body(data[3:], what), what)
    v = f.int("v")
    if v != version:
        raise FieldOutOfRange("v", v, f"equal to the header version {version}")
    layout = f.int("layout")
    if layout != LAYOUT_ID:
        raise FieldOutOfRange("layout", layout, f"the only known layout id {LAYOUT_ID}")
    size = f.list("size", 2)
    for i, s in enumerate(size):
        if not isinstance(s, int) or isinstance(s, bool) or not 0 < s <= 65535:
            raise FieldOutOfRange(f"size[{i}]", s, "[1, 65535] pixels")
    neutral = tuple(check_point(f"neutral[{i}]", xy) for i, xy in enumerate(f.list("neutral", N_MARKERS)))
    mm = f.map("metrics")
    try:
        metrics = FaceMetrics(**{k: check_float(f"metrics.{k}", mm[k], *METRIC_RANGE) for k in METRIC_NAMES})
    except KeyError as e:
        raise MalformedBody(what, f"metrics lacks {e.args[0]!r}") from None
    ref = tuple(f.list("ref"))
    expr = tuple(f.list("expr"))
    if ref != REFERENCE:
        raise FieldOutOfRange("ref", list(ref), f"{list(REFERENCE)} for layout {LAYOUT_ID}")
    if expr != EXPRESSION:
        raise FieldOutOfRange("expr", list(expr), f"{list(EXPRESSION)} for layout {LAYOUT_ID}")
    maxima: list[tuple[float, float] | None] = []
    for i, m in enumerate(f.list("maxima", N_MARKERS)):
        if i in REFERENCE:
            if m is not None:
                raise FieldOutOfRange(f"maxima[{i}]", m, "nil for a reference marker")
            maxima.append(None)
        else:
            if not isinstance(m, list) or len(m) != 2:
                raise FieldOutOfRange(f"maxima[{i}]", m, "an [h, v] pair")
            maxima.append(
                (
                    check_float(f"maxima[{i}]", m[0], *MAXIMUM_RANGE),
                    check_float(f"maxima[{i}]", m[1], *MAXIMUM_RANGE),
                )
            )
    t0 = f.int("t0", 0, 2**63 - 1, optional=True)
    known = {
        "v",
        "sid",
        "epoch",
        "layout",
        "size",
        "neutral",
        "metrics",
        "maxima",
        "ref",
        "expr",
        "tracker",
        "tver",
        "t0",
    }
    return CalibrationPacket(
        session_id=f.bytes("sid", SESSION_ID_SIZE),
        epoch=f.int("epoch", 0, 2**32 - 1),
        image_size=(size[0], size[1]),
        neutral=neutral,
        metrics=metrics,
        maxima=tuple(maxima),
        tracker=f.str("tracker"),
        tracker_version=f.str("tver"),
        time_base_us=t0,
        layout=layout,
        reference=ref,
        expression=expr,
        version=version,
        extra={k: val for k, val in f.body.items() if k not in known},
    )
