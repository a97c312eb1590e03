"""Frame sources and the capture thread that keeps only the newest frame.

A *source* yields ``(image_bgr, t_us)`` pairs, one per captured frame:

- :class:`DeviceSource`: a V4L2 device or webcam through OpenCV (CAP_V4L2 on
  Linux), asking for a size, frame rate and MJPG and logging what it got.
- :class:`FileSource`: a video file, paced at its frame rate (or as fast as
  possible), optionally looping.

Cameras and Motion-JPEG files deliver their frames undecoded (``encoded``,
the default): the Motion JPEG bytes or raw YUYV as a frame object of
:mod:`tracker_server.capture.frames`, which the pipeline decodes only where the
tracker looks. Other files and the synthetic performer deliver BGR images.
- :class:`SyntheticSource`: the synthetic performer, paced at its frame rate.

:class:`CaptureThread` reads a source off the event loop and publishes each
frame into a one-frame slot: the consumer always takes the newest frame, a
frame that was overwritten before anybody took it is counted as dropped, and
no queue can build up behind slow processing. When the source fails it is
closed and re-opened with exponential back-off; the thread never gives up.

Times: ``t_us`` is the capture time in microseconds on the daemon's clock
(:class:`FrameClock`: wall time at start plus monotonic time since), so it is
both monotonic and comparable with other machines' wall clocks.
"""

from __future__ import annotations

import collections
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

log = logging.getLogger("tracker_server.capture")


# The largest frame the daemon and `track` accept (pixels per side). Tracking needs a
# face a few hundred pixels wide; a 10000x10000 video would cost ~1.2 GB of frame
# buffers for nothing. Larger sources are refused when opened.
MAX_FRAME_SIDE = 4096

# OpenCV's FOURCC code of Motion JPEG: the four characters as a little-endian integer
# (what cv2.VideoWriter.fourcc("M", "J", "P", "G") returns).
MJPG_FOURCC = int.from_bytes(b"MJPG", "little")


def check_frame_size(w: int, h: int, what: str) -> None:
    """Raise SourceError when a ``w`` x ``h`` frame is larger than :data:`MAX_FRAME_SIDE`."""
    if w > MAX_FRAME_SIDE or h > MAX_FRAME_SIDE:
        raise SourceError(
            f"{what} has {w}x{h} frames; the tracker takes at most "
            f"{MAX_FRAME_SIDE} pixels per side: scale the video down first "
            f"(e.g. ffmpeg -i IN -vf scale=1280:-2 OUT)"
        )


def check_delivered_size(frame, what: str) -> None:
    """:func:`check_frame_size` on a delivered frame: an image array or an undecoded frame."""
    if isinstance(frame, np.ndarray):
        if frame.ndim >= 2:
            check_frame_size(frame.shape[1], frame.shape[0], what)
        return
    size = getattr(frame, "size", None)
    if size:
        check_frame_size(int(size[0]), int(size[1]), what)


class SourceError(Exception):
    """The source cannot deliver frames; the message names it and says what to do."""


class EndOfSource(Exception):
    """A finite source (a file without --loop) has delivered its last frame."""


class FrameClock:
    """Microsecond capture times: wall clock at creation plus monotonic time since."""

    def __init__(self):
        self._mono0 = time.monotonic_ns()
        self._wall0_us = time.time_ns() // 1000

    def us_of(self, mono_ns: int) -> int:
        return self._wall0_us + (mono_ns - self._mono0) // 1000

    def now_us(self) -> int:
        return self.us_of(time.monotonic_ns())


@dataclass(frozen=True, slots=True)
class CapturedFrame:
    """One captured frame.

    Attributes
    ----------
    index : int
        Capture count since the daemon started (gaps are frames dropped at capture).
    image : np.ndarray, shape (h, w, 3), uint8, or a frame of tracker_server.capture.frames
        BGR image, or the camera's undecoded frame (Motion JPEG, YUYV).
    mono_ns : int
        ``time.monotonic_ns()`` at capture (the frame clock tick, for paced sources).
    t_us : int
        Capture time on the daemon's :class:`FrameClock`.
    """

    index: int
    image: np.ndarray
    mono_ns: int
    t_us: int


# --------------------------------------------------------------------------- specs


@dataclass(frozen=True)
class SourceSpec:
    kind: str  # "v4l2" | "webcam" | "file" | "synthetic"
    target: str  # device path, index, file path or scenario name

    def __str__(self) -> str:
        return f"{self.kind}:{self.target}"


def parse_source(text: str) -> SourceSpec:
    """``v4l2:/dev/video0``, ``webcam:0`` (``webcam:0:msmf``), ``webcam:NAME``, ``file:PATH``,
    ``synthetic[:SCENARIO]``."""
    kind, _, rest = text.partition(":")
    if kind == "synthetic":
        return SourceSpec("synthetic", rest or "demo")
    if kind == "v4l2" and rest:
        return SourceSpec("v4l2", rest)
    if kind == "webcam" and rest.partition(":")[0].isdigit():
        from tracker_server.capture.backend import parse_webcam

        try:
            parse_webcam(rest)
        except ValueError as e:
            raise SourceError(str(e)) from None
        return SourceSpec("webcam", rest)
    if kind == "file" and rest:
        return SourceSpec("file", rest)
    if kind == "webcam" and rest.strip():  # a camera by its name, as tracker-server cameras says it
        from tracker_server.capture.backend import find_camera

        try:
            return parse_source(find_camera(rest))
        except ValueError as e:
            raise SourceError(str(e)) from None
    raise SourceError(
        f"unknown source {text!r}: use v4l2:/dev/videoN, webcam:N, webcam:NAME, file:PATH or "
        "synthetic[:SCENARIO]"
    )


def list_video_devices() -> list[str]:
    """Video devices present, as ``/dev/videoN (name)`` strings, in numeric order."""
    from tracker_server.capture.backend import linux_nodes

    return [f"{dev} ({name})" if name else dev for dev, name in linux_nodes()]


def _devices_hint() -> str:
    from tracker_server.capture import backend as capture_backend

    if not capture_backend.current_platform().startswith("linux"):
        return capture_backend.cameras_hint()
    devs = list_video_devices()
    return (
        ("video devices present: " + ", ".join(devs))
        if devs
        else "no video devices are present (/dev/video* is empty; is the camera plugged in?)"
    )


# --------------------------------------------------------------------------- sources

MAX_DAMAGED_IN_A_ROW = 30  # undecodable frames skipped before the source counts as failed


class Source:
    """Interface: ``read()`` blocks until the next frame and returns ``(image, mono_ns)``.

    Raises :class:`SourceError` when the source fails, :class:`EndOfSource`
    when a finite source is exhausted.
    """

    description = "source"
    fps: float | None = None
    paced = True  # frames come at the source's own rate (False: as fast as they are read)

    def read(self) -> tuple[np.ndarray, int]:
        raise NotImplementedError

    def close(self) -> None:
        pass


class _Pacer:
    """Sleeps until frame i's tick ``start + i / fps``, never in bursts after a stall."""

    def __init__(self, fps: float, stop: threading.Event | None = None):
        self.period_ns = round(1e9 / fps)
        self.next_ns: int | None = None
        self.stop = stop
        self.skipped = 0

    def wait(self) -> int:
        now = time.monotonic_ns()
        if self.next_ns is None:
            self.next_ns = now
        delay = self.next_ns - now
        if delay > 0:
            if self.stop is not None:
                self.stop.wait(delay / 1e9)
            else:
                time.sleep(delay / 1e9)
        elif -delay > self.period_ns:
            # More than a period late (a stall): re-anchor rather than catch up in a burst.
            self.skipped += -delay // self.period_ns
            self.next_ns = now
        tick = self.next_ns
        self.next_ns += self.period_ns
        return tick


def _open_device(cv2, spec: SourceSpec):
    """Open a ``v4l2:`` or ``webcam:`` spec with the platform's backend (capture_backend)."""
    from tracker_server.capture import backend as cb

    if spec.kind == "v4l2":
        path = spec.target
        if not os.path.exists(path):
            raise SourceError(f"video device {path} does not exist; {_devices_hint()}")
        cap = cv2.VideoCapture(path, cv2.CAP_V4L2)
        if cap.isOpened():
            return cap, path
        cap.release()
        tried = "V4L2"
    else:
        index, api = cb.parse_webcam(spec.target)
        node = cb.device_path(index)
        if node is not None and api in (None, "v4l2") and not os.path.exists(node):
            raise SourceError(f"video device {node} does not exist; {_devices_hint()}")
        path = node or f"camera {index}"
        cap, opened = cb.open_camera(cv2, index, api)
        if cap is not None:
            return cap, path if node else f"{path}, {cb.LABELS[opened]}"
        tried = ", ".join(opened) + cb.permission_hint()
    raise SourceError(
        f"could not open video device {path}: it is busy (another program is "
        f"using it) or not a capture device (tried {tried}); {_devices_hint()}"
    )


class DeviceSource(Source):
    """A camera through ``cv2.VideoCapture``: V4L2 device path or webcam index."""

    def __init__(
        self,
        spec: SourceSpec,
        *,
        size: tuple[int, int] | None = (640, 480),
        fps: float | None = 30.0,
        mjpg: bool = True,
        first_frame_timeout: float = 5.0,
        encoded: bool = True,
    ):
        import cv2

        self.spec = spec
        cap, path = _open_device(cv2, spec)
        self.description = f"{spec} ({path})" if spec.kind == "webcam" else str(spec)
        if mjpg:
            cap.set(cv2.CAP_PROP_FOURCC, MJPG_FOURCC)
        if size:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, size[0])
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, size[1])
        if fps:
            cap.set(cv2.CAP_PROP_FPS, fps)
        got_w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        got_h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        try:
            check_frame_size(got_w, got_h, f"video device {path}")
        except SourceError:
            cap.release()
            raise
        got_fps = cap.get(cv2.CAP_PROP_FPS)
        fcc = int(cap.get(cv2.CAP_PROP_FOURCC))
        fourcc = "".join(chr((fcc >> (8 * i)) & 0xFF) for i in range(4)).strip("\0") or "?"
        log.info(
            "device %s gave %dx%d at %.1f fps %s (asked %s at %s fps%s)",
            path,
            got_w,
            got_h,
            got_fps,
            fourcc,
            f"{size[0]}x{size[1]}" if size else "default",
            fps or "default",
            " MJPG" if mjpg else "",
        )
        self.fps = got_fps or fps
        self.fourcc = fourcc
        self.damaged = 0
        self._first = None
        self._cap = cap
        self._path = path
        # The camera's own bytes (MJPG or YUYV), decoded later only where the tracker looks.
        self.encoded = bool(encoded and fourcc in ("MJPG", "YUYV") and cap.set(cv2.CAP_PROP_CONVERT_RGB, 0))
        # A device that opens but never delivers (wrong node, e.g. a metadata node) is an error now.
        deadline = time.monotonic() + first_frame_timeout
        while True:
            ok, img = cap.read()
            if ok and img is not None:
                self._first = self._wrap(img)
            if self._first is not None:
                break
            if time.monotonic() > deadline:
                cap.release()
                raise SourceError(
                    f"video device {path} opened but yields no frames "
                    f"(is it a metadata node?); {_devices_hint()}"
                )
            time.sleep(0.05)

    def _wrap(self, img):
        """The camera's buffer as a frame, or None if it is damaged (skipped, counted)."""
        if not self.encoded:
            return img
        from tracker_server.capture.frames import FrameError, from_capture

        try:
            return from_capture(img)
        except FrameError as e:
            self.damaged += 1
            if self.damaged == 1 or self.damaged % 100 == 0:
                log.warning(
                    "video device %s: damaged frame skipped (%d so far): %s", self._path, self.damaged, e
                )
            return None

    def read(self):
        if self._first is not None:
            img, self._first = self._first, None
            return img, time.monotonic_ns()
        for _ in range(MAX_DAMAGED_IN_A_ROW):
            ok, img = self._cap.read()
            if not ok or img is None:
                raise SourceError(f"video device {self._path} stopped delivering frames (unplugged?)")
            frame = self._wrap(img)
            if frame is not None:
                # A camera may change mode mid-session: the size is checked on every frame.
                check_delivered_size(frame, f"video device {self._path}")
                return frame, time.monotonic_ns()
        raise SourceError(
            f"video device {self._path} delivers only damaged frames "
            f"({MAX_DAMAGED_IN_A_ROW} in a row); try --no-mjpg or another --size"
        )

    def close(self):
        self._cap.release()


def _open_raw_jpeg(cv2, path: str):
    """A capture of ``path`` returning its packets undecoded, if they are JPEG frames."""
    cap = cv2.VideoCapture(path, cv2.CAP_FFMPEG)
    if not cap.isOpened():
        return None
    if int(cap.get(cv2.CAP_PROP_FOURCC)) != MJPG_FOURCC or not cap.set(cv2.CAP_PROP_FORMAT, -1):
        cap.release()
        return None
    return cap


class FileSource(Source):
    """A video file, paced at its own frame rate unless ``fast``; ``loop`` restarts it."""

    def __init__(
        self,
        path: str,
        *,
        fast: bool = False,
        loop: bool = False,
        stop: threading.Event | None = None,
        encoded: bool = True,
    ):
        import cv2

        self._cv2 = cv2
        self.path = path
        self.description = f"file:{path}"
        if not os.path.exists(path):
            raise SourceError(f"video file {path} does not exist; check the path after file:")
        cap = _open_raw_jpeg(cv2, path) if encoded else None
        self.encoded = cap is not None
        if cap is None:
            cap = cv2.VideoCapture(path)
        if not cap.isOpened():
            raise SourceError(f"could not open video file {path}: not a video OpenCV can decode")
        try:
            check_frame_size(
                int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0),
                int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0),
                f"video file {path}",
            )
        except SourceError:
            cap.release()
            raise
        fps = cap.get(cv2.CAP_PROP_FPS)
        if not fps or fps <= 0 or fps > 1000:
            log.warning("video file %s has no usable frame rate (%r); pacing at 30 fps", path, fps)
            fps = 30.0
        log.info(
            "video file %s: %.3g fps%s",
            path,
            fps,
            ", Motion JPEG decoded where tracked" if self.encoded else "",
        )
        self.fps = fps
        self.fast, self.loop = fast, loop
        self.paced = not fast
        self._cap = cap
        self._pacer = None if fast else _Pacer(fps, stop)
        self._delivered = 0
        self.damaged = 0
        self._damaged_run = 0

    def read(self):
        ok, img = self._cap.read()
        if not ok or img is None:
            if self._delivered == 0:
                raise SourceError(f"video file {self.path} yields no frames")
            if not self.loop:
                raise EndOfSource(f"end of video file {self.path}")
            self._cap.release()
            self._cap = (
                _open_raw_jpeg(self._cv2, self.path) if self.encoded else self._cv2.VideoCapture(self.path)
            )
            ok, img = (False, None) if self._cap is None else self._cap.read()
            if not ok or img is None:
                raise SourceError(f"video file {self.path} could not be read again for --loop")
        if self.encoded:
            from tracker_server.capture.frames import FrameError, JpegFrame

            try:
                img = JpegFrame(img)
            except FrameError as e:
                self.damaged += 1
                if self.damaged == 1 or self.damaged % 100 == 0:
                    log.warning(
                        "video file %s: damaged frame skipped (%d so far): %s", self.path, self.damaged, e
                    )
                self._damaged_run += 1
                if self._damaged_run >= MAX_DAMAGED_IN_A_ROW:
                    raise SourceError(
                        f"video file {self.path}: {self._damaged_run} frames in a row cannot be decoded ({e})"
                    ) from None
                return self.read()
            self._damaged_run = 0
        check_delivered_size(img, f"video file {self.path}")  # the header may lie
        self._delivered += 1
        tick = self._pacer.wait() if self._pacer else time.monotonic_ns()
        return img, tick

    def close(self):
        self._cap.release()


class SyntheticSource(Source):
    """The synthetic performer, rendered one frame ahead and published on its frame clock."""

    def __init__(
        self,
        scenario: str = "demo",
        *,
        seed: int = 0,
        fps: float = 30.0,
        stop: threading.Event | None = None,
        fast: bool = False,
    ):
        from tracker_server.synthetic import performer as synthetic

        if scenario not in synthetic.SCENARIOS:
            raise SourceError(
                f"unknown synthetic scenario {scenario!r}: choose one of "
                + ", ".join(sorted(synthetic.SCENARIOS))
            )
        self.performer = synthetic.SyntheticPerformer(scenario, seed=seed, fps=fps)
        self.description = f"synthetic:{scenario}"
        self.fps = fps
        self.paced = not fast
        self._pacer = None if fast else _Pacer(fps, stop)
        self._i = 0
        self._n = self.performer.n_frames

    def read(self):
        if self._n is not None and self._i >= self._n:
            self._i = 0  # a finite scenario loops: a daemon demo should not run dry
        img = self.performer.frame(self._i).image
        self._i += 1
        # Render first, then wait for the tick: the frame is published on the clock, not late.
        tick = self._pacer.wait() if self._pacer else time.monotonic_ns()
        return img, tick


def _quiet_opencv(cv2) -> None:
    # OpenCV prints its own warnings for every failed open; our errors say it better.
    try:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    except AttributeError:
        pass


def open_source(
    spec: SourceSpec,
    *,
    size=(640, 480),
    fps: float | None = 30.0,
    mjpg=True,
    fast=False,
    loop=False,
    seed=0,
    stop: threading.Event | None = None,
) -> Source:
    """Open the source named by ``spec``; :class:`SourceError` says what is wrong."""
    if spec.kind != "synthetic":
        import cv2

        _quiet_opencv(cv2)
    if spec.kind in ("v4l2", "webcam"):
        return DeviceSource(spec, size=size, fps=fps, mjpg=mjpg)
    if spec.kind == "file":
        return FileSource(spec.target, fast=fast, loop=loop, stop=stop)
    if spec.kind == "synthetic":
        return SyntheticSource(spec.target, seed=seed, fps=fps or 30.0, stop=stop, fast=fast)
    raise SourceError(f"unknown source kind {spec.kind!r}")


# --------------------------------------------------------------------------- capture thread


class NewestFrameSlot:
    """A one-frame mailbox: ``put`` overwrites, ``take`` waits for a frame newer than the last."""

    def __init__(self):
        self._cond = threading.Condition()
        self._frame: CapturedFrame | None = None
        self._closed = False
        self.dropped = 0  # frames overwritten before anybody took them

    def put(self, frame: CapturedFrame) -> None:
        with self._cond:
            if self._frame is not None:
                self.dropped += 1
            self._frame = frame
            self._cond.notify()

    def take(self, timeout: float | None = None) -> CapturedFrame | None:
        with self._cond:
            if self._frame is None and not self._closed:
                self._cond.wait(timeout)
            f, self._frame = self._frame, None
            if f is not None:
                self._cond.notify_all()  # a producer may be waiting for the slot to empty
            return f

    def wait_taken(self, timeout: float) -> bool:
        """Wait until the frame put last has been taken (or the slot closed); False on timeout."""
        with self._cond:
            if self._frame is not None and not self._closed:
                self._cond.wait(timeout)
            return self._frame is None or self._closed

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed


class CaptureThread:
    """Reads a source in a thread into a :class:`NewestFrameSlot`; re-opens it with back-off.

    ``on_state(state, detail)`` is called from the thread on every change of
    ``state``: "running", "waiting for frames" (source failed, retrying) or
    "ended" (a finite source is exhausted; the thread stops).
    """

    def __init__(
        self,
        source: Source | None,
        reopen: Callable[[], Source],
        *,
        clock: FrameClock,
        on_state: Callable[[str, str], None] = lambda s, d: None,
        backoff: tuple[float, float] = (0.5, 8.0),
        stop: threading.Event | None = None,
    ):
        self.slot = NewestFrameSlot()
        self._source = source
        self._reopen = reopen
        self.clock = clock
        self.on_state = on_state
        self.backoff_min, self.backoff_max = backoff
        self.stop_event = stop or threading.Event()
        self.state = "running" if source is not None else "waiting for frames"
        self.captured = 0
        self.failures = 0
        self.reopen_attempts = 0
        self._skipped_closed = 0  # frames a closed source's pacer skipped
        self.description = source.description if source is not None else "source"
        self.detail = self.description if source is not None else ""
        self._ticks: collections.deque[int] = collections.deque(maxlen=256)
        self._rate_logged = False
        self._thread = threading.Thread(target=self._run, name="capture", daemon=True)

    @property
    def rate(self) -> float:
        """Frames per second the source delivered over its last (up to 256) frames."""
        t = self._ticks.copy()
        if len(t) < 3 or t[-1] <= t[0]:
            return 0.0
        return (len(t) - 1) * 1e9 / (t[-1] - t[0])

    @property
    def damaged(self) -> int:
        """Frames the source found damaged and skipped (camera or video file)."""
        return int(getattr(self._source, "damaged", 0) or 0)

    @property
    def dropped(self) -> int:
        skipped = getattr(getattr(self._source, "_pacer", None), "skipped", 0)
        return self.slot.dropped + self._skipped_closed + skipped

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self.stop_event.set()
        self.slot.close()
        self._thread.join(timeout)

    def _set_state(self, state: str, detail: str) -> None:
        self.detail = detail  # kept current, but only a change of state is reported
        if state != self.state:
            self.state = state
            try:
                self.on_state(state, detail)
            except Exception:  # a broken observer must not kill capture
                log.exception("capture state observer failed")

    def _run(self) -> None:
        delay = self.backoff_min
        while not self.stop_event.is_set():
            if self._source is None:
                try:
                    self.reopen_attempts += 1
                    self._source = self._reopen()
                    self.description = self._source.description
                    delay = self.backoff_min
                except SourceError as e:
                    self._set_state("waiting for frames", str(e))
                    self.stop_event.wait(delay)
                    delay = min(delay * 2, self.backoff_max)
                    continue
                except Exception as e:  # an unexpected failure is still only a failed attempt
                    self._set_state("waiting for frames", f"{type(e).__name__}: {e}")
                    self.stop_event.wait(delay)
                    delay = min(delay * 2, self.backoff_max)
                    continue
            try:
                img, mono = self._source.read()
            except EndOfSource as e:
                self._close_source()
                self._set_state("ended", str(e))
                self.slot.close()
                return
            except Exception as e:
                self.failures += 1
                self._close_source()
                self._set_state(
                    "waiting for frames", str(e) if isinstance(e, SourceError) else f"{type(e).__name__}: {e}"
                )
                continue
            if self.stop_event.is_set():
                break
            self._set_state("running", self.description)
            self.slot.put(CapturedFrame(self.captured, img, mono, self.clock.us_of(mono)))
            self.captured += 1
            if not getattr(self._source, "paced", True):
                # Unpaced (a file as fast as possible): as fast as the tracker takes frames,
                # not faster; reading undecoded frames in a spin would only starve it. (A
                # consumer that takes nothing for 50 ms gets the newest frame as usual.)
                self.slot.wait_taken(0.05)
            self._ticks.append(mono)
            if not self._rate_logged and mono - self._ticks[0] >= 2e9:
                # what the camera really gives, which may not be what it was asked for
                self._rate_logged = True
                nominal = getattr(self._source, "fps", None)
                log.info(
                    "source %s delivers %.1f frames/s%s",
                    self.description,
                    self.rate,
                    f" (it reports {nominal:.4g})" if nominal else "",
                )
        self._close_source()

    def _close_source(self) -> None:
        if self._source is not None:
            self._skipped_closed += getattr(getattr(self._source, "_pacer", None), "skipped", 0)
            try:
                self._source.close()
            except Exception:
                pass
            self._source = None
