"""asyncio TCP endpoint: one :class:`ClientConnection` per client, thin over protocol.connection.

The connection owns the socket-level defences; the protocol logic lives in
:class:`~protocol.connection.ServerSession`:

- a handshake deadline, and a deadline for finishing any message once begun,
  so a slow or idle peer cannot hold a slot;
- TCP keep-alive and TCP_USER_TIMEOUT, so a half-open peer (machine gone)
  is noticed without asking clients for heartbeats;
- a write-buffer limit: a peer that stops reading is dropped instead of
  making the daemon buffer for it;
- a message-rate limit (counted in messages, in ServerSession, and in reads here);
- every close is counted by reason (the daemon's ``rejected`` status field);
- log lines about a peer quote its values shortened and are rate-limited per
  peer address (``PeerLog``), so no peer can fill the disk through the log.

Nothing here blocks: writes go to the transport buffer, and pushes to many
clients (calibration, status, bye) never wait for any one of them.
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
from dataclasses import dataclass
from typing import Protocol

import protocol
from protocol import frame_message
from protocol.connection import (
    Close,
    Established,
    RecalibrationRequested,
    Send,
    ServerSession,
    StatusRequested,
    SubscribeTo,
    UnsubscribeAll,
)
from protocol.errors import shorten

log = logging.getLogger("tracker_server.session")


@dataclass(frozen=True)
class Limits:
    max_clients: int = 32  # established sessions
    max_pending: int = 64  # connections still in their handshake
    handshake_timeout: float = 5.0  # seconds from accept to a completed handshake
    message_timeout: float = 10.0  # seconds to finish a message once its first byte arrived
    write_buffer_limit: int = 256 * 1024  # bytes queued for a peer that is not reading
    max_messages_per_second: int = 100
    max_reads_per_second: int = 1000  # reads carrying no whole message cost too
    close_grace: float = 2.0  # seconds a closing connection may take to flush
    log_lines_per_peer: int = 10  # log lines about one peer address per log_window
    log_window: float = 60.0


class PeerLog:
    """Rate-limited log lines per peer address: a hostile peer cannot flood the log.

    At most ``limit`` lines per ``window`` seconds per address; the lines beyond
    are counted and summarised in one line when the next window opens.
    """

    MAX_PEERS = 4096

    def __init__(self, logger: logging.Logger, limit: int, window: float, clock=None):
        self.logger, self.limit, self.window = logger, limit, window
        self.clock = clock or (lambda: asyncio.get_running_loop().time())
        self._peers: dict[str, list] = {}  # address -> [window start, lines, suppressed]

    def log(self, address: str, level: int, fmt: str, *args) -> bool:
        if not self.logger.isEnabledFor(level):
            return False
        now = self.clock()
        st = self._peers.get(address)
        if st is None or now - st[0] >= self.window:
            if st is not None and st[2]:
                self.logger.warning(
                    "%d more log lines about %s suppressed in the last %.0f s", st[2], address, self.window
                )
            if st is None and len(self._peers) >= self.MAX_PEERS:
                self._peers.pop(next(iter(self._peers)))
            st = self._peers[address] = [now, 0, 0]
        if st[1] >= self.limit:
            st[2] += 1
            return False
        st[1] += 1
        self.logger.log(level, fmt, *args)
        return True


def _tune_socket(sock: socket.socket) -> None:
    """No Nagle (small replies), keep-alive and a user time-out against half-open peers."""
    try:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
        for name, value in (
            ("TCP_KEEPIDLE", 10),
            ("TCP_KEEPINTVL", 5),
            ("TCP_KEEPCNT", 3),
            ("TCP_USER_TIMEOUT", 30_000),
        ):
            if hasattr(socket, name):
                sock.setsockopt(socket.IPPROTO_TCP, getattr(socket, name), value)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 64 * 1024)
    except OSError as e:  # not fatal: the deadlines still apply
        log.debug("could not tune a client socket: %s", e)


class Hub(Protocol):
    """What a :class:`ClientConnection` uses of the daemon (``service.Daemon``), on the loop."""

    @property
    def limits(self) -> Limits:
        """The connection limits and deadlines."""

    @property
    def session_id(self) -> bytes:
        """The daemon run's session id (WELCOME)."""

    @property
    def psk(self) -> bytes | None:
        """The pre-shared key clients must prove, if any."""

    @property
    def software(self) -> str:
        """The daemon's software name and version (WELCOME)."""

    @property
    def next_index(self) -> int:
        """Index of the next frame sent (WELCOME's first_index)."""

    @property
    def udp_address(self) -> tuple[str, int]:
        """Where frames come from (WELCOME's udp_port)."""

    @property
    def peer_log(self) -> PeerLog:
        """The rate-limited log about peers."""

    def count(self, reason: str) -> None:
        """Count a close or refusal by reason."""

    def admit(self, conn: ClientConnection) -> bool:
        """Take a new connection, or refuse it (``conn.reject``) and return False."""

    def established(self, conn: ClientConnection) -> None:
        """The handshake completed."""

    def subscribe(self, conn: ClientConnection, udp_port: int, extensions: int = 0) -> None:
        """Send frames to the peer's ``udp_port``, with the optional parts in ``extensions``."""

    def unsubscribe(self, conn: ClientConnection) -> None:
        """Stop sending frames to ``conn``."""

    def remove(self, conn: ClientConnection) -> None:
        """The connection is gone."""

    def request_recalibration(self, conn: ClientConnection) -> None:
        """The client asked for a new calibration."""

    def status_message(self) -> bytes:
        """The framed STATUS answer."""


class ClientConnection(asyncio.Protocol):
    """One TCP client, served for ``hub`` (the daemon)."""

    def __init__(self, hub: Hub):
        self.hub = hub
        self.limits: Limits = hub.limits
        self.transport: asyncio.Transport | None = None
        self.peer: tuple[str, int] = ("?", 0)
        self.session = ServerSession(
            hub.session_id,
            os.urandom(protocol.session.NONCE_SIZE),
            psk=hub.psk,
            peer=hub.software,
            frame_index=lambda: hub.next_index,
            udp_port=hub.udp_address[1],
            max_messages_per_second=self.limits.max_messages_per_second,
        )
        self.signer: protocol.FrameSigner | None = None  # with a key: this connection's
        self.closing = False
        self.close_reason = ""
        self._timers: dict[str, asyncio.TimerHandle] = {}
        self._window_start = 0.0
        self._window_count = 0
        self._loop = asyncio.get_running_loop()

    # ------------------------------------------------------------------ asyncio callbacks

    def connection_made(self, transport):
        self._take(transport)
        if not self.hub.admit(self):
            return
        self._arm("handshake", self.limits.handshake_timeout)

    def _take(self, transport) -> None:
        """Keep the transport and the peer's address; tune the socket."""
        self.transport = transport
        peer = transport.get_extra_info("peername") or ("?", 0)
        self.peer = (peer[0], peer[1])
        sock = transport.get_extra_info("socket")
        if sock is not None:
            _tune_socket(sock)

    def _read_allowed(self, now: float) -> bool:
        """Count one read (ServerSession counts the messages in them); False past the limit."""
        if now - self._window_start >= 1.0:
            self._window_start, self._window_count = now, 0
        self._window_count += 1
        return self._window_count <= self.limits.max_reads_per_second

    def data_received(self, data):
        if self.closing:
            return
        now = self._loop.time()
        if not self._read_allowed(now):
            self._apply(
                self.session._fail(
                    protocol.ErrorCode.BAD_MESSAGE, "too many writes per second; slow down", "flooding"
                )
            )
            return
        self._apply(self.session.feed(data, now))
        if not self.closing:
            if self.session.buffered:
                if "message" not in self._timers:
                    self._arm("message", self.limits.message_timeout)
            else:
                self._disarm("message")

    def eof_received(self):
        if not self.closing:
            self.hub.count("eof" if self.session.established else "eof_in_handshake")
            self._begin_close("eof")
        return False

    def connection_lost(self, exc):
        if not self.closing:
            self.hub.count("vanished" if exc is not None else "closed_by_peer")
            self.closing = True
            self.close_reason = f"connection lost: {exc}" if exc else "connection closed"
        for t in self._timers.values():
            t.cancel()
        self._timers.clear()
        self.hub.remove(self)

    def pause_writing(self):
        # The peer is not reading; give it the message time-out to catch up.
        self._arm("write", self.limits.message_timeout)

    def resume_writing(self):
        self._disarm("write")

    # ------------------------------------------------------------------ actions

    def _apply(self, actions) -> None:
        for a in actions:
            match a:
                case Send(message=m):
                    self.send(m)
                case Established(frame_key=key):
                    self._disarm("handshake")
                    if key is not None:
                        self.signer = protocol.FrameSigner(key)
                    self.hub.established(self)
                case SubscribeTo(udp_port=port, extensions=ext):
                    self.hub.subscribe(self, port, ext)
                case UnsubscribeAll():
                    self.hub.unsubscribe(self)
                case RecalibrationRequested():
                    self.hub.request_recalibration(self)
                case StatusRequested():
                    self.send_framed(self.hub.status_message())
                case Close(reason=r, detail=d):
                    if r not in ("bye", "shutdown"):
                        self.log(logging.INFO, "client %s:%d closed: %s (%s)", *self.peer, r, shorten(d, 200))
                    self.hub.count(r)
                    self._begin_close(r)

    def log(self, level: int, fmt: str, *args) -> None:
        """A log line about this peer, rate-limited per peer address."""
        self.hub.peer_log.log(self.peer[0], level, fmt, *args)

    def send(self, message) -> None:
        """Queue one message (session message or calibration) unless the peer is too far behind."""
        self.send_framed(frame_message(protocol.encode(message)))

    def send_framed(self, data: bytes) -> None:
        """Queue one length-prefixed message unless the peer is too far behind."""
        if self.transport is None or self.transport.is_closing():
            return
        if self.transport.get_write_buffer_size() > self.limits.write_buffer_limit:
            self.hub.count("slow_reader")
            self.log(
                logging.INFO,
                "client %s:%d dropped: not reading (more than %d bytes queued)",
                *self.peer,
                self.limits.write_buffer_limit,
            )
            self._begin_close("slow_reader", abort=True)
            return
        self.transport.write(data)

    def shutdown(self, reason: str) -> None:
        self._apply(self.session.shutdown(reason))

    def reject(self, code: protocol.ErrorCode, reason: str, counter: str) -> None:
        """Refuse the connection at accept time (client limit)."""
        self.hub.count(counter)
        self.session.phase = "closed"
        self.send(protocol.Error(code, reason))
        self._begin_close(counter)

    def _begin_close(self, reason: str, abort: bool = False) -> None:
        if self.closing and not abort:
            return
        self.closing = True
        self.close_reason = reason
        self.hub.unsubscribe(self)
        for name in ("handshake", "message"):
            self._disarm(name)
        if self.transport is None:
            return
        if abort:
            self.transport.abort()
            return
        self.transport.close()  # flushes what is queued (the error or bye) first
        # ...but a peer that never reads must not keep the socket: abort after a grace period.
        self._timers["grace"] = self._loop.call_later(self.limits.close_grace, self.transport.abort)

    # ------------------------------------------------------------------ timers

    def _arm(self, name: str, delay: float) -> None:
        self._disarm(name)
        self._timers[name] = self._loop.call_later(delay, self._expired, name)

    def _disarm(self, name: str) -> None:
        t = self._timers.pop(name, None)
        if t is not None:
            t.cancel()

    def _expired(self, name: str) -> None:
        self._timers.pop(name, None)
        if self.closing:
            return
        if name == "write":
            self.hub.count("slow_reader")
            self.log(logging.INFO, "client %s:%d dropped: stopped reading", *self.peer)
            self._begin_close("slow_reader", abort=True)
            return
        self._apply(self.session.timed_out(name))
