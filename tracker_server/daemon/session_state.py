"""One client's TCP session on the daemon side, sans-I/O: bytes in, actions out.

:class:`ServerSession` de-frames the client's bytes (``protocol.MessageReader``),
decodes each message and runs the handshake::

    HELLO -> WELCOME (version negotiated) [-> AUTH -> AUTH_OK] -> established

then serves SUBSCRIBE, UNSUBSCRIBE, RECALIBRATE, STATUS_REQUEST and BYE. It
returns *actions* for the I/O layer (``session_server``) to carry out; it never
touches a socket or a clock, so every path is testable directly.

Anything a client gets wrong ends the session with ``Send(Error(...))`` then
``Close(reason)``, where ``reason`` is a short stable key the daemon counts.
"""

from __future__ import annotations

from dataclasses import dataclass

import protocol
from protocol import (Auth, Bye, Error, ErrorCode, Hello, MessageReader, ProtocolError,
                      Recalibrate, StatusRequest, Subscribe, Unsubscribe, Welcome)
from protocol.auth import derive_connection_key, handshake_proof, verify_proof
from protocol.errors import MessageTooLarge, VersionMismatch

# --------------------------------------------------------------------------- actions


@dataclass(frozen=True, slots=True)
class Send:
    message: object          # a session message or a CalibrationPacket


@dataclass(frozen=True, slots=True)
class Close:
    reason: str              # counter key: "bye", "bad_message", "auth_failed", ...
    detail: str = ""


@dataclass(frozen=True, slots=True)
class Established:
    version: int             # the handshake completed: send the calibration if there is one
    frame_key: bytes | None = None   # with a key: this connection's frame key (v2)


@dataclass(frozen=True, slots=True)
class SubscribeTo:
    udp_port: int


@dataclass(frozen=True, slots=True)
class UnsubscribeAll:
    pass


@dataclass(frozen=True, slots=True)
class RecalibrationRequested:
    pass


@dataclass(frozen=True, slots=True)
class StatusRequested:
    pass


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

    def __init__(self, session_id: bytes, server_nonce: bytes, *, psk: bytes | None = None,
                 versions=protocol.SESSION_VERSIONS, peer: str = "", frame_index=lambda: 0,
                 udp_port: int = 1, max_messages_per_second: int = 100):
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
        return self.phase == READY

    @property
    def closed(self) -> bool:
        return self.phase == CLOSED

    @property
    def buffered(self) -> int:
        """Bytes of an incomplete message held (the I/O layer times these out)."""
        return self._reader.buffered

    # ------------------------------------------------------------------ input

    def feed(self, data: bytes, now: float | None = None) -> list:
        """Consume bytes from the client; return the actions they cause, in order.

        ``now`` (seconds, any monotonic clock) drives the message-rate limit; without
        it there is no limit (the I/O layer always passes its clock).
        """
        if self.phase == CLOSED:
            return []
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
            return self._fail(ErrorCode.BAD_MESSAGE, f"{e}; the daemon accepts messages up to "
                              f"{self._reader.max_size} bytes", "too_large")
        except ProtocolError as e:
            return self._fail(ErrorCode.BAD_MESSAGE, str(e), "bad_message")
        out: list = []
        self._rate_count += len(chunks)
        if budget is not None and self._rate_count > self.max_rate:
            # Checked before any of them is handled: a batch of thousands in one write
            # costs the daemon one decision, not thousands of replies.
            return self._fail(ErrorCode.BAD_MESSAGE,
                              f"more than {self.max_rate} messages in a second; slow down",
                              "flooding")
        for chunk in chunks:
            try:
                msg = protocol.decode(chunk)
            except ProtocolError as e:
                out += self._fail(ErrorCode.BAD_MESSAGE, f"undecodable message: {e}",
                                  "bad_message")
                break
            out += self.receive(msg)
            if self.phase == CLOSED:
                break
        return out

    def receive(self, msg) -> list:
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
            case Subscribe(udp_port=port):
                return [SubscribeTo(port)]
            case Unsubscribe():
                return [UnsubscribeAll(), StatusRequested()]
            case Recalibrate():
                return [RecalibrationRequested(), StatusRequested()]
            case StatusRequest():
                return [StatusRequested()]
        return self._fail(ErrorCode.UNEXPECTED,
                          f"unexpected {type(msg).__name__} message from a client after the "
                          "handshake; clients send subscribe, unsubscribe, recalibrate, "
                          "status_request or bye", "unexpected")

    def timed_out(self, what: str) -> list:
        """The I/O layer's deadline for ``what`` passed (e.g. "handshake")."""
        if self.phase == CLOSED:
            return []
        return self._fail(ErrorCode.TIMEOUT, f"{what} not completed in time; closing",
                          f"{what}_timeout")

    def shutdown(self, reason: str) -> list:
        if self.phase == CLOSED:
            return []
        self.phase = CLOSED
        return [Send(Bye(reason)), Close("shutdown", reason)]

    # ------------------------------------------------------------------ handshake

    def _on_hello(self, msg) -> list:
        if not isinstance(msg, Hello):
            return self._fail(ErrorCode.UNEXPECTED,
                              f"expected a hello message first, got {type(msg).__name__}",
                              "bad_hello")
        try:
            self.version = protocol.negotiate(self.versions, msg.versions)
        except VersionMismatch as e:
            return self._fail(ErrorCode.VERSION_MISMATCH, str(e), "version_mismatch")
        self.client_nonce = msg.nonce
        self.client_software = msg.peer
        self.first_index = self.frame_index()
        welcome = Welcome(self.version, self.session_id, self.server_nonce,
                          auth=self.psk is not None, peer=self.peer_software,
                          first_index=self.first_index, udp_port=self.udp_port)
        if self.psk is None:
            self.phase = READY
            return [Send(welcome), Established(self.version)]
        self.phase = AUTH
        return [Send(welcome)]

    def _proof(self, role: str) -> bytes:
        return handshake_proof(self.psk, role, self.client_nonce, self.server_nonce,
                               self.session_id, version=self.version,
                               first_index=self.first_index, udp_port=self.udp_port)

    def _on_auth(self, msg) -> list:
        if not isinstance(msg, Auth):
            return self._fail(ErrorCode.AUTH_REQUIRED,
                              "this daemon requires the pre-shared key: send an auth message "
                              "after welcome (animation client: --psk-file)", "auth_required")
        if not verify_proof(self._proof("client"), msg.proof):
            return self._fail(ErrorCode.AUTH_FAILED,
                              "wrong pre-shared key: the proof does not verify; use the same "
                              "key file on both machines", "auth_failed")
        self.phase = READY
        key = derive_connection_key(self.psk, self.session_id, self.client_nonce,
                                    self.server_nonce)
        return [Send(protocol.AuthOk(self._proof("server"))), Established(self.version, key)]

    def _fail(self, code: ErrorCode, reason: str, counter: str) -> list:
        self.phase = CLOSED
        return [Send(Error(code, reason[:1000])), UnsubscribeAll(), Close(counter, reason)]
