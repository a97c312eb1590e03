"""``encode`` and ``decode`` for every packet type, dispatched on the header."""

from __future__ import annotations

from .calibration import CalibrationPacket, decode_calibration, encode_calibration
from .errors import FieldOutOfRange
from .frame import FramePacket, decode_frame, encode_frame
from .session import SessionMessage, decode_session, encode_session
from .wire import SUPPORTED_VERSIONS, PacketType, parse_header

_FRAME = int(PacketType.FRAME)
_CALIBRATION = int(PacketType.CALIBRATION)


def encode(packet) -> bytes:
    """The bytes of any facecast packet: a frame, a calibration or a session message.

    TypeError for anything else (a programming error, not bad input).
    """
    if type(packet) is FramePacket:
        return encode_frame(packet)
    if type(packet) is CalibrationPacket:
        return encode_calibration(packet)
    if isinstance(packet, SessionMessage):
        return encode_session(packet)
    raise TypeError(f"not a facecast packet: {type(packet).__name__}")


def decode(data: bytes):
    """Decode one packet. Raises only :class:`ProtocolError` subclasses, for any input."""
    if (
        type(data) is bytes
        and len(data) >= 3
        and data[0] == 0xFC
        and data[2] == _FRAME
        and data[1] in SUPPORTED_VERSIONS
    ):
        return decode_frame(data, data[1])  # the hot path: skip the general header checks
    if not isinstance(data, bytes):
        try:
            data = bytes(data)
        except Exception:
            raise FieldOutOfRange("data", type(data).__name__, "bytes-like") from None
    version, ptype = parse_header(data)
    if ptype == _FRAME:
        return decode_frame(data, version)
    if ptype == _CALIBRATION:
        return decode_calibration(data, version)
    return decode_session(data, ptype, version)
