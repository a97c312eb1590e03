"""The tracker daemon: capture -> pipeline -> sign -> UDP fan-out, with a TCP session per client.

:class:`Daemon` composes four parts, each owning one responsibility:

- :class:`~tracker_server.daemon.source_loop.SourceLoop`: the capture and tracker
  threads (camera -> pipeline), re-calibration requests and the send delay;
- :class:`~tracker_server.daemon.fan_out.FanOut`: the client connections and their
  subscriptions, and each frame numbered and signed by a ``protocol.sender.FrameSender``
  and sent to every subscriber over UDP, to the room and to the avatar-app outputs;
- :class:`~tracker_server.daemon.recording.Recorder`: the stream file, the camera
  video and the learned config written at calibration;
- :class:`~tracker_server.daemon.status.DaemonStatus`: the close counters and the
  STATUS message.

The daemon itself runs the TCP server and the lifecycle, serves the connection
layer (``session_server.Hub``) and routes the tracker thread's output to the
recorder and the fan-out.

Threads and the loop::

    capture thread   source.read() -> NewestFrameSlot (overwrites: the newest frame wins)
    tracker thread   slot.take() -> pipeline.process() -> (SourceLoop)
                     -> video, config, stream file (Recorder)
                     -> number, sign, sendto every subscriber, room, outputs (FanOut);
                     calibrations and capture state -> loop.call_soon_threadsafe
    event loop       TCP sessions (session_server), calibration pushes, status,
                     inbound UDP (drained and dropped)

The pipeline never runs on the loop, so a slow frame cannot delay a session;
capture never waits for the tracker, so a slow tracker costs dropped frames
(counted), never a growing queue. Frames are sent from the tracker thread
because every thread hand-off is one more scheduler wake-up in the path from
the frame clock to the wire (measured: docs/daemon.md). The loop publishes the
subscriber list as an immutable tuple that the tracker thread reads per frame.

Frames go to ``(TCP peer IP, subscribed UDP port)`` only, for sessions that
completed the handshake; a session that closes is unsubscribed at once.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import os
import socket
import threading
import time
from typing import TYPE_CHECKING, Any, BinaryIO

import protocol
from protocol import CalibrationPacket, ErrorCode, FramePacket
from tracker_server import TRACKER_NAME, __version__
from tracker_server.capture.sources import CapturedFrame, CaptureThread
from tracker_server.daemon.fan_out import FanOut
from tracker_server.daemon.recording import Recorder
from tracker_server.daemon.session_server import ClientConnection, Limits, PeerLog
from tracker_server.daemon.source_loop import SourceLoop, Tracker, TrackResult
from tracker_server.daemon.status import DaemonStatus

if TYPE_CHECKING:
    from interop.outputs import OutputSet
    from tracker_server.capture.recorder import VideoRecorder
    from tracker_server.daemon.room_publisher import RoomPublisher
    from tracker_server.daemon.web_server import WebFiles
    from tracker_server.safe_output import PendingOutput

log = logging.getLogger("tracker_server.daemon")


class Daemon:
    """One daemon run.

    Parameters
    ----------
    capture : CaptureThread
        Not yet started; the daemon starts and stops it.
    pipeline : Tracker
        ``process(image, t_us) -> FrameResult`` and ``request_recalibration()``
        (tracker_server.pipeline.Pipeline, or a test double with the same surface).
    session_id : bytes
        8 bytes naming this run; the pipeline's calibration packets must carry it.
    host, port : str, int
        TCP listen address (port 0 picks one); the UDP socket binds ``host`` too.
    psk : bytes or None
        Pre-shared key: clients must prove it, frames are signed.
    limits : Limits or None
        Client limits and deadlines (None: the defaults).
    record : binary file or None
        Every packet sent (calibrations and frames) is appended as a stream file.
    record_name : str
        Its name, for the log and the status.
    record_pending : PendingOutput or None
        The stream file's temporary name: committed once the daemon listens
        (``serve``), discarded if it cannot start.
    send_delay_ms : float
        0: send each frame as soon as it is tracked (least latency; the send time
        varies with the tracker's time per frame). > 0: hold each frame until this
        long after its capture tick, so frames leave on the frame clock whatever the
        tracker's time was (frames tracked later than that go at once, counted late).
    outputs : interop.outputs.OutputSet or None
        Avatar-app outputs (VMC, iFacialMocap, VTube Studio); each sent frame is
        offered to them (a non-blocking hand-over to their own threads).
    recalibrate_countdown_s : float
        A client's re-calibration request first counts down this long (0: at once).
    write_config : path-like or None
        At each calibration, save the bead colour and settings there (TOML).
    video_recorder : VideoRecorder or None
        Gets every camera image the tracker takes.
    room : RoomPublisher or None
        Gets every calibration and frame (``serve --publish``); started and closed by
        the caller.
    web : (str, int) or None
        Serve the viewer page and its WebSocket stream on this address (``serve --web``;
        port 0 picks one), from ``web_files`` (default: the page scripts/setup.sh built).
    """

    def __init__(
        self,
        capture: CaptureThread,
        pipeline: Tracker,
        *,
        session_id: bytes,
        host: str = "127.0.0.1",
        port: int = 0,
        psk: bytes | None = None,
        limits: Limits | None = None,
        record: BinaryIO | None = None,
        record_name: str = "",
        record_pending: PendingOutput | None = None,
        send_delay_ms: float = 0.0,
        outputs: OutputSet | None = None,
        recalibrate_countdown_s: float = 0.0,
        write_config: str | os.PathLike[str] | None = None,
        video_recorder: VideoRecorder | None = None,
        room: RoomPublisher | None = None,
        web: tuple[str, int] | None = None,
        web_files: WebFiles | None = None,
    ):
        if len(session_id) != 8:
            raise ValueError("session_id must be 8 bytes")
        self.session_id = session_id
        self.host, self.port = host, port
        self.psk = psk
        self.limits = limits = limits or Limits()
        self.software = f"{TRACKER_NAME} {__version__}"
        self.peer_log = PeerLog(
            logging.getLogger("tracker_server.session"),
            limits.log_lines_per_peer,
            limits.log_window,
            clock=time.monotonic,
        )
        self.state = "starting"
        self.source = SourceLoop(
            capture,
            pipeline,
            self,
            send_delay_ms=send_delay_ms,
            recalibrate_countdown_s=recalibrate_countdown_s,
        )
        self.fan_out = FanOut(session_id, psk, limits, outputs=outputs, room=room)
        self.recorder = Recorder(
            capture.clock,
            record=record,
            record_name=record_name,
            pending=record_pending,
            video=video_recorder,
            write_config=write_config,
        )
        self._status = DaemonStatus(
            self.source, self.fan_out, self.recorder, session_id=session_id, auth=psk is not None
        )
        self.web_address = web
        self._web_files = web_files
        self._web_server: asyncio.Server | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: asyncio.Server | None = None
        self._ended: asyncio.Event | None = None

    # ------------------------------------------------------------------ the parts' figures

    @property
    def connections(self) -> set[ClientConnection]:
        """Open client connections (handshaking and established)."""
        return self.fan_out.connections

    @property
    def counters(self) -> collections.Counter[str]:
        """Closed or refused connections by reason."""
        return self._status.counters

    @property
    def processed(self) -> int:
        """Frames tracked."""
        return self.source.processed

    @property
    def sent_frames(self) -> int:
        """Frames sent (numbered), subscribers or not."""
        return self.fan_out.sender.sent

    @property
    def next_index(self) -> int:
        """Index of the next frame sent; it only moves forward."""
        return self.fan_out.sender.next_index

    @next_index.setter
    def next_index(self, index: int) -> None:
        self.fan_out.sender.advance_to(index)

    @property
    def outputs(self) -> OutputSet | None:
        """The avatar-app outputs, or None."""
        return self.fan_out.outputs

    @outputs.setter
    def outputs(self, outputs: OutputSet | None) -> None:
        self._before_start("outputs")
        self.fan_out.outputs = outputs

    @property
    def room(self) -> RoomPublisher | None:
        """The room publisher, or None."""
        return self.fan_out.room

    @room.setter
    def room(self, room: RoomPublisher | None) -> None:
        self._before_start("room")
        self.fan_out.room = room

    @property
    def _recal(self) -> threading.Event:
        # set while a re-calibration request waits for the tracker thread
        return self.source.recalibration

    def _before_start(self, what: str) -> None:
        if self.state != "starting":
            raise RuntimeError(f"the daemon's {what} can only be set before it starts")

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        """Listen (TCP and UDP), then start capture and tracking."""
        self._loop = loop = asyncio.get_running_loop()
        self._ended = asyncio.Event()
        self.fan_out.start(loop, self.host)
        self._server = await loop.create_server(
            lambda: ClientConnection(self), sock=_listen_socket(self.host, self.port), backlog=128
        )
        self.port = self._server.sockets[0].getsockname()[1]
        if self.web_address is not None:
            from tracker_server.daemon.web_server import WebFiles, start_web

            files = self._web_files if self._web_files is not None else WebFiles()
            try:
                self._web_server = await start_web(loop, self, _listen_socket(*self.web_address), files)
            except BaseException:
                self._server.close()
                raise
            port = self._web_server.sockets[0].getsockname()[1]
            self.web_address = (self.web_address[0], port)
            log.info("web viewer page and stream on http://%s:%d/", *_url_host(self.web_address))
        self.state = self.source.capture.state
        self.source.start(loop, self._on_capture_state)
        log.info(
            "daemon listening tcp=%s:%d udp=%s:%d source=%s auth=%s session=%s max_clients=%d",
            self.host,
            self.port,
            *self.fan_out.udp_address,
            self.source.capture.description,
            "psk" if self.psk else "off",
            self.session_id.hex(),
            self.limits.max_clients,
        )

    @property
    def tcp_address(self) -> tuple[str, int]:
        """The TCP address clients connect to."""
        return self.host, self.port

    @property
    def udp_address(self) -> tuple[str, int]:
        """The UDP address frames come from (after :meth:`start`)."""
        return self.fan_out.udp_address

    async def wait_ended(self) -> str:
        """Return when the source has ended (a file without --loop)."""
        if self._ended is None:
            raise RuntimeError("the daemon is not started")
        await self._ended.wait()
        return "end of source"

    async def close(self, reason: str = "daemon shutting down") -> None:
        """Bye to every client, stop the threads, flush and close the recording."""
        if self.state == "closed":
            return
        log.info("daemon shutting down: %s", reason)
        self.state = "shutting down"
        if self._server is not None:
            self._server.close()
        if self._web_server is not None:
            self._web_server.close()
        self.fan_out.shutdown(reason)
        self.source.stop()
        await asyncio.to_thread(self.source.join)
        cap = self.source.capture
        # what a run's output can be checked against: the source's frames that were never
        # tracked (the tracker was busy) and the head model stages taken up late
        log.info(
            "source %s: %d frames captured, %d tracked, %d not tracked (the tracker was busy), "
            "%d head model stages taken up late",
            cap.description,
            cap.captured,
            self.source.processed,
            cap.slot.dropped,
            getattr(self.source.pipeline, "refinement_late", 0),
        )
        # Give the byes a moment to leave; connections abort themselves after their grace.
        deadline = time.monotonic() + self.limits.close_grace + 0.5
        while self.connections and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        self.fan_out.abort_all()
        await asyncio.to_thread(self.recorder.close)
        self.fan_out.close()
        self.state = "closed"

    def _on_capture_state(self, state: str, detail: str) -> None:
        # Loop: the capture thread's state changes, relayed by the source loop.
        if self.state in ("shutting down", "closed"):
            return
        if state == "waiting for frames":
            log.warning("source %s: waiting for frames: %s", self.source.capture.description, detail)
        elif state == "ended":
            log.info("source %s ended: %s", self.source.capture.description, detail)
        else:
            log.info("source %s: running", self.source.capture.description)
        self.state = state
        self.push_status()
        if state == "ended" and self._ended is not None:
            self._ended.set()

    # ------------------------------------------------------------------ tracker thread (TrackedSink)

    def on_image(self, frame: CapturedFrame) -> None:
        """A captured image: to the video recording."""
        self.recorder.on_image(frame.image, frame.index)

    def on_calibration(self, cal: CalibrationPacket) -> None:
        """A new calibration: the recording gets it before any frame of it, then the clients."""
        self.recorder.on_calibration(cal, self.source.pipeline)
        self.fan_out.on_calibration(cal)

    def on_frame(self, frame: CapturedFrame, packet: FramePacket, cal: CalibrationPacket) -> None:
        """A tracked frame: to every subscriber, the room and the outputs, then the recording."""
        out = self.fan_out.send(frame, packet, cal)
        if self.recorder.recording:
            self.recorder.on_frame(out.for_stream())

    def _on_result(
        self, frame: CapturedFrame | None, result: TrackResult | None, err: Exception | None, dt_ns: int
    ) -> None:
        self.source.on_result(frame, result, err, dt_ns)

    # ------------------------------------------------------------------ hub (session_server.Hub)

    def count(self, reason: str) -> None:
        """Count a close or refusal by reason (the status' ``rejected``)."""
        self._status.count(reason)

    def admit(self, conn: ClientConnection) -> bool:
        """Take a new connection unless shutting down or over the client limits."""
        if self.state in ("shutting down", "closed"):
            conn.reject(ErrorCode.UNEXPECTED, "the daemon is shutting down", "shutting_down")
            return False
        return self.fan_out.admit(conn)

    def established(self, conn: ClientConnection) -> None:
        """The handshake completed: the client gets the current calibration."""
        self.fan_out.established(conn, self.source.calibration)

    def subscribe(self, conn: ClientConnection, udp_port: int, extensions: int = 0) -> None:
        """Send frames to the peer's ``udp_port`` (with the optional parts in ``extensions``);
        the answer is a STATUS."""
        if self.fan_out.subscribe(conn, udp_port, extensions):
            conn.send_framed(self.status_message())

    def unsubscribe(self, conn: ClientConnection) -> None:
        """Send ``conn`` no more frames."""
        self.fan_out.unsubscribe(conn)

    def remove(self, conn: ClientConnection) -> None:
        """The connection is gone."""
        self.fan_out.remove(conn)

    def request_recalibration(self, conn: ClientConnection) -> None:
        """Any established client may ask (with a key: only those who proved it); honoured
        at most every ``source_loop.RECALIBRATE_INTERVAL_S``, so no client can keep the face re-calibrating."""
        if self.recalibrate():
            conn.log(logging.INFO, "client %s:%d asked for re-calibration", *conn.peer)

    def recalibrate(self) -> bool:
        """Ask for a new calibration (on the loop: a client's RECALIBRATE, the preview's R).

        False when ignored (within ``RECALIBRATE_INTERVAL_S`` of the last one honoured,
        counted ``recalibrate_ignored``). The next STATUS shows the request.
        """
        if not self.source.request_recalibration(time.monotonic()):
            self.count("recalibrate_ignored")
            return False
        self._status.invalidate()
        return True

    def recalibrate_threadsafe(self, who: str) -> None:
        """:meth:`recalibrate` asked for from another thread (the preview window's R key);
        ``who`` names the asker in the log."""
        loop = self._loop
        if loop is None or self.state in ("shutting down", "closed"):
            return

        def ask() -> None:
            if self.recalibrate():
                log.info("%s asked for re-calibration", who)
            else:
                log.info("%s asked for re-calibration: ignored, the last was moments ago", who)

        try:
            loop.call_soon_threadsafe(ask)
        except RuntimeError:  # the loop has closed: shutting down
            pass

    def status_message(self) -> bytes:
        """The framed STATUS answer, computed at most every ``status.STATUS_CACHE_S``."""
        return self._status.message(self.status)

    def push_status(self) -> None:
        """A fresh STATUS to every established client."""
        self._status.invalidate()
        self.fan_out.push(protocol.Status(self.status()))

    def status(self) -> dict[str, Any]:
        """The STATUS fields now."""
        return self._status.fields(self.state)


def _url_host(address: tuple[str, int]) -> tuple[str, int]:
    host, port = address
    return (f"[{host}]" if ":" in host else host), port


def new_session_id() -> bytes:
    """8 fresh random bytes naming one daemon run."""
    return os.urandom(8)


def _listen_socket(host: str, port: int) -> socket.socket:
    """The TCP listening socket. ``::`` (or any IPv6 address given as "any") listens
    dual-stack, IPv4 clients included; asyncio alone would make it IPv6-only."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    if host == "localhost":
        host, family = "127.0.0.1", socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if family == socket.AF_INET6:
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 0 if host == "::" else 1)
        sock.bind((host, port))
        sock.setblocking(False)
    except BaseException:
        sock.close()
        raise
    return sock
