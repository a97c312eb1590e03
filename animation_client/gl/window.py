"""The client's window: a pyglet ``Window`` subclass showing the faces, driven by one clock.

Handlers are methods: :meth:`ClientWindow.update` (scheduled at the display
rate) takes the input that has arrived and samples the playback at the moment
the frame will be seen, ``on_draw`` draws the faces and the overlay,
``on_refresh`` (after drawing, before the buffers flip) measures the frame
and writes a screenshot, and ``on_key_press`` / the mouse handlers are the
keys and the point editor. The same window runs interactively
(:meth:`run_interactive`, under ``pyglet.app``) or offscreen, stepped by hand
(:meth:`run_stepped`, for ``--headless``).

Import this module only after deciding on headless mode (it imports
``pyglet.window``; :func:`animation_client.gl.view.open_window` decides).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyglet
from pyglet.window import key, mouse

from animation_client.faces.morph_face import MorphFace
from animation_client.faces.points import PointsError
from animation_client.gl.view import FaceWindow, MorphView
from animation_client.options import ClientOptions
from animation_client.playback.overlay import overlay_lines
from animation_client.playback.pacing import DisplayClock, FrameRateMeter, RenderLead
from animation_client.playback.timeline import PlaybackSample

__all__ = ["ClientWindow", "recalibrate"]

Say = Callable[[str], None]


def recalibrate(player: Any, info: Say) -> bool:
    """Key R: ask the daemon to calibrate again (a live session only); True if asked."""
    if hasattr(player, "players"):
        info("recalibration is asked of a daemon: a room's performers press R in their own preview")
        return False
    ask = getattr(getattr(player, "source", None), "request_recalibration", None)
    if ask is None:
        info("recalibration needs a live session with the daemon (--connect)")
        return False
    ask()
    info("asked the daemon to recalibrate: hold a relaxed face, looking at the camera")
    return True


def _save_png(path: Path, rgba: np.ndarray) -> None:
    import cv2

    cv2.imwrite(str(path), cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR))


class ClientWindow(pyglet.window.Window):
    """The faces of ``views`` side by side, following ``player``.

    Parameters
    ----------
    player : Player or RoomStage
        What is played: ``tick(now, display_at)`` gives the sample to show.
    views : list
        The face views (:mod:`animation_client.gl.view`), left to right.
    options : ClientOptions
        The client's options (sizes, rate, frames, screenshots, overlay).
    should_stop : callable
        True once a signal asked the loop to end.
    warn, info : callable
        Where messages for the console go.
    canvas : int
        The morph face's canvas, pixels (to rebuild it after editing points).
    **window_args
        For ``pyglet.window.Window`` (size, caption, config, visibility).
    """

    def __init__(
        self,
        player: Any,
        views: list[Any],
        options: ClientOptions,
        should_stop: Callable[[], bool],
        warn: Say,
        info: Say,
        canvas: int,
        layout: Any = None,
        **window_args: Any,
    ):
        super().__init__(**window_args)
        self.player = player
        self.options = options
        self.should_stop = should_stop
        self.warn, self.info = warn, info
        self.morph_canvas = canvas
        names = (lambda: list(player.names)) if hasattr(player, "players") else None
        self.faces = FaceWindow(
            self, views, options.faces.size, options.display.overlay_shown(), layout=layout, names=names
        )
        self.morph_view: MorphView | None = next((v for v in self.faces.views if v.name == "morph"), None)
        self.sample: PlaybackSample | None = None
        self.frames = 0
        self.t0 = time.monotonic()
        self.rate = FrameRateMeter(initial=float(options.playback.fps))
        self.lead = RenderLead()
        shots = options.display.screenshot_dir
        self.shots = Path(shots) if shots else None
        self._fast_now: float | None = None  # --fast: the stepped clock, else wall time
        self._r0 = 0.0

    # -- state ------------------------------------------------------------------

    def update(self, dt: float) -> None:
        """Take the input due now and sample the playback for the frame about to be drawn.

        One clock, the display's: each frame takes what has arrived and samples
        the playback at the moment the frame will be seen (now plus the time a
        frame takes to render), so it shows the newest state; input never
        blocks it (the network thread only fills a queue).
        """
        self._r0 = time.perf_counter()
        fast = self._fast_now is not None
        now = self._fast_now if fast else time.monotonic() - self.t0
        assert now is not None
        self.sample = self.player.tick(now, None if fast else now + self.lead.lead)
        self.faces.update(self.sample.params, now, self.sample.pose, getattr(self.sample, "eyes", None))
        self.rate.add(time.monotonic())

    def finished(self) -> bool:
        """True when the loop should end: asked to, the input failed, or --frames were shown."""
        frames = self.options.display.frames
        return (
            self.should_stop()
            or self.player.fatal is not None
            or (frames is not None and self.frames >= frames)
        )

    # -- events ------------------------------------------------------------------

    def on_draw(self) -> None:
        """Draw the faces, the stream-state indicator and (if shown) the overlay."""
        sample = self.sample
        lines = (
            overlay_lines(
                self.player, sample, self.rate.rate(time.monotonic()), self.options.playback.jitter_ms
            )
            if self.faces.overlay
            else []
        )
        players = getattr(self.player, "players", None)
        place_stats = None if players is None else [p.stats if p is not None else None for p in players]
        self.faces.draw(sample, self.player.stats, lines, place_stats)

    def on_refresh(self, dt: float) -> None:
        """After drawing, before the flip: time the frame, write its screenshot if due."""
        self.lead.rendered(time.perf_counter() - self._r0)
        if self.shots is not None and self.frames % self.options.display.screenshot_every == 0:
            _save_png(self.shots / f"frame_{self.frames:05d}.png", self.faces.read())
        self.frames += 1

    def on_key_press(self, symbol: int, modifiers: int) -> Any:
        """O overlay, E edit points, S save them, Tab next point, R recalibrate, Esc quit."""
        mv = self.morph_view
        if symbol == key.O:
            self.faces.overlay = not self.faces.overlay
        elif symbol == key.E and mv is not None:
            mv.edit = not mv.edit
        elif symbol == key.S and mv is not None and mv.edit:
            self.save_points()
        elif symbol == key.TAB and mv is not None and mv.edit:
            mv.editor.next()
        elif symbol == key.R:
            recalibrate(self.player, self.info)
        elif symbol == key.ESCAPE:
            pyglet.app.exit()
            return pyglet.event.EVENT_HANDLED
        return None

    def on_mouse_press(self, x: int, y: int, button: int, modifiers: int) -> None:
        """Edit mode: pick the conformation point under the pointer."""
        v, c = self.faces.view_at(x, y)
        if v is self.morph_view and v is not None and v.edit and button == mouse.LEFT:
            v.editor.click(v.face.from_canvas(c))

    def on_mouse_drag(self, x: int, y: int, dx: int, dy: int, buttons: int, modifiers: int) -> None:
        """Edit mode: move the picked point with the pointer."""
        v, c = self.faces.view_at(x, y)
        if v is self.morph_view and v is not None and v.edit:
            v.editor.drag(v.face.from_canvas(c))

    def save_points(self) -> None:
        """Key S: save the edited points (to --points, else face_points.json) and morph with them."""
        mv = self.morph_view
        if mv is None:
            return
        f = self.options.faces
        path = f.points or "face_points.json"
        try:
            conf = mv.editor.save(path)
        except (PointsError, OSError) as e:
            self.warn(f"points not saved: {e}")
            return
        self.info(f"saved conformation points to {path}")
        # Rebuild the morph with the new points (the texture stays).
        mv.face = MorphFace(
            conf, cells=f.grid, canvas=self.morph_canvas, head_motion=f.head_motion, image=mv.texture
        )

    # -- loops -------------------------------------------------------------------

    def _step(self, dt: float) -> None:
        if self.has_exit or self.context is None:  # closed by the user: nothing to draw on
            pyglet.app.exit()
            return
        self.update(dt)
        self.draw(dt)
        if self.finished():
            pyglet.app.exit()

    def run_interactive(self) -> None:
        """Show the window until it is closed, Esc, a signal, an input failure or --frames."""
        if self.morph_view is not None and self.options.faces.edit_points:
            self.morph_view.edit = True
        interval = 1.0 / self.options.playback.fps
        pyglet.clock.schedule_interval(self._step, interval)
        try:
            pyglet.app.run(None)
        finally:
            pyglet.clock.unschedule(self._step)
            self.close()

    def render_frame(self, dt: float) -> None:
        """Draw, time and screenshot one frame, then flip: :meth:`draw` for a window stepped by hand.

        Outside ``pyglet.app`` a window queues the events it dispatches until
        ``dispatch_events``, which would run the drawing after the flip; here the
        handlers are called in order.
        """
        self.switch_to()
        self.on_draw()
        self.on_refresh(dt)
        self.flip()

    def run_stepped(self) -> None:
        """Offscreen: step the loop by hand at the display rate (--fast: as fast as it renders).

        Nothing ties an offscreen surface to a refresh, so its frames start at the
        phase that shows the stream's frames soonest (:class:`DisplayClock`).
        """
        dt = 1.0 / self.options.playback.fps
        fast = self.options.source.fast
        clock = DisplayClock(dt, start=time.monotonic() - self.t0)
        i = 0
        try:
            while not self.finished():
                if fast:
                    self._fast_now = i * dt
                self.update(dt)
                self.render_frame(dt)
                self.dispatch_events()
                i += 1
                if not fast:
                    for t in getattr(self.player, "ready", ()):
                        clock.ready(t)
                    start = clock.advance(time.monotonic() - self.t0)
                    time.sleep(max(0.0, start - (time.monotonic() - self.t0)))
        finally:
            self.close()
