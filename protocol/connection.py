"""One TCP session, sans-I/O, for either role: bytes in, events or actions out.

Both ends of the session in ``session.py`` run here, with no socket and no
clock (the caller passes ``now``), so every path is testable in memory and the
daemon, the animation client, the tests and the benchmarks share one
handshake::

    ClientSession                                ServerSession
    start()        -> HELLO                  ->  feed(): negotiate the version
                   <- WELCOME                <-  Send(Welcome)
    receive_data() -> AUTH (with a key)      ->  feed(): check the client's proof
    (check the daemon's proof)               <-  Send(AuthOk), Established(key)
                   -> Ready(frame_key, ...)
    subscribe(), request_status(), recalibrate(), close()  ->  SubscribeTo, ...

:class:`ServerSession` returns *actions* for the daemon's I/O layer
(``tracker_server.daemon.session_server``) to carry out; anything a client
gets wrong ends the session with ``Send(Error(...))`` then ``Close(reason)``,
where ``reason`` is a short stable key the daemon counts.

:class:`ClientSession` returns *events* (dataclasses below) and queues the
bytes to send (:meth:`ClientSession.data_to_send`). Anything the daemon gets
wrong in the handshake (a wrong version, a wrong proof, garbage, an oversize
message) is one :class:`Failed` event with a one-line message; no exception
escapes for any input.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from .auth import derive_connection_key, handshake_proof, verify_proof
from .calibration import CalibrationPacket
from .errors import MessageTooLarge, ProtocolError, VersionMismatch, shorten
from .frame import EXTENSIONS, extension_bits
from .packets import decode, encode
from .session import (
    MAX_MESSAGE_SIZE,
    NONCE_SIZE,
    Auth,
    AuthOk,
    Bye,
    Error,
    ErrorCode,
    Hello,
    MessageReader,
    Recalibrate,
    SessionMessage,
    Status,
    StatusRequest,
    Subscribe,
    Unsubscribe,
    Welcome,
    frame_message,
    negotiate,
)
from .wire import SESSION_VERSIONS, PacketType

_CALIBRATION = int(PacketType.CALIBRATION)

# =========================================================================== server side
# --------------------------------------------------------------------------- actions


@dataclass(frozen=True, slots=True)
class Send:
    """Send ``message`` (a session message or a CalibrationPacket) to the client."""

    message: object


@dataclass(frozen=True, slots=True)
class Close:
    """Close the connection; ``reason`` is a counter key ("bye", "bad_message", "auth_failed", ...)."""

    reason: str
    detail: str = ""


@dataclass(frozen=True, slots=True)
class Established:
    """The handshake completed: send the calibration if there is one.

    ``frame_key`` is this connection's frame key (v2) when the daemon has a key.
    """

    version: int
    frame_key: bytes | None = None


@dataclass(frozen=True, slots=True)
class SubscribeTo:
    """Send frames over UDP to the client's address at ``udp_port``.

    ``extensions`` are the FrameFlag bits of the optional frame parts the client
    asked for by name and this protocol knows (the others are left out of its frames).
    """

    udp_port: int
    extensions: int = 0


@dataclass(frozen=True, slots=True)
class UnsubscribeAll:
    """Stop sending this client frames."""


@dataclass(frozen=True, slots=True)
class RecalibrationRequested:
    """The client asked for a new calibration."""


@dataclass(frozen=True, slots=True)
class StatusRequested:
    """The client asked for the daemon's status."""


Action = Send | Close | Established | SubscribeTo | UnsubscribeAll | RecalibrationRequested | StatusRequested

HELLO, AUTH, READY, CLOSED = "hello", "auth", "ready", "closed"


class ServerSession:
    """Handshake and request handling for one TCP client.

    Parameters
    ----------
    session_id : bytes
        The daemon run's 8-byte session id.
    server_nonce : bytes
        16 fresh random bytes for this connection.
    psk : bytes or None
        Pre-shared key; when set the client must prove it before anything else.
    versions : tuple of int
        Protocol versions the daemon speaks.
    peer : str
        Software name sent in WELCOME.
    frame_index : callable () -> int
        The daemon's frame counter (index of the next frame it sends), put in WELCOME.
    udp_port : int
        The daemon's UDP port, put in WELCOME (frames come only from it).
    max_messages_per_second : int
        Messages (not reads: one read may carry thousands) a client may send per
        second; more ends the session as ``flooding`` before they are handled.
    """

    def __init__(
        self,
        session_id: bytes,
        server_nonce: bytes,
        *,
        psk: bytes | None = None,
        versions: Iterable[int] = SESSION_VERSIONS,
        peer: str = "",
        frame_index: Callable[[], int] = lambda: 0,
        udp_port: int = 1,
        max_messages_per_second: int = 100,
    ) -> None:
        self.session_id = session_id
        self.frame_index = frame_index
        self.udp_port = udp_port
        self.max_rate = max_messages_per_second
        self._rate_start: float | None = None
        self._rate_count = 0
        self.first_index = 0
        self.server_nonce = server_nonce
        self.psk = psk
        self.versions = tuple(versions)
        self.peer_software = peer
        self.phase = HELLO
        self.version: int | None = None
        self.client_nonce: bytes | None = None
        self.client_software = ""
        self._reader = MessageReader()
        self.messages = 0

    @property
    def established(self) -> bool:
        """True once the handshake completed (and until the session closes)."""
        return self.phase == READY

    @property
    def closed(self) -> bool:
        """True once the session ended (any further input is ignored)."""
        return self.phase == CLOSED

    @property
    def buffered(self) -> int:
        """Bytes of an incomplete message held (the I/O layer times these out)."""
        return self._reader.buffered

    # ------------------------------------------------------------------ input

    def feed(self, data: bytes, now: float | None = None) -> list[Action]:
        """Consume bytes from the client; return the actions they cause, in order.

        ``now`` (seconds, any monotonic clock) drives the message-rate limit; without
        it there is no limit (the I/O layer always passes its clock).
        """
        if self.phase == CLOSED:
            return []
        budget: int | None
        if now is None:
            budget = None
        else:
            if self._rate_start is None or now - self._rate_start >= 1.0:
                self._rate_start, self._rate_count = now, 0
            budget = max(self.max_rate - self._rate_count, 0) + 1
        try:
            # One more than the budget: enough to know it is exceeded, and no more work.
            chunks = self._reader.feed(data, budget)
        except MessageTooLarge as e:
            return self.fail(
                ErrorCode.BAD_MESSAGE,
                f"{e}; the daemon accepts messages up to {self._reader.max_size} bytes",
                "too_large",
            )
        except ProtocolError as e:
            return self.fail(ErrorCode.BAD_MESSAGE, str(e), "bad_message")
        out: list[Action] = []
        self._rate_count += len(chunks)
        if budget is not None and self._rate_count > self.max_rate:
            # Checked before any of them is handled: a batch of thousands in one write
            # costs the daemon one decision, not thousands of replies.
            return self.fail(
                ErrorCode.BAD_MESSAGE,
                f"more than {self.max_rate} messages in a second; slow down",
                "flooding",
            )
        for chunk in chunks:
            try:
                msg = decode(chunk)
            except ProtocolError as e:
                out += self.fail(ErrorCode.BAD_MESSAGE, f"undecodable message: {e}", "bad_message")
                break
            out += self.receive(msg)
            if self.phase == CLOSED:
                break
        return out

    def receive(self, msg: object) -> list[Action]:
        """Handle one decoded message."""
        if self.phase == CLOSED:
            return []
        self.messages += 1
        if isinstance(msg, Bye):
            self.phase = CLOSED
            return [UnsubscribeAll(), Close("bye", msg.reason)]
        if self.phase == HELLO:
            return self._on_hello(msg)
        if self.phase == AUTH:
            return self._on_auth(msg)
        match msg:
            case Subscribe(udp_port=port, ext=ext):
                return [SubscribeTo(port, extension_bits(ext))]
            case Unsubscribe():
                return [UnsubscribeAll(), StatusRequested()]
            case Recalibrate():
                return [RecalibrationRequested(), StatusRequested()]
            case StatusRequest():
                return [StatusRequested()]
        return self.fail(
            ErrorCode.UNEXPECTED,
            f"unexpected {type(msg).__name__} message from a client after the "
            "handshake; clients send subscribe, unsubscribe, recalibrate, "
            "status_request or bye",
            "unexpected",
        )

    def timed_out(self, what: str) -> list[Action]:
        """The I/O layer's deadline for ``what`` passed (e.g. "handshake")."""
        if self.phase == CLOSED:
            return []
        return self.fail(ErrorCode.TIMEOUT, f"{what} not completed in time; closing", f"{what}_timeout")

    def shutdown(self, reason: str) -> list[Action]:
        """The daemon is stopping: say bye to the client and close."""
        if self.phase == CLOSED:
            return []
        self.phase = CLOSED
        return [Send(Bye(reason)), Close("shutdown", reason)]

    def fail(self, code: ErrorCode, reason: str, counter: str) -> list[Action]:
        """End the session: an ERROR with ``reason`` to the client, then close as ``counter``."""
        self.phase = CLOSED
        return [Send(Error(code, reason[:1000])), UnsubscribeAll(), Close(counter, reason)]

    _fail = fail  # the name the daemon's I/O layer calls

    # ------------------------------------------------------------------ handshake

    def _on_hello(self, msg: object) -> list[Action]:
        if not isinstance(msg, Hello):
            return self.fail(
                ErrorCode.UNEXPECTED, f"expected a hello message first, got {type(msg).__name__}", "bad_hello"
            )
        try:
            self.version = negotiate(self.versions, msg.versions)
        except VersionMismatch as e:
            return self.fail(ErrorCode.VERSION_MISMATCH, str(e), "version_mismatch")
        self.client_nonce = msg.nonce
        self.client_software = msg.peer
        self.first_index = self.frame_index()
        welcome = Welcome(
            self.version,
            self.session_id,
            self.server_nonce,
            auth=self.psk is not None,
            peer=self.peer_software,
            first_index=self.first_index,
            udp_port=self.udp_port,
        )
        if self.psk is None:
            self.phase = READY
            return [Send(welcome), Established(self.version)]
        self.phase = AUTH
        return [Send(welcome)]

    def _proof(self, role: str) -> bytes:
        assert self.psk is not None and self.client_nonce is not None and self.version
        return handshake_proof(
            self.psk,
            role,
            self.client_nonce,
            self.server_nonce,
            self.session_id,
            version=self.version,
            first_index=self.first_index,
            udp_port=self.udp_port,
        )

    def _on_auth(self, msg: object) -> list[Action]:
        if not isinstance(msg, Auth):
            return self.fail(
                ErrorCode.AUTH_REQUIRED,
                "this daemon requires the pre-shared key: send an auth message "
                "after welcome (animation client: --psk-file)",
                "auth_required",
            )
        if not verify_proof(self._proof("client"), msg.proof):
            return self.fail(
                ErrorCode.AUTH_FAILED,
                "wrong pre-shared key: the proof does not verify; use the same key file on both machines",
                "auth_failed",
            )
        assert self.psk is not None and self.client_nonce is not None and self.version
        self.phase = READY
        key = derive_connection_key(self.psk, self.session_id, self.client_nonce, self.server_nonce)
        return [Send(AuthOk(self._proof("server"))), Established(self.version, key)]


# =========================================================================== client side
# --------------------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class Ready:
    """The handshake completed: requests may be sent, frames may be subscribed to.

    Attributes
    ----------
    version : int
        The negotiated protocol version.
    session_id : bytes
        The daemon run's 8-byte session id.
    frame_key : bytes or None
        This connection's frame key (v2, with a key), for ``FrameReceiver.set_session``.
    first_index : int
        Index of the next frame the daemon sends (WELCOME's frame counter).
    udp_port : int
        The daemon's UDP port: frames come only from it.
    peer : str
        The daemon's software name.
    welcome : Welcome
        The daemon's WELCOME as received.
    """

    version: int
    session_id: bytes
    frame_key: bytes | None
    first_index: int
    udp_port: int
    peer: str
    welcome: Welcome


@dataclass(frozen=True, slots=True)
class CalibrationReceived:
    """A calibration push; ``data`` is the packet's bytes, decoded by :meth:`packet`."""

    data: bytes

    def packet(self) -> CalibrationPacket:
        """The decoded calibration; raises ProtocolError when it does not decode."""
        p = decode(self.data)
        if not isinstance(p, CalibrationPacket):
            raise TypeError("not a calibration packet")
        return p


@dataclass(frozen=True, slots=True)
class StatusReceived:
    """The daemon's STATUS map."""

    fields: dict[str, Any]


@dataclass(frozen=True, slots=True)
class ErrorReceived:
    """An ERROR from the daemon in an established session (``code`` an ErrorCode value)."""

    code: int
    reason: str


@dataclass(frozen=True, slots=True)
class Malformed:
    """A message from the daemon in an established session that did not decode (skipped)."""

    detail: str


@dataclass(frozen=True, slots=True)
class Ignored:
    """A well-formed message that has no meaning at this point (e.g. a second WELCOME)."""

    message: SessionMessage


@dataclass(frozen=True, slots=True)
class ByeReceived:
    """The daemon closed the session (``reason`` as it said, may be empty)."""

    reason: str


@dataclass(frozen=True, slots=True)
class Failed:
    """The session cannot go on. One line saying why, and whether trying again may help.

    Attributes
    ----------
    kind : str
        A stable key: "version_mismatch", "auth_failed", "auth_required", "auth_unexpected",
        "bad_proof", "unexpected", "bad_message", "too_large", "refused", "timeout".
    message : str
        One printable line for the user.
    retry : bool
        False when only the user can fix it (versions, keys, a peer that is not a daemon).
    error : Error or None
        The daemon's ERROR, when it sent one.
    """

    kind: str
    message: str
    retry: bool
    error: Error | None = None


Event = (
    Ready | CalibrationReceived | StatusReceived | ErrorReceived | Malformed | Ignored | ByeReceived | Failed
)


def said(text: str) -> str:
    """What a peer said, for a console: one printable line of bounded length."""
    return shorten(text, 200)[1:-1] if text else ""


CLIENT_START, CLIENT_WELCOME, CLIENT_AUTH = "start", "welcome", "auth"


class ClientSession:
    """The client's side of one TCP session with a tracker daemon, sans-I/O.

    Feed the daemon's bytes to :meth:`receive_data` (or decoded messages to
    :meth:`receive`); send whatever :meth:`data_to_send` returns after every call.

    Parameters
    ----------
    nonce : bytes
        16 fresh random bytes for this connection.
    psk : bytes or None
        Pre-shared key; required when the daemon authenticates, refused when it does not.
    versions : tuple of int
        Protocol versions offered in HELLO.
    peer : str
        Software name sent in HELLO.
    handshake_timeout : float or None
        Seconds from :meth:`start` to a completed handshake (see :meth:`check_timeout`).
    max_size : int
        Largest message accepted from the daemon, bytes.
    """

    def __init__(
        self,
        nonce: bytes,
        *,
        psk: bytes | None = None,
        versions: Iterable[int] = SESSION_VERSIONS,
        peer: str = "",
        handshake_timeout: float | None = None,
        max_size: int = MAX_MESSAGE_SIZE,
    ) -> None:
        if len(nonce) != NONCE_SIZE:
            raise ValueError(f"the nonce must be {NONCE_SIZE} bytes")
        self.nonce = nonce
        self.psk = psk
        self.versions = tuple(versions)
        self.peer = peer
        self.handshake_timeout = handshake_timeout
        self.deadline: float | None = None
        self.phase = CLIENT_START
        self.welcome: Welcome | None = None
        self.ready: Ready | None = None
        self.failure: Failed | None = None
        self._reader = MessageReader(max_size)
        self._out = bytearray()

    # ------------------------------------------------------------------ state

    @property
    def established(self) -> bool:
        """True once the handshake completed (and until the session ends)."""
        return self.phase == READY

    @property
    def closed(self) -> bool:
        """True once the session ended: failed, said bye, or closed by :meth:`close`."""
        return self.phase == CLOSED

    @property
    def frame_key(self) -> bytes | None:
        """This connection's frame key (None without a key or before the handshake)."""
        return self.ready.frame_key if self.ready else None

    def data_to_send(self) -> bytes:
        """The bytes queued for the daemon since the last call (length-prefixed messages)."""
        out, self._out = bytes(self._out), bytearray()
        return out

    # ------------------------------------------------------------------ output

    def start(self, now: float = 0.0) -> None:
        """Queue HELLO; the handshake deadline counts from ``now``."""
        if self.phase != CLIENT_START:
            return
        self._queue(Hello(self.versions, self.nonce, self.peer))
        self.phase = CLIENT_WELCOME
        if self.handshake_timeout is not None:
            self.deadline = now + self.handshake_timeout

    def subscribe(self, udp_port: int, ext: tuple[str, ...] = tuple(EXTENSIONS)) -> bool:
        """Ask for frames over UDP to ``udp_port``, with the optional parts named in ``ext``
        (by default every one this protocol decodes); False (nothing sent) before the handshake."""
        return self._request(Subscribe(udp_port, ext))

    def unsubscribe(self) -> bool:
        """Stop the frames; False (nothing sent) before the handshake."""
        return self._request(Unsubscribe())

    def request_status(self) -> bool:
        """Ask for a STATUS; False (nothing sent) before the handshake."""
        return self._request(StatusRequest())

    def recalibrate(self) -> bool:
        """Ask the daemon to calibrate again; False (nothing sent) before the handshake."""
        return self._request(Recalibrate())

    def close(self, reason: str = "client closing") -> None:
        """Queue BYE (unless the session already ended) and end the session."""
        if self.phase not in (CLOSED, CLIENT_START):
            self._queue(Bye(reason))
        self.phase = CLOSED

    def _request(self, message: SessionMessage) -> bool:
        # Only in an established session: a request in the middle of the handshake
        # (before AUTH) would be refused by the daemon as unauthenticated.
        if self.phase != READY:
            return False
        self._queue(message)
        return True

    def _queue(self, message: SessionMessage) -> None:
        self._out += frame_message(encode(message))

    # ------------------------------------------------------------------ input

    def check_timeout(self, now: float) -> list[Event]:
        """A :class:`Failed` event if the handshake deadline passed at ``now``, else nothing."""
        if self.phase in (CLIENT_WELCOME, CLIENT_AUTH) and self.deadline is not None and now >= self.deadline:
            return [self._fail("timeout", "timed out", True)]
        return []

    def receive_data(self, data: bytes, now: float | None = None) -> list[Event]:
        """Consume the daemon's bytes; return the events they cause, in order."""
        if self.phase == CLOSED:
            return []
        if now is not None:
            late = self.check_timeout(now)
            if late:
                return late
        try:
            chunks = self._reader.feed(data)
        except MessageTooLarge as e:
            return [self._fail("too_large", str(e), True)]
        except ProtocolError as e:
            return [self._fail("bad_message", str(e), True)]
        out: list[Event] = []
        for chunk in chunks:
            out += self._receive_packet(chunk)
            if self.phase == CLOSED:
                break
        return out

    def _receive_packet(self, data: bytes) -> list[Event]:
        if self.phase == READY and len(data) >= 3 and data[2] == _CALIBRATION:
            return [CalibrationReceived(data)]  # decoded where it is used
        try:
            msg = decode(data)
        except ProtocolError as e:
            if self.phase == READY:
                return [Malformed(said(str(e)))]
            return [self._fail("bad_message", str(e), True)]
        return self.receive(msg)

    def receive(self, msg: object) -> list[Event]:
        """Handle one decoded message from the daemon."""
        if self.phase == CLOSED:
            return []
        if self.phase == READY:
            return self._on_message(msg)
        if isinstance(msg, Error):
            return [self._refused(msg)]
        if self.phase == CLIENT_WELCOME:
            return self._on_welcome(msg)
        if self.phase == CLIENT_AUTH:
            return self._on_auth_ok(msg)
        return [
            self._fail("unexpected", f"the daemon sent {type(msg).__name__} before HELLO was sent", False)
        ]

    def _on_message(self, msg: object) -> list[Event]:
        if isinstance(msg, CalibrationPacket):
            return [CalibrationReceived(encode(msg))]
        if isinstance(msg, Status):
            return [StatusReceived(msg.fields)]
        if isinstance(msg, Bye):
            self.phase = CLOSED
            return [ByeReceived(msg.reason)]
        if isinstance(msg, Error):
            return [ErrorReceived(msg.code, msg.reason)]
        assert isinstance(msg, SessionMessage)
        return [Ignored(msg)]

    def _on_welcome(self, msg: object) -> list[Event]:
        if not isinstance(msg, Welcome):
            return [
                self._fail(
                    "unexpected", f"the daemon answered HELLO with {type(msg).__name__}, not WELCOME", False
                )
            ]
        try:
            negotiate(self.versions, (msg.version,))
        except VersionMismatch as e:
            return [
                self._fail("version_mismatch", f"the daemon chose protocol version {msg.version}: {e}", False)
            ]
        self.welcome = msg
        if not msg.auth:
            if self.psk is not None:
                return [
                    self._fail(
                        "auth_unexpected",
                        "--psk-file was given but the daemon does "
                        "not authenticate: enable authentication on the daemon or "
                        "drop --psk-file",
                        False,
                    )
                ]
            return [self._established(None)]
        if self.psk is None:
            return [
                self._fail(
                    "auth_required",
                    "the daemon requires authentication: pass --psk-file FILE with its pre-shared key",
                    False,
                )
            ]
        self._queue(Auth(self._proof("client")))
        self.phase = CLIENT_AUTH
        return []

    def _on_auth_ok(self, msg: object) -> list[Event]:
        w = self.welcome
        assert w is not None and self.psk is not None
        if not isinstance(msg, AuthOk) or not verify_proof(self._proof("server"), msg.proof):
            return [
                self._fail(
                    "bad_proof",
                    "the daemon's proof of the key is wrong: it does not "
                    "hold this pre-shared key (wrong --psk-file, or not our daemon)",
                    False,
                )
            ]
        return [self._established(derive_connection_key(self.psk, w.session_id, self.nonce, w.nonce))]

    def _proof(self, role: str) -> bytes:
        w = self.welcome
        assert w is not None and self.psk is not None
        return handshake_proof(
            self.psk,
            role,
            self.nonce,
            w.nonce,
            w.session_id,
            version=w.version,
            first_index=w.first_index,
            udp_port=w.udp_port,
        )

    def _established(self, key: bytes | None) -> Ready:
        w = self.welcome
        assert w is not None
        self.phase = READY
        self.deadline = None
        self.ready = Ready(w.version, w.session_id, key, w.first_index, w.udp_port, w.peer, w)
        return self.ready

    def _refused(self, msg: Error) -> Failed:
        code = msg.code
        if code == ErrorCode.VERSION_MISMATCH:
            return self._fail(
                "version_mismatch",
                f"the daemon speaks another protocol version: {said(msg.reason)}",
                False,
                msg,
            )
        if code == ErrorCode.AUTH_FAILED:
            return self._fail(
                "auth_failed",
                "authentication failed: the --psk-file key does not match the daemon's",
                False,
                msg,
            )
        if code == ErrorCode.AUTH_REQUIRED:
            return self._fail(
                "auth_required", "the daemon requires authentication: pass --psk-file FILE", False, msg
            )
        # Busy, timeouts, internal errors: worth retrying.
        return self._fail("refused", f"daemon error {code}: {said(msg.reason)}", True, msg)

    def _fail(self, kind: str, message: str, retry: bool, error: Error | None = None) -> Failed:
        self.phase = CLOSED
        self.failure = Failed(kind, message, retry, error)
        return self.failure
