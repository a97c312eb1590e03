"""The pyglet side: a window (or an offscreen surface) showing the faces side by side.

Import this only after deciding on headless mode: ``pyglet.options['headless']``
must be set before ``pyglet.window`` is first imported (see :func:`open_window`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from animation_client.faces.cartoon import BACKGROUND, BACKGROUND_TOP, CartoonFace
from animation_client.faces.head import HeadMotion
from animation_client.faces.morph_face import MorphFace
from animation_client.faces.shapes import Part, ellipse, fan, strip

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
    fit: Callable[[tuple[int, int] | None], tuple[int, int, dict]] | None = None,
    **extra: Any,
) -> Any:
    """A pyglet window (offscreen when ``headless``) with an 8-bit RGBA, GL 3.3 context.

    ``window_class`` is called (after the headless choice is made, so it may import
    ``pyglet.window``) to give the ``pyglet.window.Window`` subclass to make, with
    ``extra`` passed to it; NoDisplay (one line saying what to do) when none can open.
    ``fit``, if given, is called with the screen's ``(width, height)`` (None offscreen)
    and gives the window's ``(width, height, more_extra)`` instead of ``width`` and
    ``height``: a window sized to fit the screen.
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

    try:
        import pyglet.window
    except Exception as e:  # the shadow window needs a display
        raise NoDisplay(f"cannot open a window ({e}); use --headless to render offscreen") from None
    config = window_config()
    if fit is not None:
        width, height, more = fit(None if headless else _screen_size())
        extra = {**extra, **more}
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


def window_config() -> Any:
    """The GL config every facecast window asks for: 8-bit RGBA, GL 3.3 forward-compatible,
    double-buffered (what llvmpipe, EGL offscreen and desktop drivers all give)."""
    from pyglet import gl

    return gl.Config(
        major_version=3,
        minor_version=3,
        forward_compatible=True,  # type: ignore[abstract]
        red_size=8,
        green_size=8,
        blue_size=8,
        alpha_size=8,
        double_buffer=True,
    )


def _screen_size() -> tuple[int, int] | None:
    """The default screen's size in pixels, or None when the display reports none."""
    import pyglet

    try:
        screen = pyglet.display.get_display().get_default_screen()
        return int(screen.width), int(screen.height)
    except Exception:  # no screen to ask: the layout's default stands in
        return None


def _key(params) -> bytes:
    """Parameters (14, 2) as bytes, to tell whether a frame's are the last one's."""
    return np.ascontiguousarray(params, float).tobytes()


class CartoonView:
    name = "cartoon"
    covers = True  # its backdrop fills the square

    def __init__(self, face: CartoonFace, head_motion: bool = True):
        self.face = face
        self.canvas = float(face.conformation.size)
        self.parts: list[Part] = []
        self.motion = HeadMotion(enabled=head_motion)
        self._key: tuple | None = None  # what the parts were made from
        c = self.canvas
        # The backdrop: lighter at the foot of the panel, behind the shoulders.
        top, foot = np.array([[0.0, 0.0], [c, 0.0]]), np.array([[0.0, c], [c, c]])
        self.background = Part("background", BACKGROUND_TOP, strip(top, foot), "strip", BACKGROUND, aa=False)

    def update(self, params, now: float, pose=None, eyes=None) -> None:
        """The cartoon's parts for this frame; the last frame's when nothing it depends on
        changed (a held or neutral stream: the same parameters, pose and eyes)."""
        posed = self.motion.update(pose, now)
        key = (_key(params), posed, self.face.eyes.update(eyes, now))
        if key != self._key:
            self.parts = self.face.frame(params, now, posed, eyes)
            self._key = key

    def draw(self, r) -> None:
        r.flat.draw([self.background] + self.parts, (self.canvas, self.canvas))


class MorphView:
    name = "morph"

    def __init__(
        self, face: MorphFace, texture: np.ndarray, canvas: float, head_motion: bool = True, eyes=None
    ):
        from animation_client.faces.eyes import EyeDriver

        self.face = face
        self.texture = texture
        self.canvas = canvas
        self.grid: Any = None  # the GL mesh, built on first draw
        self.patches: Any = None
        self._grid_face: MorphFace | None = None
        self.edit = False
        self.motion = HeadMotion(enabled=head_motion)
        self.eyes = eyes if eyes is not None else EyeDriver()
        self.looks: Any = None
        self._key: tuple | None = None  # what the mesh was warped for
        # The texture covers the square; opaque all over, nothing of an earlier frame shows.
        self.covers = bool(texture.shape[2] < 4 or texture[..., 3].min() == 255)
        from animation_client.faces.points import PointEditor

        self.editor = PointEditor(face.conformation, pick_radius=12.0 / face.scale[0])

    def update(self, params, now: float, pose=None, eyes=None) -> None:
        """Warp the mesh for this frame (unless the parameters and the pose are the last
        frame's: a held or neutral stream) and move the eyes."""
        if not self.edit:
            posed = self.motion.update(pose, now)
            key = (_key(params), posed, self.face)
            if key != self._key:
                self.face.update(params, posed)
                self._key = key
            self.looks = self.eyes.update(eyes, now)

    def draw(self, r) -> None:
        from animation_client.gl.render import GridLayer, PatchLayer

        if self.grid is None or self._grid_face is not self.face:
            # (Re)built for this face: saving edited points makes a new one.
            self.grid = GridLayer(self.texture, self.face.texcoords, self.face.triangles)
            self.patches = PatchLayer(self.grid)
            self._grid_face = self.face
        c = (self.canvas, self.canvas)
        if self.edit:
            self.grid.draw(self.face.to_canvas(self.face.nodes), c)
            dots = []
            for i, (x, y) in enumerate(self.face.to_canvas(self.editor.points)):
                colour = SELECTED_COLOUR if i == self.editor.selected else POINT_COLOUR
                dots.append(Part("point", colour, fan(ellipse(x, y, 4, 4, 12))))
            r.flat.draw(dots, c)
            return
        # The mesh (background and border fixed, the face moved by the head pose), the
        # mouth's inside over its parted slit, the eyes' patches and lash lines on top.
        self.grid.draw(self.face.positions, c)
        r.flat.draw(self.face.mouth_parts(), c)
        if self.looks is not None:
            self.patches.draw(self.face.eye_layers(self.looks), c)
            r.flat.draw(self.face.lash_parts(self.looks), c)


class Renderer:
    """GL resources shared by the faces."""

    def __init__(self):
        from animation_client.gl.render import FlatLayer

        self.flat = FlatLayer()


class FaceWindow:
    """Faces in the squares of a :class:`~animation_client.gl.layout.Layout`, captions and overlay on top.

    One performer's faces sit side by side; a room's performers are a grid of
    blocks, each named in its top left corner. A face that is not showing a live
    stream gets a dot (amber holding, grey easing) and its block a caption saying
    why (:func:`~animation_client.playback.overlay.state_caption`). The overlay is
    one label per line on a translucent backing in the bottom left corner of the
    window, over the shoulders below the faces' chins (:meth:`overlay_box`); its
    lines are wrapped at word boundaries to the window's width
    (:func:`~animation_client.playback.overlay.fit_lines`), never cut.
    """

    FONT_SIZE = 10
    FONT = ["DejaVu Sans Mono", "Liberation Mono", "Menlo", "Consolas", "Courier New"]
    PAD = 6

    def __init__(self, window, views, size: int, overlay: bool, layout=None, names=None):
        from pyglet import graphics, text

        from animation_client.gl.layout import Layout

        self.window = window
        self.views = views
        self.layout = layout if layout is not None else Layout(size, max(1, len(views)))
        self.size = self.layout.size
        self.overlay = overlay
        self.names = names  # callable -> list of performer names per place (a room), or None
        self.renderer = Renderer()
        self._text = text
        # Batches drawn in order over their own backings: the captions, then the overlay.
        self.state_batch = graphics.Batch()
        self.overlay_batch = graphics.Batch()
        self.labels: list[Any] = []
        self.captions: list[tuple[Any, Any]] = []  # per place: (name label, state label)
        probe = text.Label("0" * 40, font_name=self.FONT, font_size=self.FONT_SIZE)
        self.char_px = max(1.0, probe.content_width / 40)
        probe.delete()

    @property
    def state_label(self):
        """The first place's state caption (a single stream has one place)."""
        self._ensure_captions(1)
        return self.captions[0][1]

    def update(self, params, now: float, pose=None, eyes=None) -> None:
        for v in self.views:
            v.update(params, now, pose, eyes)

    def _ensure_captions(self, n: int) -> None:
        text = self._text
        fs = max(7, min(11, self.size // 24))
        while len(self.captions) < n:
            name = text.Label(
                "", font_size=fs + 1, color=(255, 255, 255, 255), anchor_y="top", batch=self.state_batch
            )
            # The caption wraps within its performer's block (the daemon's reason can be long).
            state = text.Label(
                "",
                font_size=fs,
                color=HOLD_COLOUR,
                anchor_y="top",
                multiline=True,
                width=max(40, self.layout.faces * self.size - 28),
                batch=self.state_batch,
            )
            self.captions.append((name, state))

    def overlay_chars(self) -> int:
        """How many characters of the overlay's font fit across the window."""
        return int((self.window.width - 8 - 2 * self.PAD) // self.char_px)

    def _set_lines(self, lines: list[str]) -> None:
        from animation_client.playback.overlay import fit_lines

        lines = fit_lines(lines, self.overlay_chars())
        while len(self.labels) < len(lines):
            self.labels.append(
                self._text.Label(
                    "",
                    font_name=self.FONT,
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

        Bottom left, as tall as the (wrapped) lines: at the default size that is the
        band below the chins, over the neck and shoulders.
        """
        self._set_lines(lines)
        pad, lead = self.PAD, int(self.FONT_SIZE * 1.6)
        width = max((lab.content_width for lab in self.labels), default=0) + 2 * pad
        height = lead * len(self.labels) + 2 * pad - (lead - self.FONT_SIZE * 1.3)
        return 4.0, 4.0, float(width), float(height)

    def _backing(self, box) -> None:
        x, y, w, h = box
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

    def _place_of(self, view) -> int:
        return getattr(view, "place", None) or 0

    def _place_sample(self, sample, place: int):
        samples = getattr(sample, "samples", None)
        if samples is not None:
            return samples[place] if place < len(samples) else None
        return sample

    def draw(self, sample, stats, overlay_lines: list[str], place_stats=None) -> None:
        """Draw every face, the dots and captions, and the overlay's ``overlay_lines``.

        ``stats`` is the player's (a room's summed) figures; ``place_stats`` the
        figures of each place of a room (for its caption), None for a single stream.
        """
        from pyglet import gl

        from animation_client.gl.render import begin_frame

        self.window.switch_to()
        lay = self.layout
        # Each face paints its whole square opaquely: when they fill the window, nothing to
        # clear (a full-window pass a software rasteriser is spared).
        full = (
            len(self.views) >= lay.places * lay.faces
            and (lay.width, lay.height) == (self.window.width, self.window.height)
            and all(getattr(v, "covers", False) for v in self.views)
        )
        begin_frame(clear=not full)
        fb_w, fb_h = self.window.get_framebuffer_size()
        k = fb_w / self.window.width
        s = int(self.size * k)
        for i, v in enumerate(self.views):
            x, y = lay.cell(i)
            gl.glViewport(int(x * k), int(fb_h - (y + self.size) * k), s, s)
            v.draw(self.renderer)
            own = self._place_sample(sample, self._place_of(v))
            if own is not None and own.state in ("holding", "easing", "neutral"):
                colour = HOLD_COLOUR if own.state == "holding" else EASE_COLOUR
                dot = Part("indicator", colour, fan(ellipse(v.canvas - 22, 22, 10, 10, 16)))
                self.renderer.flat.draw([dot], (v.canvas, v.canvas))
        gl.glViewport(0, 0, fb_w, fb_h)
        self._draw_captions(sample, stats, place_stats)
        if self.overlay and overlay_lines:
            ox, oy, ow, oh = self.overlay_box(overlay_lines)
            self._backing((ox, oy, ow, oh))
            lead = int(self.FONT_SIZE * 1.6)
            for j, lab in enumerate(reversed(self.labels)):
                lab.x, lab.y = ox + self.PAD, oy + self.PAD + j * lead
            self.overlay_batch.draw()

    def _draw_captions(self, sample, stats, place_stats) -> None:
        from animation_client.playback.overlay import state_caption

        names = self.names() if self.names is not None else None
        n = self.layout.places
        self._ensure_captions(n)
        wh = self.window.height
        shown = False
        for place in range(n):
            name_lab, state_lab = self.captions[place]
            bx, by = self.layout.block(place)
            own_stats = place_stats[place] if place_stats is not None and place < len(place_stats) else stats
            caption = state_caption(self._place_sample(sample, place), own_stats)
            name = (names[place] if place < len(names) else None) if names is not None else None
            if names is not None and not name:
                name = f"place {place + 1}: nobody yet"
            top = wh - by - 6
            x0 = bx + 8
            boxes = []
            for lab, text in ((name_lab, name), (state_lab, caption)):
                lab.text = text or ""
                if not text:
                    continue
                lab.x, lab.y = x0 + 2, top
                h = lab.content_height
                boxes.append((x0 - 4, top - h - 2, lab.content_width + 12, h + 4))
                top -= h + 4
            for b in boxes:
                self._backing(b)
            shown |= bool(boxes)
        if shown:
            self.state_batch.draw()

    def view_at(self, x: float, y: float):
        """The view under window point (x, y) (pyglet: y up), with canvas coordinates (y down)."""
        hit = self.layout.at(x, self.window.height - y)
        if hit is None or hit[0] >= len(self.views):
            return None, None
        i, cx, cy = hit
        v = self.views[i]
        k = v.canvas / self.size
        return v, np.array([cx * k, cy * k])

    def read(self) -> np.ndarray:
        from animation_client.gl.render import read_pixels

        w, h = self.window.get_framebuffer_size()
        return read_pixels(w, h)
