"""Wire layout shared by every packet: magic, version, type.

Every facecast packet begins with the same three bytes::

    offset  size  field
    0       1     magic 0xFC
    1       1     protocol version
    2       1     packet type (PacketType)

These three bytes are frozen for all versions, so a peer can always tell a
facecast packet, its version and its type apart before it knows the layout.
"""

from __future__ import annotations

import struct
from enum import IntEnum

from .errors import BadMagic, Truncated, UnknownPacketType, UnsupportedVersion

MAGIC = 0xFC
MAGIC_BYTES = bytes([MAGIC])


class Version(IntEnum):
    """Protocol versions; the header's second byte."""

    V1 = 1
    # v2: per-connection frame keys from both handshake nonces, frame tags over the
    # daemon's full 64-bit frame counter, carried (with the daemon's UDP port) in WELCOME.
    V2 = 2


# Packets of every listed version decode (old stream files stay playable: frame and
# calibration layouts are the same in v1 and v2).
SUPPORTED_VERSIONS: tuple[int, ...] = tuple(int(v) for v in Version)
CURRENT_VERSION = max(SUPPORTED_VERSIONS)
# Versions a live session may negotiate. v1's frame key depended on the key and session
# id only, so frames recorded or seen by one client verified for every later one (replay).
SESSION_VERSIONS: tuple[int, ...] = (int(Version.V2),)


class PacketType(IntEnum):
    """Packet types; the header's third byte (docs/protocol.md has each layout)."""

    FRAME = 0x01
    CALIBRATION = 0x02
    # Session messages (TCP side).
    HELLO = 0x10
    WELCOME = 0x11
    AUTH = 0x12
    AUTH_OK = 0x13
    SUBSCRIBE = 0x14
    UNSUBSCRIBE = 0x15
    RECALIBRATE = 0x16
    STATUS_REQUEST = 0x17
    STATUS = 0x18
    BYE = 0x19
    ERROR = 0x1A


_TYPES = frozenset(int(t) for t in PacketType)
# HELLO's layout is frozen forever so that peers of any version can negotiate.
VERSION_FREE_TYPES = frozenset({int(PacketType.HELLO)})

HEADER = struct.Struct("<BBB")


def pack_header(ptype: int, version: int = CURRENT_VERSION) -> bytes:
    """The 3-byte header: magic 0xFC, ``version``, ``ptype``."""
    return HEADER.pack(MAGIC, version, ptype)


def parse_header(data: bytes) -> tuple[int, int]:
    """Check magic, version and type; return ``(version, type)``."""
    if len(data) < HEADER.size:
        raise Truncated("packet header", HEADER.size, len(data))
    magic, version, ptype = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise BadMagic(bytes(data[:1]), MAGIC_BYTES)
    if ptype not in _TYPES:
        raise UnknownPacketType(ptype)
    if version not in SUPPORTED_VERSIONS and ptype not in VERSION_FREE_TYPES:
        raise UnsupportedVersion(version, SUPPORTED_VERSIONS)
    return version, ptype
