"""The daemon's source loop: capture -> pipeline on the tracker thread.

:class:`SourceLoop` owns the two threads that turn camera frames into tracked
frames. The capture thread (``CaptureThread``) keeps only the newest frame in
its slot; the tracker thread takes it, honours a pending re-calibration
(after the countdown, if one is set), runs the pipeline, and hands what came
out to a :class:`TrackedSink` on the same thread: the camera image (for the
video recording), each new calibration, and each frame packet, held until its
send time when a send delay is set. The sink (the daemon) passes them on to
the recorder and the fan-out without another thread hand-off.

Tracking state (status, reason, counters) is written here on the tracker
thread and only read elsewhere; a tracker bug is counted and logged, never
allowed to end the loop.

A viewer (``serve --preview``) watches through a :class:`NewestView`: the
tracker thread drops each (frame, result) into it and goes on; the viewer takes
the newest when it draws, so a slow or stalled window costs pictures, never
the tracker a wait.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from protocol import CalibrationPacket, FramePacket
from tracker_server.capture.sources import CapturedFrame, CaptureThread
from tracker_server.daemon.recalibration import Countdown
from tracker_server.vision.waiting import Notice

log = logging.getLogger("tracker_server.daemon")

WINDOW = 1024  # frames kept for the per-frame time percentiles in the status
RECALIBRATE_INTERVAL_S = 2.0  # after one ends, the next is honoured no sooner than this, from anyone


class TrackResult(Protocol):
    """What the pipeline returns per frame (``tracker_server.pipeline.FrameResult``)."""

    @property
    def status(self) -> str: ...
    @property
    def reason(self) -> str: ...
    @property
    def packet(self) -> FramePacket | None: ...
    @property
    def new_calibration(self) -> CalibrationPacket | None: ...
    @property
    def pose_quality(self) -> float | None: ...
    @property
    def pose_unsure(self) -> bool: ...


class Tracker(Protocol):
    """The pipeline seam: ``tracker_server.pipeline.Pipeline`` or a stand-in with its surface."""

    def process(self, image: Any, t_us: int) -> TrackResult: ...
    def request_recalibration(self) -> None: ...


@dataclass(frozen=True)
class TrackedView:
    """One tracked frame as a viewer gets it.

    Attributes
    ----------
    frame : CapturedFrame
        The camera frame (its ``image`` an array or a camera frame decoded on demand).
    result : TrackResult
        The pipeline's result for it.
    countdown : str
        The recalibration countdown to show ("" when none is running).
    """

    frame: CapturedFrame
    result: Any
    countdown: str


class NewestView:
    """A one-item mailbox from the tracker thread to a viewer: ``put`` overwrites, ``take``
    returns the newest item not taken yet, or None. Neither side ever waits for the other."""

    def __init__(self) -> None:
        self._lock = threading.Lock()  # held for two assignments, never across a call
        self._item: TrackedView | None = None
        self.put_count = 0
        self.dropped = 0  # items overwritten before the viewer took them

    def put(self, item: TrackedView) -> None:
        with self._lock:
            if self._item is not None:
                self.dropped += 1
            self._item = item
            self.put_count += 1

    def take(self) -> TrackedView | None:
        with self._lock:
            item, self._item = self._item, None
        return item


class TrackedSink(Protocol):
    """Where the tracker thread's output goes; every method runs on the tracker thread
    and must not block (hand-overs to other threads only)."""

    def on_image(self, frame: CapturedFrame) -> None:
        """A captured frame the tracker took (before tracking)."""

    def on_calibration(self, cal: CalibrationPacket) -> None:
        """A new calibration (epoch); frames of it follow."""

    def on_frame(self, frame: CapturedFrame, packet: FramePacket, cal: CalibrationPacket) -> None:
        """A tracked frame's packet, due to be sent now."""


class LagWatch:
    """Says when tracking falls behind its source, whatever the cause (sans-I/O: ``now`` in s).

    Every ``window_s`` :meth:`update` compares the frames the source delivered with
    the frames tracked: below ``ratio`` of them (the rest were dropped at capture
    because the tracker was busy: a slow machine, another program, an output that
    takes the CPU) it returns one line saying so, and one when it keeps up again.
    """

    def __init__(self, window_s: float = 2.0, ratio: float = 0.8, min_rate: float = 4.0):
        self.window_s, self.ratio, self.min_rate = window_s, ratio, min_rate
        self.behind = False
        self.rates = (0.0, 0.0)  # (source, tracked) frames/s over the last window
        self._mark: tuple[float, int, int] | None = None

    def update(self, now: float, captured: int, processed: int) -> str | None:
        if self._mark is None:
            self._mark = (now, captured, processed)
            return None
        t0, c0, p0 = self._mark
        dt = now - t0
        if dt < self.window_s:
            return None
        self._mark = (now, captured, processed)
        src, done = (captured - c0) / dt, (processed - p0) / dt
        self.rates = (src, done)
        behind = src >= self.min_rate and done < self.ratio * src
        if behind == self.behind:
            return None
        self.behind = behind
        if behind:
            return (
                f"the tracker is falling behind its source: {done:.1f} of {src:.1f} frames/s "
                "tracked, the rest dropped; something takes this machine's CPU (another "
                "program, an output such as --vts, too large a camera mode)"
            )
        return f"the tracker keeps up with its source again ({done:.1f} of {src:.1f} frames/s)"


class SourceLoop:
    """Capture and tracking threads of one daemon run.

    Parameters
    ----------
    capture : CaptureThread
        Not yet started; :meth:`start` starts it, :meth:`stop` and :meth:`join` end it.
    pipeline : Tracker
        ``process(image, t_us)`` and ``request_recalibration()``.
    sink : TrackedSink
        Receives images, calibrations and frame packets on the tracker thread.
    send_delay_ms : float
        0: hand each frame on as soon as it is tracked. > 0: hold it until this long
        after its capture tick (frames tracked later go at once, counted ``late_frames``).
    recalibrate_countdown_s : float
        > 0: a re-calibration request starts a countdown ("hold a relaxed face: 3, 2, 1")
        and the pipeline calibrates after it; 0: on the next frame.
    """

    def __init__(
        self,
        capture: CaptureThread,
        pipeline: Tracker,
        sink: TrackedSink,
        *,
        send_delay_ms: float = 0.0,
        recalibrate_countdown_s: float = 0.0,
    ):
        self.capture = capture
        self.pipeline = pipeline
        self._sink = sink
        self.send_delay_ns = round(send_delay_ms * 1e6)
        self._countdown = Countdown(recalibrate_countdown_s) if recalibrate_countdown_s > 0 else None
        self.recalibration = threading.Event()  # set: re-calibrate (or count down) next frame
        self._last_recal = -RECALIBRATE_INTERVAL_S
        self.recalibrations_joined = 0  # requests served by the re-calibration under way
        # "idle", "requested" (the tracker thread has not taken it yet), "counting down",
        # "calibrating" (waiting for a frame that calibrates); for the STATUS
        self.recalibration_state = "idle"
        self.view: NewestView | None = None  # set before start to let a viewer watch
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        self.calibration: CalibrationPacket | None = None
        self.processed = 0
        self.pipeline_errors = 0
        self.late_frames = 0
        self.tracking = "none"
        self.tracking_reason = ""
        self.pose_quality: float | None = None  # the last frame's (STATUS)
        self.pose_unsure = False
        self._waiting = Notice()  # rate-limits "looking for beads: ..." on stderr
        self.process_ns: collections.deque[int] = collections.deque(maxlen=WINDOW)
        self.processed_at: collections.deque[float] = collections.deque(maxlen=128)  # monotonic s
        self.lag = LagWatch()

    # ------------------------------------------------------------------ control (event loop)

    def start(self, loop: asyncio.AbstractEventLoop, on_capture_state: Callable[[str, str], None]) -> None:
        """Start capture and tracking; capture state changes are handed to ``on_capture_state``
        on ``loop`` (never on the capture thread)."""

        def relay(state: str, detail: str) -> None:
            try:
                loop.call_soon_threadsafe(on_capture_state, state, detail)
            except RuntimeError:  # the loop is closed: we are shutting down
                pass

        self.capture.on_state = relay
        self.capture.start()
        self._worker = threading.Thread(target=self._track_loop, name="tracker", daemon=True)
        self._worker.start()

    def stop(self) -> None:
        """Ask both threads to end (returns at once; :meth:`join` waits)."""
        self._stop.set()
        self.capture.stop_event.set()
        self.capture.slot.close()

    def join(self, timeout: float = 3.0) -> None:
        """Wait for both threads (blocking: call it off the event loop)."""
        self.capture.stop(timeout=timeout)
        if self._worker is not None:
            self._worker.join(timeout)

    def request_recalibration(self, now: float) -> bool:
        """Ask for a new calibration; False (ignored) within RECALIBRATE_INTERVAL_S of the
        end of the last one, so no client can keep the face re-calibrating.

        A request while one is under way (requested, counting down, calibrating) joins it:
        True, and nothing restarts, so a stream of requests can never hold the countdown
        back and every asker gets the calibration that ends it.
        """
        if self.recalibration_state != "idle":
            self.recalibrations_joined += 1
            return True
        if now - self._last_recal < RECALIBRATE_INTERVAL_S:
            return False
        self._last_recal = now
        self.recalibration_state = "requested"
        self.recalibration.set()
        return True

    def recalibration_fields(self, now: float) -> dict[str, Any]:
        """The STATUS ``recalibration`` map: its state, the countdown's length, and how
        long until another request would be honoured (seconds)."""
        seconds = self._countdown.seconds if self._countdown is not None else 0.0
        retry = max(0.0, RECALIBRATE_INTERVAL_S - (now - self._last_recal))
        return {"state": self.recalibration_state, "countdown_s": seconds, "retry_in_s": round(retry, 3)}

    # ------------------------------------------------------------------ figures (any thread)

    @property
    def fps(self) -> float:
        """Frames tracked per second over the last two seconds."""
        now = time.monotonic()
        recent = [t for t in self.processed_at.copy() if now - t <= 2.0]
        if len(recent) > 2 and recent[-1] > recent[0]:
            return (len(recent) - 1) / (recent[-1] - recent[0])
        return 0.0

    # ------------------------------------------------------------------ tracker thread

    def _track_loop(self) -> None:
        slot = self.capture.slot
        while not self._stop.is_set():
            frame = slot.take(timeout=0.25)
            line = self.lag.update(time.monotonic(), self.capture.captured, self.processed)
            if line:
                (log.warning if self.lag.behind else log.info)("%s", line)
            if frame is None or self._stop.is_set():
                if slot.closed:  # the source ended: nothing more will come
                    self._stop.wait(0.25)
                continue
            if self.recalibration.is_set():
                self.recalibration.clear()
                if self._countdown is None:
                    self.recalibration_state = "calibrating"
                    self.pipeline.request_recalibration()
                else:
                    self.recalibration_state = "counting down"
                    self._countdown.start(time.monotonic())
            if self._countdown is not None and self._countdown.poll(time.monotonic()):
                self.recalibration_state = "calibrating"
                self.pipeline.request_recalibration()
            t0 = time.perf_counter_ns()
            result: TrackResult | None
            try:
                result = self.pipeline.process(frame.image, frame.t_us)
                err = None
            except Exception as e:  # a tracker bug must not take the daemon down
                result, err = None, e
            dt = time.perf_counter_ns() - t0
            if self._stop.is_set():
                break
            self._sink.on_image(frame)
            self.on_result(frame, result, err, dt)

    def on_result(
        self, frame: CapturedFrame | None, result: TrackResult | None, err: Exception | None, dt_ns: int
    ) -> None:
        """Count one tracked frame, note the tracking state, pass on its calibration and packet.

        ``frame`` may be None only for a result without a packet (nothing to send).
        """
        self.processed += 1
        self.process_ns.append(dt_ns)
        self.processed_at.append(time.monotonic())
        if err is not None or result is None:
            self.pipeline_errors += 1
            if self.pipeline_errors == 1 or self.pipeline_errors % 1000 == 0:
                log.error(
                    "tracker failed on frame %d (%d failures so far): %s: %s",
                    frame.index if frame is not None else -1,
                    self.pipeline_errors,
                    type(err).__name__,
                    err,
                )
            return
        if result.status != self.tracking:
            log.info(
                "tracking %s -> %s%s",
                self.tracking,
                result.status,
                f" ({result.reason})" if result.reason else "",
            )
            self.tracking = result.status
        self.tracking_reason = result.reason
        self.pose_quality = result.pose_quality
        self.pose_unsure = result.pose_unsure
        countdown = ""
        if self._countdown is not None and self._countdown.running:
            # what the performer should do now, for every client's overlay (STATUS)
            countdown = self.tracking_reason = self._countdown.text(time.monotonic())
        view = self.view
        if view is not None and frame is not None:
            view.put(TrackedView(frame, result, countdown))
        if result.status == "searching" and result.reason.startswith("looking for"):
            line = self._waiting.update(result.reason, time.monotonic())
            if line:
                log.warning("%s", line)
        if result.new_calibration is not None:
            # The sink hands it to the recording before any frame of the new epoch; clients
            # get it over TCP from the loop (frames that overtake it are flagged uncalibrated
            # by their receiver until it arrives).
            new = self.calibration = result.new_calibration
            if self.recalibration_state == "calibrating":
                self.recalibration_state = "idle"
                self._last_recal = time.monotonic()  # the interval runs from the end
            log.info("calibrated: epoch %d, image %dx%d", new.epoch, *new.image_size)
            self._sink.on_calibration(new)
        cal = self.calibration
        if result.packet is not None and cal is not None and frame is not None:
            if self.send_delay_ns:
                wait = frame.mono_ns + self.send_delay_ns - time.monotonic_ns()
                if wait > 0:
                    self._stop.wait(wait / 1e9)
                else:
                    self.late_frames += 1
            self._sink.on_frame(frame, result.packet, cal)
