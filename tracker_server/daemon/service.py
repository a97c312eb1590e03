"""The tracker daemon: capture -> pipeline -> sign -> UDP fan-out, with a TCP session per client.

Threads and the loop::

    capture thread   source.read() -> NewestFrameSlot (overwrites: the newest frame wins)
    tracker thread   slot.take() -> pipeline.process() -> sign -> sendto every subscriber,
                     record; calibrations and state changes -> loop.call_soon_threadsafe
    event loop       TCP sessions, calibration pushes, status, inbound UDP (dropped)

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
import threading
import time
from typing import BinaryIO

import numpy as np

import protocol
from protocol import CalibrationPacket, ErrorCode, FramePacket
from protocol.auth import FrameSigner, derive_stream_key
from protocol.errors import shorten
from protocol.frame import SEQ_MOD, encode_frame

from tracker_server import TRACKER_NAME, __version__
from tracker_server.capture.sources import CaptureThread, FrameClock
from tracker_server.daemon.recalibration import Countdown
from tracker_server.daemon.session_server import ClientConnection, Limits, PeerLog
from tracker_server.daemon.udp_sender import FrameSocket
from tracker_server.vision.waiting import Notice

log = logging.getLogger("tracker_server.daemon.service")

WINDOW = 1024   # frames kept for the latency/jitter percentiles in the status
STATUS_CACHE_S = 0.25   # STATUS answers computed at most this often (requests are cheap)
RECALIBRATE_INTERVAL_S = 2.0   # re-calibrations honoured at most this often, from anyone


def _percentiles_ms(values, qs=(50, 99)) -> dict:
    if not values:
        return {f"p{q}": 0.0 for q in qs}
    a = np.fromiter(values, dtype=np.float64, count=len(values))
    return {f"p{q}": round(float(np.percentile(a, q)) / 1e6, 4) for q in qs}


class Daemon:
    """One daemon run.

    Parameters
    ----------
    capture : CaptureThread
        Not yet started; the daemon starts and stops it.
    pipeline : object
        ``process(image, t_us) -> FrameResult`` and ``request_recalibration()``
        (tracker_server.pipeline.Pipeline, or a test double with the same surface).
    session_id : bytes
        8 bytes naming this run; the pipeline's calibration packets must carry it.
    host, port : str, int
        TCP listen address (port 0 picks one); the UDP socket binds ``host`` too.
    psk : bytes or None
        Pre-shared key: clients must prove it, frames are signed.
    record : binary file or None
        Every packet sent (calibrations and frames) is appended as a stream file.
    outputs : interop.outputs.OutputSet or None
        Avatar-app outputs (VMC, iFacialMocap, VTube Studio); each sent frame is
        offered to them (a non-blocking hand-over to their own threads).
    send_delay_ms : float
        0: send each frame as soon as it is tracked (least latency; the send time
        varies with the tracker's time per frame). > 0: hold each frame until this
        long after its capture tick, so frames leave on the frame clock whatever the
        tracker's time was (frames tracked later than that go at once, counted late).
    """

    def __init__(self, capture: CaptureThread, pipeline, *, session_id: bytes,
                 host: str = "127.0.0.1", port: int = 0, psk: bytes | None = None,
                 limits: Limits = Limits(), record: BinaryIO | None = None,
                 record_name: str = "", send_delay_ms: float = 0.0, outputs=None,
                 recalibrate_countdown_s: float = 0.0):
        if len(session_id) != 8:
            raise ValueError("session_id must be 8 bytes")
        self.capture = capture
        self.pipeline = pipeline
        self.session_id = session_id
        self.host, self.port = host, port
        self.psk = psk
        self.limits = limits
        self.software = f"{TRACKER_NAME} {__version__}"
        self.clock: FrameClock = capture.clock
        self.send_delay_ns = round(send_delay_ms * 1e6)
        self.late_frames = 0
        # Live frames are signed per connection (each connection's signer); the recording
        # under a key of its own, so no recorded frame verifies in a live session.
        self._record_signer = FrameSigner(derive_stream_key(psk, session_id)) if psk else None
        self.peer_log = PeerLog(logging.getLogger("tracker_server.session"),
                                limits.log_lines_per_peer, limits.log_window,
                                clock=time.monotonic)
        self._status_cache: tuple[float, bytes] | None = None
        self._last_recal = -RECALIBRATE_INTERVAL_S
        # RECALIBRATE: "hold a relaxed face: 3, 2, 1" first (0: calibrate on the next frame)
        self._countdown = (Countdown(recalibrate_countdown_s) if recalibrate_countdown_s > 0
                           else None)
        self._record_file = record
        self._record_name = record_name
        self._recorder = protocol.StreamWriter(record, flush_each=False) if record else None

        self.connections: set[ClientConnection] = set()
        self._targets: dict[ClientConnection, tuple[str, int]] = {}
        self._fanout: tuple = ()            # ((conn, addr), ...) snapshot for the tracker thread
        self.calibration: CalibrationPacket | None = None
        self.counters: collections.Counter[str] = collections.Counter()
        self.next_index = 0                 # extended sequence number of the next frame sent
        self.processed = 0
        self.sent_frames = 0
        self.pipeline_errors = 0
        self.tracking = "none"
        self.tracking_reason = ""
        self._waiting = Notice()            # rate-limits "looking for beads: ..." on stderr
        self._latency = collections.deque(maxlen=WINDOW)       # ns, capture -> last client sent
        self._first_latency = collections.deque(maxlen=WINDOW)  # ns, capture -> first client sent
        self._process_ns = collections.deque(maxlen=WINDOW)
        self._processed_at = collections.deque(maxlen=128)       # monotonic s, for the fps figure
        self._recal = threading.Event()
        self._stop = threading.Event()
        self._started_mono = time.monotonic()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: asyncio.base_events.Server | None = None
        self._udp: FrameSocket | None = None
        self._worker: threading.Thread | None = None
        self._ended: asyncio.Event | None = None
        self._last_flush = time.monotonic()
        self.state = "starting"
        self.send_log: list | None = None   # benchmarks: (index, capture ns, first ns, last ns)
        self.write_config = None            # serve --write-config: path of the TOML to keep
        self.video_recorder = None          # serve --record-video: video_recorder.VideoRecorder
        self.outputs = outputs              # interop.outputs.OutputSet: avatar apps (non-blocking)
        self.room = None   # a RoomPublisher (serve --publish): gets every frame and calibration

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._ended = asyncio.Event()
        self._udp = FrameSocket(self.host)
        self._udp.start(self._loop)
        self._server = await self._loop.create_server(
            lambda: ClientConnection(self), sock=_listen_socket(self.host, self.port),
            backlog=128)
        self.port = self._server.sockets[0].getsockname()[1]
        self.capture.on_state = self._capture_state_threadsafe
        self.state = self.capture.state
        self.capture.start()
        self._worker = threading.Thread(target=self._track_loop, name="tracker", daemon=True)
        self._worker.start()
        log.info("daemon listening tcp=%s:%d udp=%s:%d source=%s auth=%s session=%s max_clients=%d",
                 self.host, self.port, *self._udp.address, self.capture.description,
                 "psk" if self.psk else "off", self.session_id.hex(), self.limits.max_clients)

    @property
    def tcp_address(self) -> tuple[str, int]:
        return self.host, self.port

    @property
    def udp_address(self) -> tuple[str, int]:
        return self._udp.address

    async def wait_ended(self) -> str:
        """Return when the source has ended (a file without --loop)."""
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
        for c in list(self.connections):
            c.shutdown(reason)
        self._stop.set()
        self.capture.stop_event.set()
        self.capture.slot.close()
        await asyncio.to_thread(self._join_threads)
        # Give the byes a moment to leave; connections abort themselves after their grace.
        deadline = time.monotonic() + self.limits.close_grace + 0.5
        while self.connections and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        for c in list(self.connections):
            if c.transport is not None:
                c.transport.abort()
        if self.video_recorder is not None:
            await asyncio.to_thread(self.video_recorder.close)
        if self._recorder is not None:
            try:
                self._recorder.flush()
                self._record_file.close()
                log.info("recording %s closed: %d packets", self._record_name or "stream",
                         self._recorder.records)
            except OSError as e:
                self._recording_failed(e)
        if self._udp is not None:
            self._udp.close()
        self.state = "closed"

    def _join_threads(self) -> None:
        self.capture.stop(timeout=3.0)
        if self._worker is not None:
            self._worker.join(3.0)

    # ------------------------------------------------------------------ capture and tracking (threads)

    def _capture_state_threadsafe(self, state: str, detail: str) -> None:
        try:
            self._loop.call_soon_threadsafe(self._on_capture_state, state, detail)
        except RuntimeError:  # the loop is closed: we are shutting down
            pass

    def _track_loop(self) -> None:
        slot = self.capture.slot
        while not self._stop.is_set():
            frame = slot.take(timeout=0.25)
            if frame is None or self._stop.is_set():
                if slot.closed:  # the source ended: nothing more will come
                    self._stop.wait(0.25)
                continue
            if self._recal.is_set():
                self._recal.clear()
                if self._countdown is None:
                    self.pipeline.request_recalibration()
                else:
                    self._countdown.start(time.monotonic())
            if self._countdown is not None and self._countdown.poll(time.monotonic()):
                self.pipeline.request_recalibration()
            t0 = time.perf_counter_ns()
            try:
                result = self.pipeline.process(frame.image, frame.t_us)
                err = None
            except Exception as e:  # a tracker bug must not take the daemon down
                result, err = None, e
            dt = time.perf_counter_ns() - t0
            if self._stop.is_set():
                break
            if self.video_recorder is not None:
                self.video_recorder.put(frame.image)   # never waits: a slow disk drops frames
            self._on_result(frame, result, err, dt)

    # ------------------------------------------------------------------ loop side

    def _on_capture_state(self, state: str, detail: str) -> None:
        if self.state in ("shutting down", "closed"):
            return
        if state == "waiting for frames":
            log.warning("source %s: waiting for frames: %s", self.capture.description, detail)
        elif state == "ended":
            log.info("source %s ended: %s", self.capture.description, detail)
        else:
            log.info("source %s: running", self.capture.description)
        self.state = state
        self.push_status()
        if state == "ended":
            self._ended.set()

    def _on_result(self, frame, result, err, dt_ns: int) -> None:
        """Tracker thread: count, publish a new calibration, send the frame."""
        self.processed += 1
        self._process_ns.append(dt_ns)
        self._processed_at.append(time.monotonic())
        if err is not None:
            self.pipeline_errors += 1
            if self.pipeline_errors == 1 or self.pipeline_errors % 1000 == 0:
                log.error("tracker failed on frame %d (%d failures so far): %s: %s",
                          frame.index, self.pipeline_errors, type(err).__name__, err)
            return
        if result.status != self.tracking:
            log.info("tracking %s -> %s%s", self.tracking, result.status,
                     f" ({result.reason})" if result.reason else "")
            self.tracking = result.status
        self.tracking_reason = result.reason
        if self._countdown is not None and self._countdown.running:
            # what the performer should do now, for every client's overlay (STATUS)
            self.tracking_reason = self._countdown.text(time.monotonic())
        if result.status == "searching" and result.reason.startswith("looking for"):
            line = self._waiting.update(result.reason, time.monotonic())
            if line:
                log.warning("%s", line)
        if result.new_calibration is not None:
            self._new_calibration(result.new_calibration)
        if result.packet is not None and self.calibration is not None:
            if self.send_delay_ns:
                wait = frame.mono_ns + self.send_delay_ns - time.monotonic_ns()
                if wait > 0:
                    self._stop.wait(wait / 1e9)
                else:
                    self.late_frames += 1
            self._fan_out(frame, result.packet)
            if self.outputs is not None:   # queues the frame for the avatar-app outputs' threads
                self.outputs.offer(result.packet, frame.t_us, self.calibration)

    def _write_config(self) -> None:
        """Keep the settings and the bead colour this calibration used (serve --write-config)."""
        from tracker_server.config import TrackerConfig, save_config
        config = getattr(self.pipeline, "config", None)
        if not isinstance(config, TrackerConfig):
            return
        try:
            save_config(self.write_config, config, getattr(self.pipeline, "bounds", None),
                        note=f"written by tracker-server serve at calibration (epoch "
                             f"{self.calibration.epoch}); use it with --config")
        except OSError as e:  # the daemon goes on; the user learns why the file is missing
            log.warning("--write-config %s: cannot write it (%s)", self.write_config, e.strerror)
            return
        log.info("bead colour and settings written to %s (use it with --config)", self.write_config)

    def _new_calibration(self, cal: CalibrationPacket) -> None:
        # Tracker thread. The recording gets it before any frame of the new epoch; clients
        # get it over TCP from the loop (frames that overtake it are flagged uncalibrated
        # by their receiver until it arrives).
        self.calibration = cal
        log.info("calibrated: epoch %d, image %dx%d", cal.epoch, *cal.image_size)
        if self.write_config is not None:
            self._write_config()
        if self._recorder is not None:
            try:
                self._recorder.write(protocol.encode(cal), self.clock.now_us())
            except OSError as e:  # a full disk stops the recording, not the daemon
                self._recording_failed(e)
        if self.room is not None:
            self.room.publish_calibration(cal)
        try:
            self._loop.call_soon_threadsafe(self._push_calibration, cal)
        except RuntimeError:  # loop closed: shutting down
            pass

    def _push_calibration(self, cal: CalibrationPacket) -> None:
        for c in list(self.connections):
            if c.session.established and not c.closing:
                c.send(cal)

    def _fan_out(self, frame, packet: FramePacket) -> None:
        index = self.next_index
        self.next_index += 1
        self.sent_frames += 1
        seq = index % SEQ_MOD
        # Signed frames: every connection has its own key (from both handshake nonces) and
        # every tag covers the full 64-bit index of a counter that never restarts in this
        # session id, so no tag is ever valid twice, for anyone. The bytes before the tag
        # are encoded once; each subscriber costs one HMAC update.
        keyed = self.psk is not None
        body = encode_frame(packet._replace(seq=seq, tag=None), with_tag=not keyed)
        udp = self._udp
        first = None
        for conn, addr in self._fanout:
            if keyed:
                signer = conn.signer
                if signer is None:
                    continue
                data = signer.sign(index, body)
            else:
                data = body
            udp.sendto(data, addr)
            if first is None:
                first = time.monotonic_ns()
        done = time.monotonic_ns()
        if first is not None:
            self._latency.append(done - frame.mono_ns)
            self._first_latency.append(first - frame.mono_ns)
        if self.send_log is not None:
            self.send_log.append((index, frame.mono_ns, first or done, done))
        if self._recorder is not None or self.room is not None:
            # The recording and the room carry the frame signed with the stream key of
            # this session: any holder of the key verifies it, whoever passed it on.
            data = self._record_signer.sign(index, body) if keyed else body
            if self.room is not None:
                self.room.publish_frame(index, data)
        if self._recorder is not None:
            try:
                self._recorder.write(data, self.clock.now_us())
                if time.monotonic() - self._last_flush > 1.0:
                    self._last_flush = time.monotonic()
                    self._recorder.flush()
            except OSError as e:  # a full disk stops the recording, not the daemon
                self._recording_failed(e)

    def _recording_failed(self, e: OSError) -> None:
        log.error("recording %s failed, stopped: %s", self._record_name, e.strerror or e)
        self._recorder = None
        try:
            self._record_file.close()
        except OSError:
            pass

    # ------------------------------------------------------------------ hub interface (connections)

    def count(self, reason: str) -> None:
        self.counters[reason] += 1

    def admit(self, conn: ClientConnection) -> bool:
        pending = sum(1 for c in self.connections if not c.session.established)
        established = len(self.connections) - pending
        if self.state in ("shutting down", "closed"):
            conn.reject(ErrorCode.UNEXPECTED, "the daemon is shutting down", "shutting_down")
            return False
        if established >= self.limits.max_clients or pending >= self.limits.max_pending:
            conn.reject(ErrorCode.TOO_MANY_CLIENTS,
                        f"too many clients: the daemon serves at most {self.limits.max_clients} "
                        "(tracker-server serve --max-clients N)", "too_many_clients")
            return False
        self.connections.add(conn)
        return True

    def established(self, conn: ClientConnection) -> None:
        conn.log(logging.INFO, "client %s:%d connected (%s, protocol v%d)", *conn.peer,
                 shorten(conn.session.client_software or "unknown software", 64),
                 conn.session.version)
        if self.calibration is not None:
            conn.send(self.calibration)

    def subscribe(self, conn: ClientConnection, udp_port: int) -> None:
        if conn.closing or conn not in self.connections:
            return
        addr = (conn.peer[0], udp_port)
        if self._targets.get(conn) != addr:
            conn.log(logging.INFO, "client %s:%d subscribed: frames to udp %s:%d", *conn.peer,
                     *addr)
        conn.subscribed_port = udp_port
        self._targets[conn] = addr
        self._fanout = tuple(self._targets.items())
        conn.send_framed(self.status_message())

    def unsubscribe(self, conn: ClientConnection) -> None:
        if self._targets.pop(conn, None) is not None:
            self._fanout = tuple(self._targets.items())
            conn.log(logging.INFO, "client %s:%d unsubscribed", *conn.peer)
        conn.subscribed_port = None

    def remove(self, conn: ClientConnection) -> None:
        self.unsubscribe(conn)
        if conn in self.connections:
            self.connections.discard(conn)
            if conn.session.established:
                conn.log(logging.INFO, "client %s:%d gone (%s)", *conn.peer,
                         shorten(conn.close_reason, 200))

    def request_recalibration(self, conn: ClientConnection) -> None:
        """Any established client may ask (with a key: only those who proved it); honoured
        at most every RECALIBRATE_INTERVAL_S, so no client can keep the face re-calibrating."""
        now = time.monotonic()
        if now - self._last_recal < RECALIBRATE_INTERVAL_S:
            self.count("recalibrate_ignored")
            return
        self._last_recal = now
        conn.log(logging.INFO, "client %s:%d asked for re-calibration", *conn.peer)
        self._recal.set()

    def status_message(self) -> bytes:
        """The framed STATUS answer, computed at most every STATUS_CACHE_S."""
        now = time.monotonic()
        cached = self._status_cache
        if cached is None or now - cached[0] >= STATUS_CACHE_S:
            cached = self._status_cache = (
                now, protocol.frame_message(protocol.encode(protocol.Status(self.status()))))
        return cached[1]

    def push_status(self) -> None:
        self._status_cache = None
        fields = self.status()
        for c in list(self.connections):
            if c.session.established and not c.closing:
                c.send(protocol.Status(fields))

    # ------------------------------------------------------------------ status

    def status(self) -> dict:
        now = time.monotonic()
        recent = [t for t in self._processed_at.copy() if now - t <= 2.0]
        fps = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 2 and \
            recent[-1] > recent[0] else 0.0
        lat = self._latency.copy()  # deque.copy is atomic under the GIL; the tracker appends
        jitter = []
        if lat:
            med = float(np.median(lat))
            jitter = [abs(v - med) for v in lat]
        established = [c for c in self.connections if c.session.established]
        return {
            "state": self.state,
            "source": self.capture.description,
            "source_detail": self.capture.detail if self.state != "running" else "",
            "tracking": self.tracking,
            "tracking_reason": self.tracking_reason,
            "calibrated": self.calibration is not None,
            "epoch": self.calibration.epoch if self.calibration is not None else -1,
            "fps": round(fps, 2),
            "frames": {
                "captured": self.capture.captured,
                "dropped": self.capture.dropped,
                "processed": self.processed,
                "sent": self.sent_frames,
                "tracker_errors": self.pipeline_errors,
                "source_failures": self.capture.failures,
                "late": self.late_frames,
            },
            "clients": {
                "connected": len(self.connections),
                "established": len(established),
                "subscribed": len(self._targets),
                "max": self.limits.max_clients,
            },
            "rejected": dict(self.counters),
            "udp_inbound_dropped": self._udp.inbound if self._udp else 0,
            "udp_send_errors": self._udp.send_errors if self._udp else 0,
            "send_delay_ms": self.send_delay_ns / 1e6,
            "send_latency_ms": _percentiles_ms(lat),
            "send_jitter_ms": _percentiles_ms(jitter),
            "fanout_first_ms": _percentiles_ms(self._first_latency.copy()),
            "process_ms": _percentiles_ms(self._process_ns.copy()),
            "cpu_seconds": round(time.process_time(), 4),
            "uptime_s": round(now - self._started_mono, 3),
            "session_id": self.session_id.hex(),
            "auth": self.psk is not None,
            "recording": self._record_name,
            **({"recording_video": self.video_recorder.status()}
               if self.video_recorder is not None else {}),
            "outputs": self.outputs.status() if self.outputs is not None else {},
            **({"room": self.room.status()} if self.room is not None else {}),
            "version": __version__,
        }


def new_session_id() -> bytes:
    return os.urandom(8)


def _listen_socket(host: str, port: int):
    """The TCP listening socket. ``::`` (or any IPv6 address given as "any") listens
    dual-stack, IPv4 clients included; asyncio alone would make it IPv6-only."""
    import socket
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
