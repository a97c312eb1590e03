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

Every message is one class below: its packet type, its fields, and its body's
encoding (``body``) and decoding (``from_fields``), registered in
:data:`MESSAGES`. Adding a message is one class with ``@register`` (and its
type code in ``wire.PacketType``); encoding and decoding find it there.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, ClassVar, TypeVar

from .body import Fields, pack_body, unpack_body
from .errors import FieldOutOfRange, MessageTooLarge, VersionMismatch
from .wire import CURRENT_VERSION, SESSION_VERSIONS, PacketType, pack_header

MAX_MESSAGE_SIZE = 64 * 1024
LENGTH = struct.Struct(">I")
NONCE_SIZE = 16
PROOF_SIZE = 32


class ErrorCode(IntEnum):
    """The ``code`` of an ERROR message: what went wrong, for the peer's program."""

    VERSION_MISMATCH = 1
    BAD_MESSAGE = 2
    AUTH_REQUIRED = 3
    AUTH_FAILED = 4
    TOO_MANY_CLIENTS = 5
    UNEXPECTED = 6
    TIMEOUT = 7
    NOT_CALIBRATED = 8
    INTERNAL = 9


class SessionMessage:
    """Base of every session message.

    A subclass sets ``ptype`` (its :class:`~protocol.wire.PacketType`), overrides
    :meth:`body` (the fields as a map, checked) and :meth:`from_fields` (the
    inverse, checked), and is registered with :func:`register`. Messages with no
    fields need neither override.
    """

    __slots__ = ()
    ptype: ClassVar[PacketType]

    def body(self) -> dict[str, Any]:
        """The msgpack map of this message's fields; raises FieldOutOfRange on a bad value."""
        return {}

    @classmethod
    def from_fields(cls, f: Fields) -> SessionMessage:
        """Build the message from a decoded body; raises ProtocolError on a bad field."""
        return cls()

    def header_version(self) -> int:
        """The protocol version written in this message's header."""
        return CURRENT_VERSION


MESSAGES: dict[int, type[SessionMessage]] = {}
"""Packet type -> message class, for every session message (the registry)."""

_M = TypeVar("_M", bound=type[SessionMessage])


def register(cls: _M) -> _M:
    """Class decorator: add a session message class to :data:`MESSAGES` under its ``ptype``."""
    code = int(cls.ptype)
    if code in MESSAGES:
        raise ValueError(f"packet type {code:#x} registered twice")
    MESSAGES[code] = cls
    return cls


def _check_port(key: str, port: int) -> None:
    if not 1 <= port <= 65535:
        raise FieldOutOfRange(key, port, "[1, 65535]")


@register
@dataclass(frozen=True, slots=True)
class Hello(SessionMessage):
    """HELLO: the client's versions, its fresh nonce and its software name."""

    ptype: ClassVar[PacketType] = PacketType.HELLO
    versions: tuple[int, ...] = SESSION_VERSIONS
    nonce: bytes = b"\0" * NONCE_SIZE
    peer: str = ""

    def header_version(self) -> int:
        # HELLO is sent before a version is agreed: its header names the sender's highest.
        return max(self.versions)

    def body(self) -> dict[str, Any]:
        return {"versions": list(self.versions), "nonce": self.nonce, "peer": self.peer}

    @classmethod
    def from_fields(cls, f: Fields) -> Hello:
        vs = f.list("versions")
        if (
            not vs
            or len(vs) > 64
            or not all(isinstance(v, int) and not isinstance(v, bool) and 0 < v < 256 for v in vs)
        ):
            raise FieldOutOfRange("versions", vs, "1 to 64 versions in [1, 255]")
        return cls(tuple(vs), f.bytes("nonce", NONCE_SIZE), f.str("peer", optional=True))


@register
@dataclass(frozen=True, slots=True)
class Welcome(SessionMessage):
    """WELCOME: the chosen version, the daemon's session id and nonce, whether AUTH is needed.

    v2 adds ``first_index`` (index of the next frame the daemon sends, 0..2**63-1) and
    ``udp_port`` (the daemon's UDP source port; 0 in v1: unknown).
    """

    ptype: ClassVar[PacketType] = PacketType.WELCOME
    version: int
    session_id: bytes
    nonce: bytes
    auth: bool = False
    peer: str = ""
    first_index: int = 0
    udp_port: int = 0

    def body(self) -> dict[str, Any]:
        body: dict[str, Any] = {
            "version": self.version,
            "sid": self.session_id,
            "nonce": self.nonce,
            "auth": self.auth,
            "peer": self.peer,
        }
        if self.version >= 2:
            if not 0 <= self.first_index < 2**63:
                raise FieldOutOfRange("index", self.first_index, "[0, 2**63 - 1]")
            _check_port("udp", self.udp_port)
            body["index"], body["udp"] = self.first_index, self.udp_port
        return body

    @classmethod
    def from_fields(cls, f: Fields) -> Welcome:
        v = f.int("version", 1, 255)
        w = cls(
            v, f.bytes("sid", 8), f.bytes("nonce", NONCE_SIZE), f.bool("auth"), f.str("peer", optional=True)
        )
        if v >= 2:
            w = cls(
                w.version,
                w.session_id,
                w.nonce,
                w.auth,
                w.peer,
                f.int("index", 0, 2**63 - 1),
                f.int("udp", 1, 65535),
            )
        return w


@register
@dataclass(frozen=True, slots=True)
class Auth(SessionMessage):
    """AUTH: the client's proof of the pre-shared key (``auth.handshake_proof``)."""

    ptype: ClassVar[PacketType] = PacketType.AUTH
    proof: bytes

    def body(self) -> dict[str, Any]:
        return {"proof": self.proof}

    @classmethod
    def from_fields(cls, f: Fields) -> Auth:
        return cls(f.bytes("proof", PROOF_SIZE))


@register
@dataclass(frozen=True, slots=True)
class AuthOk(SessionMessage):
    """AUTH_OK: the daemon's proof of the same key (a different role, so not a reflection)."""

    ptype: ClassVar[PacketType] = PacketType.AUTH_OK
    proof: bytes

    def body(self) -> dict[str, Any]:
        return {"proof": self.proof}

    @classmethod
    def from_fields(cls, f: Fields) -> AuthOk:
        return cls(f.bytes("proof", PROOF_SIZE))


@register
@dataclass(frozen=True, slots=True)
class Subscribe(SessionMessage):
    """SUBSCRIBE: send frames over UDP to the client's address at ``udp_port``.

    ``ext`` names the optional frame parts this client decodes (``"eyes"``,
    ``"pose_unsure"``: :data:`protocol.frame.EXTENSIONS`). The key is left out
    when empty, so a client that knows none sends what clients always sent;
    names the daemon does not know are ignored, so clients may ask for parts
    that later versions add.
    """

    ptype: ClassVar[PacketType] = PacketType.SUBSCRIBE
    udp_port: int
    ext: tuple[str, ...] = ()

    def body(self) -> dict[str, Any]:
        _check_port("udp_port", self.udp_port)
        _check_ext(self.ext)
        out: dict[str, Any] = {"port": self.udp_port}
        if self.ext:
            out["ext"] = list(self.ext)
        return out

    @classmethod
    def from_fields(cls, f: Fields) -> Subscribe:
        port = f.int("port", 1, 65535)
        ext = f.list("ext", optional=True)
        if ext is None:
            return cls(port)
        _check_ext(ext)
        return cls(port, tuple(ext))


MAX_EXT = 16
MAX_EXT_NAME = 32


def _check_ext(ext) -> None:
    if len(ext) > MAX_EXT or not all(isinstance(e, str) and 0 < len(e) <= MAX_EXT_NAME for e in ext):
        raise FieldOutOfRange("ext", ext, f"at most {MAX_EXT} names of 1 to {MAX_EXT_NAME} characters")


@register
@dataclass(frozen=True, slots=True)
class Unsubscribe(SessionMessage):
    """UNSUBSCRIBE: stop sending this client frames."""

    ptype: ClassVar[PacketType] = PacketType.UNSUBSCRIBE


@register
@dataclass(frozen=True, slots=True)
class Recalibrate(SessionMessage):
    """RECALIBRATE: ask the daemon to calibrate again (a new epoch)."""

    ptype: ClassVar[PacketType] = PacketType.RECALIBRATE


@register
@dataclass(frozen=True, slots=True)
class StatusRequest(SessionMessage):
    """STATUS_REQUEST: ask for a STATUS."""

    ptype: ClassVar[PacketType] = PacketType.STATUS_REQUEST


@register
@dataclass(frozen=True, slots=True)
class Status(SessionMessage):
    """Daemon status: a map of str keys to numbers, strings, booleans or nested maps."""

    ptype: ClassVar[PacketType] = PacketType.STATUS
    fields: dict = field(default_factory=dict)

    def body(self) -> dict[str, Any]:
        return {"fields": self.fields}

    @classmethod
    def from_fields(cls, f: Fields) -> Status:
        return cls(f.map("fields"))


@register
@dataclass(frozen=True, slots=True)
class Bye(SessionMessage):
    """BYE: either side is closing the session, with a reason for the log."""

    ptype: ClassVar[PacketType] = PacketType.BYE
    reason: str = ""

    def body(self) -> dict[str, Any]:
        return {"reason": self.reason}

    @classmethod
    def from_fields(cls, f: Fields) -> Bye:
        return cls(f.str("reason", 1024, optional=True))


@register
@dataclass(frozen=True, slots=True)
class Error(SessionMessage):
    """ERROR: a refusal (``code``, an :class:`ErrorCode`) and a line saying why; the sender closes."""

    ptype: ClassVar[PacketType] = PacketType.ERROR
    code: int
    reason: str

    def body(self) -> dict[str, Any]:
        return {"code": int(self.code), "reason": self.reason}

    @classmethod
    def from_fields(cls, f: Fields) -> Error:
        return cls(f.int("code", 0, 65535), f.str("reason", 1024))


def encode_session(m: SessionMessage) -> bytes:
    """The packet bytes (header and body) of one session message."""
    return pack_header(m.ptype, m.header_version()) + pack_body(m.body())


def decode_session(data: bytes, ptype: int, version: int = CURRENT_VERSION) -> SessionMessage:
    """Decode a session packet whose header (``ptype``) was already checked; raises ProtocolError."""
    cls = MESSAGES[ptype]  # parse_header only lets known types through
    what = cls.ptype.name.lower() + " message"
    return cls.from_fields(Fields(unpack_body(data[3:], what), what))


def negotiate(ours: Iterable[int], theirs: Iterable[int]) -> int:
    """Highest version both peers support; :class:`VersionMismatch` when none."""
    ours, theirs = tuple(ours), tuple(theirs)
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

    def __init__(self, max_size: int = MAX_MESSAGE_SIZE) -> None:
        self.max_size = max_size
        self._buf = bytearray()

    def feed(self, data: bytes, max_messages: int | None = None) -> list[bytes]:
        """Whole messages completed by ``data``, at most ``max_messages`` of them (the rest
        stay buffered, so a caller with a budget does no work beyond it)."""
        buf = self._buf
        buf += data
        out: list[bytes] = []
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
            out.append(bytes(buf[pos + LENGTH.size : pos + LENGTH.size + n]))
            pos += LENGTH.size + n
        if pos:
            del buf[:pos]  # once per feed: a batch of thousands costs one move, not thousands
        return out

    @property
    def buffered(self) -> int:
        """Bytes of an incomplete message held."""
        return len(self._buf)
