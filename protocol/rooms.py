"""Rooms: facecast streams fanned out through a NATS broker, the sans-I/O part.

A *room* is a NATS subject space that any number of performers (tracker
daemons) publish into and any number of viewers subscribe to. The frame
packets travel unchanged: the payload of a frame message is exactly the packet
the daemon records (signed, with a key, over the 64-bit index with sequence
base 0), so a viewer with the key verifies every frame end to end and the
broker, which does not hold the key, cannot forge, alter or replay one.

Subjects (``ROOM`` and ``PERFORMER`` are names of 1..64 characters from
``[A-Za-z0-9_-]``)::

    facecast.ROOM.f.PERFORMER   frame packets, one per message
    facecast.ROOM.c.PERFORMER   calibration pushes, on every (re-)calibration
    facecast.ROOM.q.PERFORMER   calibration requests (request-reply): the current one, now
    facecast.ROOM.who           roll call: every performer in the room replies its name

Calibration request (a late joiner, a reconnect): the payload is a 16-byte
nonce (empty without a key). The reply's payload is the CALIBRATION packet
(empty when the daemon is not calibrated yet) with headers

    Facecast-Index   decimal: the index of the next frame the performer will publish
    Facecast-Proof   hex: calibration_proof(frame key, nonce, index, packet) (with a key)

Pushes carry the same headers, with an empty nonce. The proof binds the
calibration and the current index to the performer's room key, so a viewer
knows both are the performer's; the nonce makes a reply fresh, so a broker
cannot answer with a calibration of an earlier show. The index lets a viewer
that joins after the 16-bit sequence number wrapped extend it correctly
(:class:`RoomReceiver`), and frames older than it are rejected as replays.

The room key (:func:`derive_room_key`) is derived from the daemon run's stream
key, the room and the performer's name, and signs both the proofs and the
frames published into the room: a reply or a frame relayed under another
name, or into another room, does not verify there, so nobody without the key
can rename or duplicate a performer or take a place on a viewer's screen.

Reply subjects are inboxes (``_INBOX.`` and letters, digits, ``.-_``), never
a room's subjects: a performer answers nowhere else, so a requester cannot
make it publish into subjects the requester may not publish to
(:func:`is_inbox`).
"""

from __future__ import annotations

import hashlib
import hmac
import re
from dataclasses import dataclass
from urllib.parse import unquote, urlsplit

from .auth import INDEX
from .receiver import FrameReceiver

PREFIX = "facecast"
NONCE_SIZE = 16
PROOF_LABEL = b"facecast v2 room calibration\0"
ROOM_KEY_LABEL = b"facecast v2 room key\0"
INBOX_RE = re.compile(r"_INBOX\.[A-Za-z0-9_.-]{1,200}")
HDR_INDEX = "Facecast-Index"
HDR_PROOF = "Facecast-Proof"
NAME_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")
SCHEMES = ("nats", "tls")
DEFAULT_PORT = 4222


class RoomError(ValueError):
    """A room URL, name or credential that cannot be used; the message says what to give."""


def check_name(kind: str, name: str) -> str:
    """``name`` when it is a valid room or performer name (``kind`` says which), else RoomError."""
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise RoomError(
            f"{kind} name {name!r}: use 1 to 64 letters, digits, '-' or '_' "
            "(it becomes part of a NATS subject)"
        )
    return name


def frame_subject(room: str, performer: str) -> str:
    """The NATS subject of ``performer``'s frame packets in ``room``."""
    return f"{PREFIX}.{room}.f.{performer}"


def push_subject(room: str, performer: str) -> str:
    """The NATS subject on which ``performer``'s daemon pushes each new calibration."""
    return f"{PREFIX}.{room}.c.{performer}"


def request_subject(room: str, performer: str) -> str:
    """The NATS subject a viewer asks ``performer``'s daemon for its calibration on."""
    return f"{PREFIX}.{room}.q.{performer}"


def roll_subject(room: str) -> str:
    """The NATS subject a viewer asks on who is performing in ``room``."""
    return f"{PREFIX}.{room}.who"


def performer_of(subject: str) -> str | None:
    """The performer named by a frame or push subject (``facecast.ROOM.f.NAME``), else None."""
    parts = subject.split(".")
    if len(parts) == 4 and parts[0] == PREFIX and parts[2] in ("f", "c") and NAME_RE.fullmatch(parts[3]):
        return parts[3]
    return None


def is_inbox(subject: str | None) -> bool:
    """True for a reply subject a performer may answer on: a NATS inbox, nothing else."""
    return subject is not None and INBOX_RE.fullmatch(subject) is not None and ".." not in subject


def derive_room_key(stream_key: bytes, room: str, performer: str) -> bytes:
    """The key of one performer's frames and proofs in one room:
    ``HMAC-SHA256(stream_key, label + len(room) + room + len(performer) + performer)``."""
    r, p = room.encode(), performer.encode()
    if len(r) > 255 or len(p) > 255:
        raise ValueError("room or performer name longer than 255 bytes")
    msg = ROOM_KEY_LABEL + bytes([len(r)]) + r + bytes([len(p)]) + p
    return hmac.new(stream_key, msg, hashlib.sha256).digest()


def calibration_proof(room_key: bytes, nonce: bytes, index: int, packet: bytes) -> bytes:
    """HMAC-SHA256 under the room key over the label, the nonce (length-prefixed), the
    64-bit index and the packet."""
    if len(nonce) > 255:
        raise ValueError("nonce longer than 255 bytes")
    msg = PROOF_LABEL + bytes([len(nonce)]) + nonce + INDEX.pack(index) + packet
    return hmac.new(room_key, msg, hashlib.sha256).digest()


def calibration_headers(room_key: bytes | None, nonce: bytes, index: int, packet: bytes) -> dict:
    """The NATS headers of a calibration message: its frame index and, with a key, the
    proof (:func:`calibration_proof`) of the packet for ``nonce``."""
    h = {HDR_INDEX: str(index)}
    if room_key is not None and packet:
        h[HDR_PROOF] = calibration_proof(room_key, nonce, index, packet).hex()
    return h


class BadProof(RoomError):
    """A room calibration message whose index header or proof is missing or wrong."""


def read_index(headers: dict | None) -> int:
    """The ``Facecast-Index`` header, checked (a broker or a bug could send anything)."""
    text = (headers or {}).get(HDR_INDEX, "")
    if not text.isdigit() or len(text) > 20 or int(text) >= 1 << 64:
        raise BadProof(f"calibration message without a valid {HDR_INDEX} header ({text[:24]!r})")
    return int(text)


def check_proof(room_key: bytes, nonce: bytes, index: int, packet: bytes, headers: dict | None) -> None:
    """Raise :class:`BadProof` unless the message's proof is right (constant-time compare)."""
    got = (headers or {}).get(HDR_PROOF, "")
    try:
        got_b = bytes.fromhex(got)
    except ValueError:
        got_b = b""
    want = calibration_proof(room_key, nonce, index, packet)
    if not hmac.compare_digest(want, got_b):
        raise BadProof(
            "calibration proof is missing or wrong: the message was not signed with "
            "this key for this room and performer (wrong --psk-file, altered on the way, "
            "or relayed under another name)"
        )


class TokenBucket:
    """At most ``rate`` events a second, ``burst`` at once (sans-I/O: ``now`` in seconds)."""

    def __init__(self, rate: float, burst: float):
        self.rate, self.burst = float(rate), float(burst)
        self._tokens = float(burst)
        self._at: float | None = None

    def take(self, now: float) -> bool:
        """True (and one token spent) when an event at ``now`` is within the rate."""
        if self._at is not None:
            self._tokens = min(self.burst, self._tokens + (now - self._at) * self.rate)
        self._at = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


class RoomReceiver(FrameReceiver):
    """A FrameReceiver that can start a session at a known index instead of at zero.

    A viewer joining a room mid-show learns the performer's next frame index
    from the (proved) calibration reply. ``expect(session_id, index)`` arms
    that start: the next ``set_session`` of that session begins its sequence
    space there, so 16-bit sequence numbers extend to the daemon's 64-bit
    indices (the tags verify after any number of wraps), and any frame older
    than ``index`` is rejected as a replay.
    """

    def __init__(self, psk: bytes | None = None):
        super().__init__(psk)
        self._expected: tuple[bytes, int] | None = None

    def expect(self, session_id: bytes, index: int) -> None:
        """Start the next set_session of ``session_id`` at frame ``index`` (a calibration's)."""
        self._expected = (session_id, index)

    def set_session(
        self, session_id: bytes, *, key: bytes | None = None, first_index: int | None = None, version: int = 2
    ) -> None:
        """As FrameReceiver.set_session, starting at the index :meth:`expect` gave for this
        session when ``first_index`` is not given."""
        exp = self._expected
        if first_index is None and exp is not None and exp[0] == session_id and exp[1] > 0:
            first_index = exp[1]
        super().set_session(session_id, key=key, first_index=first_index, version=version)


@dataclass(frozen=True)
class RoomUrl:
    """``nats://[USER[:PASSWORD]@]HOST[:PORT]/ROOM[/PERFORMER]`` (``tls://`` for TLS).

    ``performer`` is None for the whole room. ``server`` is the broker URL
    without the path and without credentials (safe to print).
    """

    scheme: str
    host: str
    port: int
    room: str
    performer: str | None = None
    user: str | None = None
    password: str | None = None

    @property
    def server(self) -> str:
        """``SCHEME://HOST:PORT`` of the broker, without credentials (safe to print)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"

    def __str__(self) -> str:
        tail = f"/{self.performer}" if self.performer else ""
        return f"{self.server}/{self.room}{tail}"


def parse_server_url(text: str, what: str = "--publish") -> RoomUrl:
    """A broker URL with no path (or a room path, for the subscriber side)."""
    return _parse(text, what, need_room=False)


def parse_room_url(text: str, what: str = "--connect") -> RoomUrl:
    """A room URL (``nats://HOST:PORT/ROOM[/PERFORMER]``); RoomError naming ``what`` otherwise."""
    return _parse(text, what, need_room=True)


def _parse(text: str, what: str, need_room: bool) -> RoomUrl:
    example = "nats://HOST:4222/ROOM[/PERFORMER]" if need_room else "nats://HOST:4222"
    try:
        u = urlsplit(text)
        port = u.port
    except ValueError as e:
        raise RoomError(f"{what} {_safe(text)!r}: not a NATS URL ({e}); give {example}") from None
    if u.scheme not in SCHEMES:
        raise RoomError(f"{what} {_safe(text)!r}: the scheme must be nats:// (or tls://); give {example}")
    if not u.hostname:
        raise RoomError(f"{what} {_safe(text)!r}: no host; give {example}")
    if port == 0:
        raise RoomError(f"{what} {_safe(text)!r}: port 0 is not a broker's port")
    if u.query or u.fragment:
        raise RoomError(f"{what} {_safe(text)!r}: no ?query or #fragment please; give {example}")
    parts = [p for p in u.path.split("/") if p]
    if need_room:
        if not 1 <= len(parts) <= 2:
            raise RoomError(
                f"{what} {_safe(text)!r}: name the room (and optionally the performer) in the path: {example}"
            )
        room = check_name("room", parts[0])
        performer = check_name("performer", parts[1]) if len(parts) == 2 else None
    else:
        if parts:
            raise RoomError(
                f"{what} {_safe(text)!r}: the broker URL has no path; give the "
                f"room with --room NAME: {example}"
            )
        room, performer = "", None
    user = unquote(u.username) if u.username else None
    password = unquote(u.password) if u.password else None
    return RoomUrl(u.scheme, u.hostname, port or DEFAULT_PORT, room, performer, user, password)


def _safe(text: str) -> str:
    """The URL as typed, with any password replaced (it may end up in a log)."""
    try:
        u = urlsplit(text)
        if u.password:
            return text.replace(":" + u.password + "@", ":***@", 1)
    except ValueError:
        pass
    return text[:200]


# ---------------------------------------------------------------------------- broker credentials


@dataclass(frozen=True)
class NatsCredentials:
    """Broker credentials, already read and checked: at most one kind is set.

    The command lines read them from files (never from the command line, where
    every local user can read them in the process list): facecast_common.cli.
    ``creds_file`` is the path of a checked nsc credentials file, which nats-py
    reads itself.
    """

    user: str | None = None
    password: str | None = None
    token: str | None = None
    creds_file: str | None = None
    nkey_seed: str | None = None


def connect_options(url: RoomUrl, credentials: NatsCredentials | None = None) -> dict:
    """``nats.connect`` keyword arguments for the URL's ``user:password@`` part or ``credentials``."""
    if url.user is not None:
        if url.password is not None:
            return {"user": url.user, "password": url.password}
        return {"token": url.user}  # nats://TOKEN@host, as the NATS tools read it
    c = credentials or NatsCredentials()
    if c.user is not None:
        return {"user": c.user, "password": c.password}
    if c.token is not None:
        return {"token": c.token}
    if c.creds_file is not None:
        return {"user_credentials": c.creds_file}
    if c.nkey_seed is not None:
        return {"nkeys_seed_str": c.nkey_seed}
    return {}


def describe_connect_error(e: BaseException) -> str:
    """A short reason for a failed broker connection (nats-py errors without importing it)."""
    name = type(e).__name__
    text = str(e).strip()
    if text.startswith("nats: "):
        text = text[6:]
    text = text.strip("'\" ")
    low = text.lower()
    if "authorization" in low or "authentication" in low or "permissions" in low:
        return f"the broker refused the credentials ({text})"
    if name == "NoServersError" or "no servers" in low:
        return "no broker answered (connection refused or timed out)"
    if isinstance(e, ConnectionRefusedError):
        return "connection refused"
    if isinstance(e, TimeoutError) or name in ("TimeoutError", "CancelledError"):
        return "timed out"
    if isinstance(e, OSError) and e.strerror:
        return e.strerror
    return text or name
