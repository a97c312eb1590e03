"""``serve --preview``: the daemon serves while a window shows what its tracker sees.

The daemon runs as without a window, on a thread of its own (its event loop,
capture and tracker threads); the window has the main thread, as windowing
systems want. The tracker thread drops each tracked frame into a one-item
hand-off (:class:`~tracker_server.daemon.source_loop.NewestView`) and goes on;
the window takes the newest when the display is ready for a picture, and
decodes and draws it on its own thread, so a window that is slow, covered or
stuck costs pictures, never a frame of the stream. R asks for a recalibration
through the daemon's own path (the countdown, then a new epoch for every
client); closing the window, Q, Esc, SIGINT and SIGTERM stop the daemon as
SIGINT alone does without a preview. With no display the pictures are drawn
offscreen (and kept with ``--screenshot-dir``).
"""

from __future__ import annotations

import asyncio
import logging
import signal
import threading
import time
from collections.abc import Callable, Coroutine
from typing import TYPE_CHECKING, Any

import numpy as np

from tracker_server.cli.preview_window import FaceKeeper, Screenshots, has_display, run_offscreen, run_window
from tracker_server.cli.tracker_view import draw_tracker_view
from tracker_server.daemon.source_loop import NewestView

if TYPE_CHECKING:
    from tracker_server.daemon.service import Daemon

log = logging.getLogger("tracker_server.serve")
KEYS = "R recalibrate   S save my face   Q quit (stops the daemon)"
Serve = Callable[["Daemon", asyncio.Event], Coroutine[Any, Any, int]]
RunLoop = Callable[[Coroutine[Any, Any, int]], int]
DISPLAY_INTERVAL_S = 1.0 / 60  # how often the window looks for a new picture


class DaemonFeed:
    """The window's pictures: the daemon's newest tracked frame, drawn on the window's thread.

    Parameters
    ----------
    daemon : Daemon
        Not started yet: the feed attaches its hand-off to the source loop.
    """

    def __init__(self, daemon: Daemon, face: FaceKeeper | None = None):
        self.daemon = daemon
        self.view = daemon.source.view = NewestView()
        self.done = threading.Event()  # the daemon has stopped
        self.shown = 0
        self.face = face or FaceKeeper(say=lambda text: log.info("%s", text))

    def picture(self, now: float) -> np.ndarray | None:
        item = self.view.take()
        if item is None:
            return None
        image: Any = item.frame.image
        if not isinstance(image, np.ndarray):  # a camera frame decoded only where tracked
            image = image.full()
        self.shown += 1
        self.face.offer(image, item.result)
        return draw_tracker_view(image, item.result, countdown=item.countdown, keys=KEYS)

    def press_recalibrate(self, now: float) -> None:
        self.daemon.recalibrate_threadsafe("the preview")

    def press_save(self, now: float) -> None:
        self.face.save()

    @property
    def ended(self) -> bool:
        return self.done.is_set()


class _DaemonThread:
    """``serve(daemon)`` on its own event loop in a thread; :meth:`stop` ends it like SIGINT."""

    def __init__(self, daemon: Daemon, feed: DaemonFeed, serve: Serve, run_loop: RunLoop):
        self.daemon, self.feed = daemon, feed
        self._serve, self._run_loop = serve, run_loop
        self.loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._stopping = threading.Event()
        self.result: int | None = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._main, name="daemon", daemon=True)

    def _main(self) -> None:
        async def main() -> int:
            self.loop = asyncio.get_running_loop()
            self._stop = asyncio.Event()
            if self._stopping.is_set():
                self._stop.set()
            return await self._serve(self.daemon, self._stop)

        try:
            self.result = self._run_loop(main())
        except BaseException as e:  # handed to the main thread, which reports it
            self.error = e
        finally:
            self.feed.done.set()

    def stop(self) -> None:
        self._stopping.set()
        loop, stop = self.loop, self._stop
        if loop is not None and stop is not None:
            try:
                loop.call_soon_threadsafe(stop.set)
            except RuntimeError:  # the loop has closed: the daemon has stopped already
                pass


def run_with_preview(
    daemon: Daemon,
    serve: Serve,
    run_loop: RunLoop,
    *,
    fps: float,
    shots_dir=None,
    shots_every: int = 1,
) -> int:
    """Serve ``daemon`` until the window closes, SIGINT/SIGTERM or the end of the source.

    ``serve(daemon, stop)`` is the daemon's run until ``stop`` is set, run by
    ``run_loop(coroutine)`` on the daemon's thread (``serve``'s own, passed in so the
    daemon runs exactly as it does without a preview).
    """
    feed = DaemonFeed(daemon)
    runner = _DaemonThread(daemon, feed, serve, run_loop)
    stop = threading.Event()
    shots = Screenshots(shots_dir, shots_every)

    def on_signal(signum, frame) -> None:
        stop.set()
        try:
            import pyglet

            pyglet.app.exit()
        except Exception:  # no window (offscreen): the stop event is enough
            pass

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        runner.thread.start()
        if has_display():
            first = _first_picture(feed, stop)
            if first is not None:
                run_window(
                    feed,
                    first,
                    caption=f"facecast serve {daemon.host}:{daemon.port}",
                    interval=DISPLAY_INTERVAL_S,
                    shots=shots,
                    stop=stop,
                )
        else:
            log.warning(
                "serve --preview: no display (DISPLAY is not set): the preview is drawn offscreen%s",
                f", its pictures kept in {shots.directory}"
                if shots.directory
                else "; --screenshot-dir DIR keeps them",
            )
            run_offscreen(feed, interval=min(DISPLAY_INTERVAL_S, 0.5 / fps), shots=shots, stop=stop)
    finally:
        runner.stop()
        runner.thread.join()
        for s, h in old.items():
            signal.signal(s, h)
    if runner.error is not None:
        raise runner.error
    log.info("preview: %d pictures shown, %d frames not drawn", feed.shown, feed.view.dropped)
    return runner.result or 0


def _first_picture(feed: DaemonFeed, stop: threading.Event) -> np.ndarray | None:
    """Wait for the daemon's first tracked frame (it sizes the window); None when it
    stopped first."""
    while not stop.is_set() and not feed.ended:
        picture = feed.picture(time.monotonic())
        if picture is not None:
            return picture
        stop.wait(0.02)
    return None
