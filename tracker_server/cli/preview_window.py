"""The window that shows what the tracker sees, for ``preview`` and ``serve --preview``.

The window knows nothing of where pictures come from: a :class:`PictureFeed`
gives it the newest picture (or None when nothing new came), takes the R key
and says when it has ended. ``preview`` feeds it from its own pipeline,
``serve --preview`` from the daemon's tracker thread. Without a display the
same feed is drawn offscreen by :func:`run_offscreen`, which can keep the
pictures as PNG files.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import numpy as np

from tracker_server.cli import UserError


class PictureFeed(Protocol):
    """Pictures for the window; every method is called on the window's thread."""

    def picture(self, now: float) -> np.ndarray | None:
        """The newest picture not shown yet, ``(h, w, 3)`` uint8 BGR, or None."""

    def press_recalibrate(self, now: float) -> None:
        """The viewer pressed R."""

    def press_save(self, now: float) -> None:
        """The viewer pressed S: keep the calibration frame as the morph's face (:class:`FaceKeeper`)."""

    @property
    def ended(self) -> bool:
        """True when no more pictures will come (the window closes)."""


FACE_OUT = "my_face.png"  # where S keeps the performer's face for the morph (and .json beside it)


class FaceKeeper:
    """The performer's own face for the client's morph: the newest calibration frame, kept.

    ``offer(image, result)`` for every tracked frame (a pipeline's FrameResult):
    a frame that calibrated is kept, with its bead centres. ``save()`` (key S)
    writes it with the beads painted out as ``path`` and its points beside it
    (facecast_common.face_picture), and says so, or why not, through ``say``.
    """

    def __init__(self, path: str | os.PathLike[str] = FACE_OUT, say: Callable[[str], None] | None = None):
        self.path = Path(path)
        self.say = say or (lambda text: print(f"preview: {text}", file=sys.stderr, flush=True))
        self.frame: tuple[np.ndarray, np.ndarray] | None = None

    def offer(self, image, result) -> None:
        if getattr(result, "new_calibration", None) is not None and image is not None:
            markers = np.asarray(result.markers, float)
            if np.isfinite(markers).all():
                self.frame = (np.array(image, copy=True), markers.copy())

    def save(self) -> Path | None:
        """Write the face picture and its points; the picture's path, or None (said why)."""
        from facecast_common.face_picture import FacePictureError, face_picture, write_face_picture

        if self.frame is None:
            self.say("no calibration yet: face the camera with a relaxed face, then press S")
            return None
        try:
            rgb, points = face_picture(*self.frame)
            png, js = write_face_picture(self.path, rgb, points)
        except FacePictureError as e:
            self.say(f"face not saved: {e}")
            return None
        except OSError as e:
            self.say(f"face not saved: cannot write {self.path}: {e.strerror or e}")
            return None
        except ValueError as e:  # a missing folder, or a link or another user's file in the way
            self.say(f"face not saved: {e}")
            return None
        self.say(
            f"saved your face for the morph to {png} (points {js}); show it with: animation-client --texture {png}"
        )
        return png


def has_display() -> bool:
    """False on a Linux machine with neither an X nor a Wayland display."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class Screenshots:
    """Every ``every``-th picture to ``directory`` as ``preview_NNNNN.png`` (None: none kept)."""

    def __init__(self, directory: str | os.PathLike[str] | None, every: int = 1):
        self.directory = Path(directory) if directory else None
        self.every = every
        self.count = 0  # pictures seen

    def offer(self, picture: np.ndarray) -> None:
        if self.directory is not None and self.count % self.every == 0:
            import cv2

            cv2.imwrite(str(self.directory / f"preview_{self.count:05d}.png"), picture)
        self.count += 1


def run_window(
    feed: PictureFeed,
    first: np.ndarray,
    *,
    caption: str = "facecast preview",
    interval: float = 1.0 / 60,
    shots: Screenshots | None = None,
    stop: threading.Event | None = None,
) -> None:
    """Show ``feed`` in a window (``first`` sizes it) until it ends, Q or Esc, the window
    is closed or ``stop`` is set; returns then. ``interval``: how often to look for a
    new picture (seconds)."""
    import pyglet

    try:
        window = _window_class()(feed, first, caption, shots, stop)
    except pyglet.window.NoSuchConfigException as e:
        raise UserError(f"no OpenGL configuration for a window: {e}") from None
    pyglet.clock.schedule_interval(window.update, interval)
    try:
        pyglet.app.run(1.0 / 60)
    finally:
        pyglet.clock.unschedule(window.update)
        if not window.has_exit:
            window.close()


def run_offscreen(
    feed: PictureFeed,
    *,
    interval: float,
    shots: Screenshots | None = None,
    stop: threading.Event | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> None:
    """Draw ``feed`` with no window every ``interval`` seconds until it ends or ``stop`` is
    set, keeping the pictures in ``shots``."""
    t0 = clock()
    stop = stop or threading.Event()
    while not feed.ended and not stop.is_set():
        picture = feed.picture(clock() - t0)
        if picture is not None and shots is not None:
            shots.offer(picture)
        stop.wait(interval)


def _window_class():
    import pyglet

    class _PreviewWindow(pyglet.window.Window):
        """The newest tracker picture, redrawn on the display's clock."""

        def __init__(self, feed, first, caption, shots, stop):
            h, w = first.shape[:2]
            super().__init__(w, h, caption=caption, resizable=False)
            self.feed, self.shots, self.stop = feed, shots, stop
            self.t0 = time.monotonic()
            self.image: pyglet.image.ImageData | None = None
            self._show(first)

        def _show(self, bgr):
            if self.shots is not None:
                self.shots.offer(bgr)
            rgb = np.ascontiguousarray(bgr[::-1, :, ::-1])  # GL rows run bottom-up
            h, w = rgb.shape[:2]
            self.image = pyglet.image.ImageData(w, h, "RGB", rgb.tobytes(), pitch=w * 3)

        def update(self, dt):
            if self.feed.ended or (self.stop is not None and self.stop.is_set()):
                pyglet.app.exit()
                return
            picture = self.feed.picture(time.monotonic() - self.t0)
            if picture is not None:
                self._show(picture)

        def on_draw(self):
            self.clear()
            if self.image is not None:
                self.image.blit(0, 0)

        def on_key_press(self, symbol, modifiers):
            from pyglet.window import key

            if symbol == key.R:
                self.feed.press_recalibrate(time.monotonic() - self.t0)
            elif symbol == key.S and hasattr(self.feed, "press_save"):
                self.feed.press_save(time.monotonic() - self.t0)
            elif symbol in (key.Q, key.ESCAPE):
                pyglet.app.exit()
                return pyglet.event.EVENT_HANDLED

    return _PreviewWindow
