"""The pyglet side: a window (or an offscreen surface) showing the faces side by side.

Import this only after deciding on headless mode: ``pyglet.options['headless']``
must be set before ``pyglet.window`` is first imported (see :func:`open_window`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from animation_client.faces.cartoon import BACKGROUND, CartoonFace, Part, ellipse, fan
from animation_client.faces.head import HeadMotion
from animation_client.faces.morph_face import MorphFace

HOLD_COLOUR = (255, 170, 0, 255)
EASE_COLOUR = (150, 150, 150, 255)
POINT_COLOUR = (0, 255, 80, 255)
OVERLAY_BACKING = (10, 12, 16, 170)  # translucent, behind the overlay text
SELECTED_COLOUR = (255, 40, 200, 255)


class NoDisplay(Exception):
    """No display to open a window on."""


def open_window(
    width: int,
    height: int,
    headless: bool,
    caption: str = "facecast",
    window_class: Callable[..., Any] | None = None,
    **extra: Any,
) -> Any:
    """A pyglet window (offscreen when ``headless``) with an 8-bit RGBA, GL 3.3 context.

    ``window_class`` is called (after the headless choice is made, so it may import
    ``pyglet.window``) to give the ``pyglet.window.Window`` subclass to make, with
    ``extra`` passed to it; NoDisplay (one line saying what to do) when none can open.
    """
    import os
    import sys

    # Where there is no GPU, Mesa's software rasteriser (llvmpipe) starts a thread per core
    # and keeps them all busy while it draws: on a 2-core PC that also runs the tracker
    # (or a game), every display frame then stalls everything else. A core fewer costs
    # drawing the faces little (one 1024x512 frame: 10.7 ms against 9.1 ms on 2 cores,
    # and capture -> received fell from 5.6 to 2.5 ms in bench_e2e). Read when the driver
    # loads, so before any context; the user's own setting wins.
    os.environ.setdefault("LP_NUM_THREADS", str(max(1, (os.cpu_count() or 2) - 1)))

    import pyglet

    if headless:
        pyglet.options["headless"] = True
    elif sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise NoDisplay(
            "no display (DISPLAY is not set): use --headless to render offscreen, "
            "--no-window to only decode, or run under Xvfb with DISPLAY set"
        )
    from pyglet import gl

    try:
        import pyglet.window
    except Exception as e:  # the shadow window needs a display
        raise NoDisplay(f"cannot open a window ({e}); use --headless to render offscreen") from None
    config = gl.Config(
        major_version=3,
        minor_version=3,
        forward_compatible=True,  # type: ignore[abstract]
        red_size=8,
        green_size=8,
        blue_size=8,
        alpha_size=8,
        double_buffer=True,
    )
    try:
        cls = pyglet.window.Window if window_class is None else window_class()
        return cls(
            width=width,
            height=height,
            caption=caption,
            config=config,
            visible=not headless,
            resizable=False,
            vsync=not headless,
            **extra,
        )
    except pyglet.window.NoSuchConfigException as e:
        raise NoDisplay(f"no OpenGL 3.3 configuration with 8-bit RGBA available: {e}") from None
    except Exception as e:  # pyglet raises several kinds when there is no X display
        if headless:
            raise NoDisplay(f"cannot create an offscreen OpenGL (EGL) context: {e}") from None
        raise NoDisplay(
            f"cannot open a window ({e}); without a display use --headless "
            f"(offscreen), or run under Xvfb with DISPLAY set"
        ) from None


class CartoonView:
    name = "cartoon"

    def __init__(self, face: CartoonFace, head_motion: bool = True):
        self.face = face
        self.canvas = float(face.conformation.size)
        self.parts: list[Part] = []
        self.motion = HeadMotion(enabled=head_motion)
        c = self.canvas
        self.background = Part(
            "background", BACKGROUND, np.array([[[0, 0], [c, 0], [c, c]], [[0, 0], [c, c], [0, c]]], float)
        )

    def update(self, params, now: float, pose=None) -> None:
        self.parts = self.face.frame(params, now, self.motion.update(pose, now))

    def draw(self, r) -> None:
        r.flat.draw([self.background] + self.parts, (self.canvas, self.canvas))


class MorphView:
    name = "morph"

    def __init__(self, face: MorphFace, texture: np.ndarray, canvas: float, head_motion: bool = True):
        self.face = face
        self.texture = texture
        self.canvas = canvas
        self.grid: Any = None  # the GL grid, built on first draw
        self._grid_face: MorphFace | None = None
        self.edit = False
        self.motion = HeadMotion(enabled=head_motion)
        from animation_client.faces.points import PointEditor

        self.editor = PointEditor(face.conformation, pick_radius=12.0 / face.scale[0])

    def update(self, params, now: float, pose=None) -> None:
        if not self.edit:
            self.face.update(params, self.motion.update(pose, now))

    def draw(self, r) -> None:
        from animation_client.gl.render import GridLayer

        if self.grid is None or self._grid_face is not self.face:
            # (Re)built for this face: saving edited points makes a new one.
            self.grid = GridLayer(self.texture, self.face.texcoords, self.face.triangles)
            self._grid_face = self.face
        c = (self.canvas, self.canvas)
        if self.edit:
            self.grid.draw(self.face.nodes * self.face.scale, c)
            dots = []
            for i, (x, y) in enumerate(self.editor.points * self.face.scale):
                colour = SELECTED_COLOUR if i == self.editor.selected else POINT_COLOUR
                dots.append(Part("point", colour, fan(ellipse(x, y, 4, 4, 12))))
            r.flat.draw(dots, c)
            return
        # The mouth interior behind the grid; the grid (background and border fixed,
        # the face moved by the head pose) over it.
        r.flat.draw(self.face.mouth_parts(), c)
        self.grid.draw(self.face.positions, c)


class Renderer:
    """GL resources shared by the faces."""

    def __init__(self):
        from animation_client.gl.render import FlatLayer

        self.flat = FlatLayer()


class FaceWindow:
    """Faces side by side, each in a ``size`` square; overlay and stream-state indicator on top.

    The overlay is one label per line (nothing wraps) on a translucent backing,
    in the bottom left corner of the window, over the shoulders below the faces'
    chins (:meth:`overlay_box`); the stream-state caption sits in the top left
    corner, outside the hair, on a backing of its own.
    """

    FONT_SIZE = 10

    def __init__(self, window, views, size: int, overlay: bool):
        from pyglet import text

        self.window = window
        self.views = views
        self.size = size
        self.overlay = overlay
        self.renderer = Renderer()
        from pyglet import graphics

        self._text = text
        # Two batches, drawn in order over their own backings: the stream-state caption,
        # then the overlay lines.
        self.state_batch = graphics.Batch()
        self.overlay_batch = graphics.Batch()
        self.labels: list[Any] = []
        self.state_label = text.Label(
            "", x=8, y=size - 8, anchor_y="top", font_size=11, color=HOLD_COLOUR, batch=self.state_batch
        )

    def update(self, params, now: float, pose=None) -> None:
        for v in self.views:
            v.update(params, now, pose)

    def _set_lines(self, lines: list[str]) -> None:
        while len(self.labels) < len(lines):
            self.labels.append(
                self._text.Label(
                    "",
                    font_size=self.FONT_SIZE,
                    anchor_y="bottom",
                    color=(255, 255, 255, 255),
                    batch=self.overlay_batch,
                )
            )
        for lab in self.labels[len(lines) :]:
            lab.delete()
        del self.labels[len(lines) :]
        for lab, line in zip(self.labels, lines):
            if lab.text != line:
                lab.text = line

    def overlay_box(self, lines: list[str]) -> tuple[float, float, float, float]:
        """Where the overlay goes, window pixels (pyglet: y up): ``(x, y, w, h)`` of the backing.

        Bottom left, as tall as the lines: at the default size that is the band
        below the chins, over the neck and shoulders.
        """
        self._set_lines(lines)
        pad, lead = 6, int(self.FONT_SIZE * 1.6)
        width = max((lab.content_width for lab in self.labels), default=0) + 2 * pad
        height = lead * len(self.labels) + 2 * pad - (lead - self.FONT_SIZE * 1.3)
        return 4.0, 4.0, float(width), float(height)

    def _backing(self, box) -> None:
        x, y, w, h = box
        fb_w, fb_h = self.window.get_framebuffer_size()
        ww, wh = self.window.width, self.window.height
        # Window coordinates (y up) to a canvas of the window's size (y down).
        rect = np.array(
            [
                [[x, wh - y - h], [x + w, wh - y - h], [x + w, wh - y]],
                [[x, wh - y - h], [x + w, wh - y], [x, wh - y]],
            ],
            float,
        )
        self.renderer.flat.draw([Part("backing", OVERLAY_BACKING, rect)], (float(ww), float(wh)))

    def draw(self, sample, stats, overlay_lines: list[str]) -> None:
        from pyglet import gl

        from animation_client.gl.render import begin_frame

        self.window.switch_to()
        begin_frame()
        fb_w, fb_h = self.window.get_framebuffer_size()
        k = fb_w / self.window.width
        s = int(self.size * k)
        for i, v in enumerate(self.views):
            gl.glViewport(i * s, 0, s, s)
            v.draw(self.renderer)
            if sample is not None and sample.state in ("holding", "easing", "neutral"):
                colour = HOLD_COLOUR if sample.state == "holding" else EASE_COLOUR
                dot = Part("indicator", colour, fan(ellipse(v.canvas - 22, 22, 10, 10, 16)))
                self.renderer.flat.draw([dot], (v.canvas, v.canvas))
        gl.glViewport(0, 0, fb_w, fb_h)
        if sample is not None and sample.state in ("holding", "easing", "neutral", "waiting"):
            self.state_label.text = {
                "holding": "stream stopped: holding",
                "easing": "stream stopped: easing to neutral",
                "neutral": "no stream: neutral",
                "waiting": "waiting for the stream",
            }[sample.state]
            self.state_label.x, self.state_label.y = 10, self.size - 8
            w, h = self.state_label.content_width, self.state_label.content_height
            self._backing((4, self.size - 8 - h - 2, w + 12, h + 4))
            self.state_batch.draw()
        if self.overlay and overlay_lines:
            ox, oy, ow, oh = self.overlay_box(overlay_lines)
            self._backing((ox, oy, ow, oh))
            lead = int(self.FONT_SIZE * 1.6)
            for j, lab in enumerate(reversed(self.labels)):
                lab.x, lab.y = ox + 6, oy + 6 + j * lead
            self.overlay_batch.draw()

    def view_at(self, x: float, y: float):
        """The view under window point (x, y) (pyglet: y up), with canvas coordinates (y down)."""
        i = int(x // self.size)
        if not 0 <= i < len(self.views) or not 0 <= y < self.size:
            return None, None
        v = self.views[i]
        k = v.canvas / self.size
        return v, np.array([(x - i * self.size) * k, (self.size - y) * k])

    def read(self) -> np.ndarray:
        from animation_client.gl.render import read_pixels

        w, h = self.window.get_framebuffer_size()
        return read_pixels(w, h)
