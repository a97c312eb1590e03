"""The daemon's fan-out: the connected clients, their subscriptions, and every frame sent.

:class:`FanOut` holds the client connections (admission against the limits,
the handshake's end, subscribe and unsubscribe, removal) and sends each frame
on the tracker thread: numbered and signed by a :class:`~protocol.sender.FrameSender`
(each connection's own key), one ``sendto`` per subscriber on the daemon's
UDP socket, then handed to the room (if publishing) and the avatar-app
outputs, which have threads of their own and never make it wait.

Frames go to ``(TCP peer IP, subscribed UDP port)`` only, for sessions that
completed the handshake; a session that closes is unsubscribed at once. The
event loop publishes the subscriber list as an immutable tuple that the tracker
thread reads once per frame, so neither thread locks. Pushes over TCP
(calibration, status, bye) run on the loop and never wait for any one client.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import time
from typing import TYPE_CHECKING, Any

from protocol import CalibrationPacket, ErrorCode, FramePacket
from protocol.errors import shorten
from protocol.sender import FrameSender, OutgoingFrame
from tracker_server.capture.sources import CapturedFrame
from tracker_server.daemon.session_server import ClientConnection, Limits
from tracker_server.daemon.udp_sender import FrameSocket

if TYPE_CHECKING:
    from interop.outputs import OutputSet
    from tracker_server.daemon.room_publisher import RoomPublisher

log = logging.getLogger("tracker_server.daemon")  # one log name for the daemon

WINDOW = 1024  # frames kept for the send latency/jitter percentiles in the status


class FanOut:
    """Clients, subscriptions and frame sending of one daemon run.

    Parameters
    ----------
    session_id : bytes
        The run's 8-byte session id.
    psk : bytes or None
        With a key, frames are signed per connection (and under the stream key for the room).
    limits : Limits
        ``max_clients`` established and ``max_pending`` handshaking connections.
    outputs : interop.outputs.OutputSet or None
        Avatar-app outputs offered each frame sent (non-blocking).
    room : RoomPublisher or None
        Gets every calibration and frame (``serve --publish``).
    """

    def __init__(
        self,
        session_id: bytes,
        psk: bytes | None,
        limits: Limits,
        *,
        outputs: OutputSet | None = None,
        room: RoomPublisher | None = None,
    ):
        self.sender = FrameSender(session_id, psk)
        self.limits = limits
        self.outputs = outputs
        self.room = room
        self.connections: set[ClientConnection] = set()
        # conn -> the calibration it was last given: a client whose handshake completes while
        # a new calibration's push is queued on the loop gets that calibration once, not twice.
        self._calibrated: dict[ClientConnection, CalibrationPacket] = {}
        # conn -> (UDP address, the optional frame parts it asked for as FrameFlag bits)
        self._targets: dict[ClientConnection, tuple[tuple[str, int], int]] = {}
        # ((conn, (addr, extensions)), ...): the tracker thread's snapshot of the subscribers
        self._fanout: tuple[tuple[ClientConnection, tuple[tuple[str, int], int]], ...] = ()
        # Viewers over a WebSocket (serve --web): conn -> the optional parts it asked for;
        # their frames are written on the loop, which the tracker thread hands each frame to.
        self._web: dict[ClientConnection, int] = {}
        self._web_fanout: tuple[tuple[ClientConnection, int], ...] = ()
        self.web_latency: collections.deque[int] = collections.deque(maxlen=WINDOW)  # ns, to last
        self.web_frames_dropped = 0  # frames not written to a viewer that was behind
        self._udp: FrameSocket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.latency: collections.deque[int] = collections.deque(maxlen=WINDOW)  # ns, to last
        self.first_latency: collections.deque[int] = collections.deque(maxlen=WINDOW)  # to first

    # ------------------------------------------------------------------ lifecycle (loop)

    def start(self, loop: asyncio.AbstractEventLoop, host: str) -> None:
        """Bind the UDP socket on ``host`` (inbound datagrams are drained by ``loop``)."""
        self._loop = loop
        self._udp = FrameSocket(host)
        self._udp.start(loop)

    @property
    def udp(self) -> FrameSocket | None:
        """The UDP socket (None before :meth:`start`)."""
        return self._udp

    @property
    def udp_address(self) -> tuple[str, int]:
        """Where frames come from (the daemon's UDP address); only after :meth:`start`."""
        if self._udp is None:
            raise RuntimeError("the fan-out is not started: no UDP socket yet")
        return self._udp.address

    def shutdown(self, reason: str) -> None:
        """Bye to every client (their connections close themselves)."""
        for c in list(self.connections):
            c.shutdown(reason)

    def abort_all(self) -> None:
        """Drop the connections that did not close in time."""
        for c in list(self.connections):
            if c.transport is not None:
                c.transport.abort()

    def close(self) -> None:
        """Close the UDP socket."""
        if self._udp is not None:
            self._udp.close()

    # ------------------------------------------------------------------ connections (loop)

    def admit(self, conn: ClientConnection) -> bool:
        """Take a new connection, or refuse it (too many clients) and say so to it."""
        pending = sum(1 for c in self.connections if not c.session.established)
        established = len(self.connections) - pending
        if established >= self.limits.max_clients or pending >= self.limits.max_pending:
            conn.reject(
                ErrorCode.TOO_MANY_CLIENTS,
                f"too many clients: the daemon serves at most {self.limits.max_clients} "
                "(tracker-server serve --max-clients N)",
                "too_many_clients",
            )
            return False
        self.connections.add(conn)
        return True

    def established(self, conn: ClientConnection, calibration: CalibrationPacket | None) -> None:
        """The handshake completed: log it and give the client the current calibration."""
        conn.log(
            logging.INFO,
            "client %s:%d connected (%s, protocol v%d)",
            *conn.peer,
            shorten(conn.session.client_software or "unknown software", 64),
            conn.session.version,
        )
        if calibration is not None:
            conn.send(calibration)
            self._calibrated[conn] = calibration

    def subscribe(self, conn: ClientConnection, udp_port: int, extensions: int = 0) -> bool:
        """Send frames to ``(peer IP, udp_port)``, with the optional parts in ``extensions``
        (FrameFlag bits the client asked for); False for a connection that is going."""
        if conn.closing or conn not in self.connections:
            return False
        if getattr(conn, "web", False):  # frames go on its WebSocket, not to a UDP port
            if conn not in self._web:
                conn.log(logging.INFO, "web viewer %s:%d subscribed", *conn.peer)
            self._web[conn] = extensions
            self._web_fanout = tuple(self._web.items())
            return True
        addr = (conn.peer[0], udp_port)
        old = self._targets.get(conn)
        if old is None or old[0] != addr:
            conn.log(logging.INFO, "client %s:%d subscribed: frames to udp %s:%d", *conn.peer, *addr)
        self._targets[conn] = (addr, extensions)
        self._fanout = tuple(self._targets.items())
        return True

    def unsubscribe(self, conn: ClientConnection) -> None:
        """Send ``conn`` no more frames."""
        if self._targets.pop(conn, None) is not None:
            self._fanout = tuple(self._targets.items())
            conn.log(logging.INFO, "client %s:%d unsubscribed", *conn.peer)
        if self._web.pop(conn, None) is not None:
            self._web_fanout = tuple(self._web.items())
            conn.log(logging.INFO, "web viewer %s:%d unsubscribed", *conn.peer)

    def remove(self, conn: ClientConnection) -> None:
        """The connection is gone."""
        self.unsubscribe(conn)
        self._calibrated.pop(conn, None)
        if conn in self.connections:
            self.connections.discard(conn)
            if conn.session.established:
                conn.log(logging.INFO, "client %s:%d gone (%s)", *conn.peer, shorten(conn.close_reason, 200))

    def push(self, message: Any) -> None:
        """Send one message (calibration, status) to every established client."""
        calibration = isinstance(message, CalibrationPacket)
        for c in list(self.connections):
            if c.session.established and not c.closing:
                if calibration:
                    if self._calibrated.get(c) == message:
                        continue
                    self._calibrated[c] = message
                c.send(message)

    @property
    def established_count(self) -> int:
        """Connections past their handshake."""
        return sum(1 for c in self.connections if c.session.established)

    @property
    def subscribed_count(self) -> int:
        """Connections frames are sent to (over UDP or a WebSocket)."""
        return len(self._targets) + len(self._web)

    @property
    def web_count(self) -> int:
        """Viewers subscribed over a WebSocket."""
        return len(self._web)

    # ------------------------------------------------------------------ tracker thread

    def _write_web(self, batch, mono_ns: int) -> None:
        """On the loop: one frame to each web viewer, now, or dropped for one that is behind."""
        now = self._loop.time() if self._loop is not None else 0.0
        wrote = False
        for conn, data in batch:
            if conn.send_frame(data, now):
                wrote = True
            elif not conn.closing:
                self.web_frames_dropped += 1
        if wrote:
            self.web_latency.append(time.monotonic_ns() - mono_ns)

    def on_calibration(self, cal: CalibrationPacket) -> None:
        """A new calibration: to the room now, to the clients from the loop."""
        if self.room is not None:
            self.room.publish_calibration(cal)
        if self._loop is None:
            return
        try:
            self._loop.call_soon_threadsafe(self.push, cal)
        except RuntimeError:  # loop closed: shutting down
            pass

    def send(
        self, frame: CapturedFrame, packet: FramePacket, calibration: CalibrationPacket
    ) -> OutgoingFrame:
        """Number ``packet``, send it to every subscriber, the room and the outputs.

        Returns the numbered frame (the recording takes its stream bytes).
        """
        # Signed frames: every connection has its own key (from both handshake nonces) and
        # every tag covers the full 64-bit index of a counter that never restarts in this
        # session id, so no tag is ever valid twice, for anyone. The bytes before the tag
        # are encoded once; each subscriber costs one HMAC update.
        out = self.sender.frame(packet)
        udp = self._udp
        first = None
        if udp is not None:
            for conn, (addr, extensions) in self._fanout:
                data = out.for_connection(conn.signer, extensions)
                if data is None:  # keyed, and this connection has no key yet
                    continue
                udp.sendto(data, addr)
                if first is None:
                    first = time.monotonic_ns()
        if first is not None:
            done = time.monotonic_ns()
            self.latency.append(done - frame.mono_ns)
            self.first_latency.append(first - frame.mono_ns)
        web = self._web_fanout
        if web and self._loop is not None:
            # Signed here with each viewer's key (as the UDP datagrams are), written on the
            # loop: one hand-off per frame for all the viewers.
            batch = [(c, d) for c, ext in web if (d := out.for_connection(c.signer, ext)) is not None]
            try:
                self._loop.call_soon_threadsafe(self._write_web, batch, frame.mono_ns)
            except RuntimeError:  # loop closed: shutting down
                pass
        if self.room is not None:
            # The recording and the room carry the frame signed with the stream key of
            # this session: any holder of the key verifies it, whoever passed it on.
            self.room.publish_frame(out.index, out.for_stream())
        if self.outputs is not None:  # queues the frame for the avatar-app outputs' threads
            self.outputs.offer(packet, frame.t_us, calibration)
        return out
