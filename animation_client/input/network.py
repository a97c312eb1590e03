"""Network input: the TCP session and UDP frames, in an asyncio loop on a background thread.

The display loop never waits on the network: this thread only moves bytes and
session events into a queue that :meth:`NetSource.poll` drains without
blocking. Frame ordering, replay protection and tag checks happen in the
decoder on the display thread (``protocol.FrameReceiver``).

The session itself (HELLO -> WELCOME -> [AUTH -> AUTH_OK, both proofs
checked] -> calibration pushes -> SUBSCRIBE(udp_port) -> frames over UDP) is
``protocol.connection.ClientSession``; this module only moves its bytes and
turns its events into the display thread's.
A lost connection is retried with exponential back-off; the first connection
failing, a version mismatch or a key mismatch are fatal (they need the user).
"""

from __future__ import annotations

import asyncio
import os
import queue
import socket
import threading
import time

import protocol
from animation_client.input.events import Fatal, Packet, Session, State, TrackerState, Warning
from animation_client.input.source import InputEvent, QuietSource
from protocol.connection import (
    ByeReceived,
    CalibrationReceived,
    ClientSession,
    ErrorReceived,
    Failed,
    Malformed,
    Ready,
    StatusReceived,
    said,
)
from protocol.session_asyncio import Closed, SessionStream

WARN_MALFORMED = 5  # malformed messages and daemon errors printed per client run
MAX_QUEUED = 4096  # events waiting for the display thread (~2 s of frames at 30 fps, x60)


def _describe(e: BaseException) -> str:
    if isinstance(e, ConnectionRefusedError) and (e.errno or 0) != 0:
        return "connection refused"
    if isinstance(e, asyncio.TimeoutError):
        return "timed out"
    if isinstance(e, OSError) and e.strerror:
        return e.strerror
    return str(e) or type(e).__name__


class SessionFatal(Exception):
    """Retrying would not help: report and stop."""


def _same_ip(a: str, b: str) -> bool:
    # An IPv4 peer seen through a dual-stack socket is ::ffff:a.b.c.d.
    return a == b or a.removeprefix("::ffff:") == b.removeprefix("::ffff:")


class _Udp(asyncio.DatagramProtocol):
    """Frames only from the daemon's address and UDP port learned in the handshake."""

    def __init__(self, put, peer_ip: str, peer_port: int, owner):
        self.put, self.peer_ip, self.peer_port, self.owner = put, peer_ip, peer_port, owner

    def datagram_received(self, data, addr):
        owner = self.owner
        if addr[1] != self.peer_port or not _same_ip(addr[0], self.peer_ip):
            owner.foreign += 1  # not from the daemon we are subscribed to
            return
        if owner._q.qsize() > MAX_QUEUED:
            # The display thread is not keeping up (a flood): drop rather than grow.
            owner.overflow += 1
            return
        self.put(Packet(data, datagram=True, received_ns=time.monotonic_ns()))


REASON_LIMIT = 1000  # characters of the daemon's tracking reason shown (its longest is ~400)


def _printable(text: str, limit: int) -> str:
    """``text`` with control characters replaced, cut at ``limit`` characters."""
    text = "".join(c if c.isprintable() else "?" for c in text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class NetSource(QuietSource):
    """Events from a tracker daemon at ``host:port``.

    Parameters
    ----------
    psk : bytes, optional
        Pre-shared key; required when the daemon authenticates, refused when it does not.
    wait : bool
        Retry the first connection too, instead of reporting it as fatal.
    backoff : (float, float)
        First and largest retry delay, seconds (doubling in between): at most 2 s, so a
        client waiting for its daemon (--wait) connects within 2 s of it coming up.
    rcvbuf : int
        UDP receive buffer to ask for (bursts after a stall must not overrun it).
    """

    live = True

    def __init__(
        self,
        host: str,
        port: int,
        psk: bytes | None = None,
        wait: bool = False,
        backoff: tuple[float, float] = (0.5, 2.0),
        connect_timeout: float = 5.0,
        rcvbuf: int = 1 << 20,
        peer: str = "facecast-animation-client",
    ):
        self.host, self.port, self.psk, self.wait = host, port, psk, wait
        self.backoff, self.connect_timeout, self.rcvbuf, self.peer = backoff, connect_timeout, rcvbuf, peer
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._loop = asyncio.new_event_loop()
        self._stream: SessionStream | None = None  # the current connection
        self._stopping: asyncio.Event | None = None
        self.sessions = 0
        self.foreign = 0  # datagrams dropped because they came from elsewhere than the daemon
        self.overflow = 0  # datagrams dropped because the display thread fell that far behind
        self.malformed = 0  # session messages from the daemon that did not decode
        self.daemon_errors = 0  # ERROR messages from the daemon in established sessions
        self.last_status: dict | None = None
        self._thread = threading.Thread(target=self._run, name="net-input", daemon=True)
        self._thread.start()

    # -- display-thread side --------------------------------------------------
    def poll(self, now: float) -> list[InputEvent]:
        out: list[InputEvent] = []
        while True:
            try:
                out.append(self._q.get_nowait())
            except queue.Empty:
                return out

    def rejected(self) -> dict[str, int]:
        """Datagrams and session messages dropped before the decoder, by reason."""
        counts = {
            "foreign_source": self.foreign,  # not from the daemon's address and port
            "queue_overflow": self.overflow,  # beyond the bounded queue
            "malformed_message": self.malformed,  # session messages that did not decode
        }
        return {k: n for k, n in counts.items() if n}

    def request_status(self) -> None:
        """Ask the daemon for its status (answered by a TrackerState event)."""
        self._ask(ClientSession.request_status)

    def request_recalibration(self) -> None:
        """Ask the daemon to calibrate again (it counts down first, then a new epoch)."""
        self._ask(ClientSession.recalibrate)

    def _ask(self, ask) -> None:
        try:
            self._loop.call_soon_threadsafe(self._request, ask)
        except RuntimeError:  # the network thread has ended (a fatal error, or closing)
            pass

    def close(self) -> None:
        if self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._shutdown)
            self._thread.join(timeout=3.0)

    # -- network thread -------------------------------------------------------
    def _put(self, ev) -> None:
        self._q.put(ev)

    def _request(self, ask) -> None:
        # ClientSession sends requests only in an established session: one in the middle
        # of the handshake (before AUTH) would be refused by the daemon as unauthenticated.
        if self._stream is not None:
            ask(self._stream.session)
            self._stream.flush()

    def _shutdown(self) -> None:
        if self._stream is not None and not self._stream.writer.is_closing():
            self._stream.session.close("client closing")
            self._stream.flush()
        if self._stopping is not None:
            self._stopping.set()

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._main())
        finally:
            self._loop.close()

    async def _main(self) -> None:
        self._stopping = asyncio.Event()
        stop_task = asyncio.ensure_future(self._stopping.wait())
        try:
            await self._connect_loop(stop_task)
        finally:
            stop_task.cancel()
            try:
                await stop_task
            except asyncio.CancelledError:
                pass

    async def _connect_loop(self, stop_task) -> None:
        attempt = 0
        where = f"{self.host}:{self.port}"
        stopping = self._stopping
        assert stopping is not None
        while not stopping.is_set():
            self._put(State(f"connecting to {where}"))
            session = asyncio.ensure_future(self._session())
            await asyncio.wait({session, stop_task}, return_when=asyncio.FIRST_COMPLETED)
            if stopping.is_set():
                session.cancel()
                try:
                    await session
                except (asyncio.CancelledError, Exception):
                    pass
                return
            try:
                handshaken = session.result()
                if handshaken:
                    attempt = 0
                reason = "connection closed by the daemon"
            except SessionFatal as e:
                self._put(Fatal(str(e)))
                return
            except (TimeoutError, OSError, asyncio.IncompleteReadError, protocol.ProtocolError) as e:
                detail = _describe(e)
                if self.sessions == 0 and not self.wait:
                    self._put(
                        Fatal(
                            f"cannot connect to {where}: {detail}; is `tracker-server serve` "
                            f"running there? (--wait keeps retrying)"
                        )
                    )
                    return
                reason = detail
            delay = min(self.backoff[1], self.backoff[0] * 2**attempt)
            attempt += 1
            self._put(State(f"{reason}; reconnecting in {delay:.1f} s"))
            try:
                await asyncio.wait_for(stopping.wait(), timeout=delay)
            except TimeoutError:
                pass

    async def _session(self) -> bool:
        """One connection; returns True if the handshake completed before it ended."""
        session = ClientSession(
            os.urandom(protocol.session.NONCE_SIZE),
            psk=self.psk,
            peer=self.peer,
            handshake_timeout=self.connect_timeout,
        )
        stream = await SessionStream.open(self.host, self.port, session, timeout=self.connect_timeout)
        self._stream = stream
        udp = None
        try:
            async for ev in stream:
                if isinstance(ev, Ready):
                    udp = await self._established_session(ev, stream.writer)
                elif isinstance(ev, Closed):
                    if ev.error is not None:
                        raise ev.error
                    if ev.established:
                        return True
                    raise ConnectionResetError(0, "the daemon closed the connection")
                elif self._on_event(ev):
                    return True
            return True
        finally:
            if udp is not None:
                udp.close()
            self._stream = None
            await stream.aclose(wait=None)

    async def _established_session(self, ev: Ready, writer: asyncio.StreamWriter):
        """The handshake completed: report the session, open the UDP socket, subscribe."""
        self.sessions += 1
        self._put(Session(ev.session_id, ev.frame_key, ev.first_index))
        peer_ip = writer.get_extra_info("peername")[0]
        local_ip = writer.get_extra_info("sockname")[0]
        sock = socket.socket(socket.AF_INET6 if ":" in local_ip else socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.rcvbuf)
        sock.bind((local_ip, 0))
        sock.setblocking(False)
        udp, _ = await asyncio.get_running_loop().create_datagram_endpoint(
            lambda: _Udp(self._put, peer_ip, ev.udp_port, self), sock=sock
        )
        if self._stream is not None:
            self._stream.session.subscribe(sock.getsockname()[1])
            self._stream.flush()
        self._put(State(f"connected to {self.host}:{self.port}, session {ev.session_id.hex()}"))
        return udp

    def _on_event(self, ev) -> bool:
        """Carry out one session event; True when the session has ended (the daemon said bye)."""
        if isinstance(ev, CalibrationReceived):
            self._put(Packet(ev.data))
        elif isinstance(ev, StatusReceived):
            self.last_status = ev.fields
            # The reason is what the performer must do: kept whole (the overlay wraps it),
            # bounded only against a hostile daemon.
            self._put(
                TrackerState(
                    said(str(ev.fields.get("tracking", ""))),
                    _printable(str(ev.fields.get("tracking_reason", "")), REASON_LIMIT),
                )
            )
        elif isinstance(ev, ByeReceived):
            self._put(State(f"daemon said bye: {said(ev.reason) or 'no reason given'}"))
            return True
        elif isinstance(ev, ErrorReceived):
            self.daemon_errors += 1
            if self.daemon_errors <= WARN_MALFORMED:
                self._put(Warning(f"daemon error {ev.code}: {said(ev.reason)}"))
        elif isinstance(ev, Malformed):
            # Counted; only the first few are printed, so a broken or hostile
            # daemon cannot flood the console.
            self.malformed += 1
            if self.malformed <= WARN_MALFORMED:
                more = " (further ones are only counted)" if self.malformed == WARN_MALFORMED else ""
                self._put(Warning(f"ignored a malformed message from the daemon: {ev.detail}{more}"))
        elif isinstance(ev, Failed):
            if not ev.retry:
                raise SessionFatal(ev.message)
            # Busy, timeouts, a broken stream: worth retrying.
            raise ConnectionRefusedError(0, ev.message)
        return False
