"""The one exception family the protocol raises.

Every failure to decode bytes is a :class:`ProtocolError` (a ``ValueError``),
and each subclass carries the offending value so callers can count rejections
by reason and tests can assert the message.
"""

from __future__ import annotations

SHORT = 80  # characters of a peer- or file-supplied value quoted in any message


def shorten(value: object, limit: int = SHORT) -> str:
    """A one-line, printable, bounded ``repr`` of ``value`` for messages and logs.

    Peers and files choose these values: quoting them whole would let one hostile
    message write kilobytes into a log (or a newline that forges a log line).
    """
    size = ""
    if isinstance(value, (bytes, bytearray, memoryview)) and len(value) > limit:
        size, value = f" ({len(value)} bytes)", bytes(value[:limit])
    elif isinstance(value, str) and len(value) > limit:
        size, value = f" ({len(value)} characters)", value[:limit]
    try:
        text = repr(value)
    except Exception:  # e.g. an int too long to print
        text = f"<{type(value).__name__}>"
    text = "".join(c if c.isprintable() else "?" for c in text)
    if len(text) > limit:
        size = size or f" ({len(text)} characters)"
        text = text[: limit - 3] + "..."
    return text + size


class ProtocolError(ValueError):
    """Root of every protocol failure. ``reason`` is a short stable key for counters."""

    reason = "protocol"


class BadMagic(ProtocolError):
    """A packet's first byte is not 0xFC: not a facecast packet."""

    reason = "bad_magic"

    def __init__(self, value: bytes, expected: bytes):
        self.value = value
        super().__init__(f"bad magic {shorten(value)}: expected {expected!r} (not a facecast packet)")


class UnsupportedVersion(ProtocolError):
    """A packet of a protocol version this side does not decode."""

    reason = "bad_version"

    def __init__(self, value: int, supported: tuple[int, ...]):
        self.value = value
        self.supported = supported
        super().__init__(
            f"unsupported protocol version {value}: this side speaks "
            f"{', '.join(map(str, supported))}; upgrade the older peer"
        )


class UnknownPacketType(ProtocolError):
    """A header's type byte names no packet type."""

    reason = "bad_type"

    def __init__(self, value: int):
        self.value = value
        super().__init__(f"unknown packet type 0x{value:02x}")


class Truncated(ProtocolError):
    """Fewer bytes than ``what`` needs (``needed``, ``got``)."""

    reason = "truncated"

    def __init__(self, what: str, needed: int, got: int):
        self.what, self.needed, self.got = what, needed, got
        super().__init__(f"truncated {what}: needs {needed} bytes, got {got}")


class TrailingBytes(ProtocolError):
    """``extra`` bytes left after a complete ``what``."""

    reason = "trailing"

    def __init__(self, what: str, extra: int):
        self.what, self.extra = what, extra
        super().__init__(f"{extra} trailing byte(s) after {what}")


class FieldOutOfRange(ProtocolError):
    """A field's value outside what the layout allows (``field``, ``value``, ``allowed``)."""

    reason = "out_of_range"

    def __init__(self, field: str, value: object, allowed: str):
        self.field, self.value, self.allowed = field, value, allowed
        super().__init__(f"field {field} = {shorten(value)} out of range: {allowed}")


class MalformedBody(ProtocolError):
    """A msgpack body that does not decode or lacks what ``what`` needs."""

    reason = "malformed_body"

    def __init__(self, what: str, detail: str):
        self.what, self.detail = what, detail
        super().__init__(f"malformed {what}: {shorten(detail, 200)[1:-1]}")


class MessageTooLarge(ProtocolError):
    """A session message longer than the limit (``value`` bytes, ``limit``)."""

    reason = "too_large"

    def __init__(self, size: int, limit: int):
        self.value, self.limit = size, limit
        super().__init__(f"message of {size} bytes exceeds the limit of {limit} bytes")


class VersionMismatch(ProtocolError):
    """The two peers' session versions have none in common."""

    reason = "version_mismatch"

    def __init__(self, ours: tuple[int, ...], theirs: tuple[int, ...]):
        self.ours, self.theirs = ours, theirs
        super().__init__(
            f"no protocol version in common: we speak {list(ours)}, the peer speaks "
            f"{list(theirs)}; install matching facecast versions on both machines"
        )


class AuthError(ProtocolError):
    """Root of the authentication failures (a session key is in force)."""

    reason = "auth"


class BadTag(AuthError):
    """A frame's authentication tag does not verify (wrong key or forged)."""

    reason = "bad_tag"

    def __init__(self, seq: int):
        self.value = seq
        super().__init__(f"authentication tag of frame {seq} does not verify (wrong key or forged)")


class MissingTag(AuthError):
    """A frame without an authentication tag on a session that requires one."""

    reason = "missing_tag"

    def __init__(self, seq: int):
        self.value = seq
        super().__init__(f"frame {seq} carries no authentication tag but the session requires one")


class Replay(AuthError):
    """A frame whose sequence index was already accepted."""

    reason = "replay"

    def __init__(self, index: int):
        self.value = index
        super().__init__(f"frame with sequence index {index} was already accepted (replay)")


class StreamTruncated(ProtocolError):
    """A stream file ended inside a record; every complete record before it was delivered."""

    reason = "stream_truncated"

    def __init__(self, offset: int, needed: int, got: int, records: int):
        self.offset, self.needed, self.got, self.records = offset, needed, got, records
        super().__init__(
            f"stream truncated at byte {offset}: record needs {needed} bytes, only {got} "
            f"present; the {records} complete record(s) before it were kept"
        )
