"""Session messages for the TCP side, and their length-prefixed framing.

Each message is a packet: the 3-byte header (wire.py) and a msgpack map body.
On TCP every packet (session messages and calibration pushes) is preceded by
a 4-byte big-endian length, at most :data:`MAX_MESSAGE_SIZE`.

A session runs::

    client                          server
    HELLO {versions, nonce, peer} ->
                                 <- WELCOME {version, sid, nonce, auth, peer, index, udp}
                                    (or ERROR version_mismatch)
    AUTH {proof}                  ->            (only when auth is true)
                                 <- AUTH_OK {proof}   (or ERROR auth_failed)
                                 <- CALIBRATION (now if calibrated, again per epoch)
    SUBSCRIBE {udp_port}          ->  frames flow over UDP to (client ip, udp_port)
    STATUS_REQUEST | RECALIBRATE | UNSUBSCRIBE  ->
                                 <- STATUS {...}
    BYE {reason}                 <->

HELLO's layout is frozen for every version so peers of any version negotiate:
the highest version both list is chosen. v2 WELCOME adds ``index`` (the
daemon's 64-bit frame counter: the index of the next frame it sends) and
``udp`` (the port frames come from), so a receiver knows the full index of its
first frame and where frames may come from.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from enum import IntEnum

from .body import Fields, pack_body, unpack_body
from .errors import FieldOutOfRange, MessageTooLarge, VersionMismatch
from .wire import CURRENT_VERSION, SESSION_VERSIONS, PacketType, pack_header

MAX_MESSAGE_SIZE = 64 * 1024
LENGTH = struct.Struct(">I")
NONCE_SIZE = 16
PROOF_SIZE = 32


class ErrorCode(IntEnum):
    VERSION_MISMATCH = 1
    BAD_MESSAGE = 2
    AUTH_REQUIRED = 3
    AUTH_FAILED = 4
    TOO_MANY_CLIENTS = 5
    UNEXPECTED = 6
    TIMEOUT = 7
    NOT_CALIBRATED = 8
    INTERNAL = 9


@dataclass(frozen=True, slots=True)
class Hello:
    versions: tuple[int, ...] = SESSION_VERSIONS
    nonce: bytes = b"\0" * NONCE_SIZE
    peer: str = ""


@dataclass(frozen=True, slots=True)
class Welcome:
    version: int
    session_id: bytes
    nonce: bytes
    auth: bool = False
    peer: str = ""
    first_index: int = 0     # v2: index of the next frame the daemon sends (0..2**63-1)
    udp_port: int = 0        # v2: the daemon's UDP source port (0 in v1: unknown)


@dataclass(frozen=True, slots=True)
class Auth:
    proof: bytes


@dataclass(frozen=True, slots=True)
class AuthOk:
    proof: bytes


@dataclass(frozen=True, slots=True)
class Subscribe:
    udp_port: int


@dataclass(frozen=True, slots=True)
class Unsubscribe:
    pass


@dataclass(frozen=True, slots=True)
class Recalibrate:
    pass


@dataclass(frozen=True, slots=True)
class StatusRequest:
    pass


@dataclass(frozen=True, slots=True)
class Status:
    """Daemon status: a map of str keys to numbers, strings, booleans or nested maps."""

    fields: dict = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Bye:
    reason: str = ""


@dataclass(frozen=True, slots=True)
class Error:
    code: int
    reason: str


SessionMessage = (Hello | Welcome | Auth | AuthOk | Subscribe | Unsubscribe | Recalibrate
                  | StatusRequest | Status | Bye | Error)

_TYPE_OF = {
    Hello: PacketType.HELLO, Welcome: PacketType.WELCOME, Auth: PacketType.AUTH,
    AuthOk: PacketType.AUTH_OK, Subscribe: PacketType.SUBSCRIBE,
    Unsubscribe: PacketType.UNSUBSCRIBE, Recalibrate: PacketType.RECALIBRATE,
    StatusRequest: PacketType.STATUS_REQUEST, Status: PacketType.STATUS, Bye: PacketType.BYE,
    Error: PacketType.ERROR,
}


def _body_of(m) -> dict:
    match m:
        case Hello():
            return {"versions": list(m.versions), "nonce": m.nonce, "peer": m.peer}
        case Welcome():
            body = {"version": m.version, "sid": m.session_id, "nonce": m.nonce, "auth": m.auth,
                    "peer": m.peer}
            if m.version >= 2:
                if not 0 <= m.first_index < 2 ** 63:
                    raise FieldOutOfRange("index", m.first_index, "[0, 2**63 - 1]")
                if not 1 <= m.udp_port <= 65535:
                    raise FieldOutOfRange("udp", m.udp_port, "[1, 65535]")
                body["index"], body["udp"] = m.first_index, m.udp_port
            return body
        case Auth() | AuthOk():
            return {"proof": m.proof}
        case Subscribe():
            if not 1 <= m.udp_port <= 65535:
                raise FieldOutOfRange("udp_port", m.udp_port, "[1, 65535]")
            return {"port": m.udp_port}
        case Status():
            return {"fields": m.fields}
        case Bye():
            return {"reason": m.reason}
        case Error():
            return {"code": int(m.code), "reason": m.reason}
        case _:
            return {}


def encode_session(m) -> bytes:
    ptype = _TYPE_OF[type(m)]
    # HELLO is sent before a version is agreed: its header names the sender's highest.
    version = max(m.versions) if isinstance(m, Hello) else CURRENT_VERSION
    return pack_header(ptype, version) + pack_body(_body_of(m))


def decode_session(data: bytes, ptype: int, version: int = CURRENT_VERSION):
    what = PacketType(ptype).name.lower() + " message"
    f = Fields(unpack_body(data[3:], what), what)
    match ptype:
        case PacketType.HELLO:
            vs = f.list("versions")
            if not vs or len(vs) > 64 or not all(isinstance(v, int) and not isinstance(v, bool)
                                                 and 0 < v < 256 for v in vs):
                raise FieldOutOfRange("versions", vs, "1 to 64 versions in [1, 255]")
            return Hello(tuple(vs), f.bytes("nonce", NONCE_SIZE), f.str("peer", optional=True))
        case PacketType.WELCOME:
            v = f.int("version", 1, 255)
            w = Welcome(v, f.bytes("sid", 8), f.bytes("nonce", NONCE_SIZE), f.bool("auth"),
                        f.str("peer", optional=True))
            if v >= 2:
                w = Welcome(w.version, w.session_id, w.nonce, w.auth, w.peer,
                            f.int("index", 0, 2 ** 63 - 1), f.int("udp", 1, 65535))
            return w
        case PacketType.AUTH:
            return Auth(f.bytes("proof", PROOF_SIZE))
        case PacketType.AUTH_OK:
            return AuthOk(f.bytes("proof", PROOF_SIZE))
        case PacketType.SUBSCRIBE:
            return Subscribe(f.int("port", 1, 65535))
        case PacketType.UNSUBSCRIBE:
            return Unsubscribe()
        case PacketType.RECALIBRATE:
            return Recalibrate()
        case PacketType.STATUS_REQUEST:
            return StatusRequest()
        case PacketType.STATUS:
            return Status(f.map("fields"))
        case PacketType.BYE:
            return Bye(f.str("reason", 1024, optional=True))
        case PacketType.ERROR:
            return Error(f.int("code", 0, 65535), f.str("reason", 1024))
    raise AssertionError(ptype)  # parse_header only lets known types through


def negotiate(ours, theirs) -> int:
    """Highest version both peers support; :class:`VersionMismatch` when none."""
    common = set(ours) & set(theirs)
    if not common:
        raise VersionMismatch(tuple(sorted(ours)), tuple(sorted(theirs)))
    return max(common)


def frame_message(packet: bytes) -> bytes:
    """Length-prefix one encoded packet for the TCP stream."""
    if len(packet) > MAX_MESSAGE_SIZE:
        raise MessageTooLarge(len(packet), MAX_MESSAGE_SIZE)
    return LENGTH.pack(len(packet)) + packet


class MessageReader:
    """Sans-I/O de-framer: feed TCP bytes, get whole packets' bytes.

    An oversized or zero length raises at once, before anything is buffered,
    so a hostile peer cannot make the reader hold more than one message.
    """

    def __init__(self, max_size: int = MAX_MESSAGE_SIZE):
        self.max_size = max_size
        self._buf = bytearray()

    def feed(self, data: bytes, max_messages: int | None = None) -> list[bytes]:
        """Whole messages completed by ``data``, at most ``max_messages`` of them (the rest
        stay buffered, so a caller with a budget does no work beyond it)."""
        buf = self._buf
        buf += data
        out = []
        pos, end = 0, len(buf)
        while end - pos >= LENGTH.size:
            if max_messages is not None and len(out) >= max_messages:
                break
            (n,) = LENGTH.unpack_from(buf, pos)
            if n > self.max_size or n == 0:
                buf.clear()
                if n == 0:
                    raise FieldOutOfRange("message length", 0, f"[1, {self.max_size}]")
                raise MessageTooLarge(n, self.max_size)
            if end - pos < LENGTH.size + n:
                break
            out.append(bytes(buf[pos + LENGTH.size:pos + LENGTH.size + n]))
            pos += LENGTH.size + n
        if pos:
            del buf[:pos]  # once per feed: a batch of thousands costs one move, not thousands
        return out

    @property
    def buffered(self) -> int:
        return len(self._buf)
