"""Wiring: options -> faces, input source, decoder, playback, sinks -> a loop.

Three loops share :class:`animation_client.playback.player.Player`:

* interactive: a :class:`animation_client.gl.window.ClientWindow` under
  ``pyglet.app`` (needs a display);
* headless: the same window on an offscreen EGL surface, stepped by hand,
  writing screenshots;
* no window: decoding, dumping and sinks only.
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import IO, Any

import numpy as np

from animation_client.composition import player_for, room_stage
from animation_client.faces.cartoon import CartoonFace, preset
from animation_client.faces.eyes import EyeDriver
from animation_client.faces.morph_face import MorphFace
from animation_client.faces.points import Conformation, PointsError, load_points
from animation_client.faces.texture import TextureError, load_texture
from animation_client.input.room import RoomSource
from animation_client.input.source import Source
from animation_client.input.stream import StreamOpenError, StreamSource, check_stream_file
from animation_client.options import ClientOptions, DisplayOptions, SourceOptions
from animation_client.playback.decoder import Decoder, JsonlDump
from animation_client.playback.overlay import overlay_lines
from animation_client.playback.pacing import RenderLead
from animation_client.playback.player import Player
from animation_client.playback.stage import RoomStage
from facecast_common.errors import UserError
from facecast_common.face_picture import points_path as face_points_path
from facecast_common.key_files import load_psk
from interop.outputs import OutputSpec

__all__ = ["CANVAS", "RenderLead", "load_morph", "overlay_lines", "prepare_realtime", "run"]

CANVAS = 512


def warn(text: str) -> None:
    """A warning line on stderr."""
    print(f"animation-client: warning: {text}", file=sys.stderr, flush=True)


def info(text: str) -> None:
    """An information line on stderr."""
    print(f"animation-client: {text}", file=sys.stderr, flush=True)


def summary(player: Player | RoomStage) -> str:
    """One line of counters for the log at exit: applied, lost and rejected (by reason)."""
    if isinstance(player, RoomStage):  # a room of several performers
        return player.summary_line()
    d = player.decoder
    dropped = dict(d.dropped)
    dropped.update(player.source.rejected())  # what the input dropped before the decoder
    rejected = ", ".join(f"{k} {v}" for k, v in sorted(dropped.items())) or "none"
    return (
        f"applied {d.applied} frames, lost {d.receiver.lost}, rejected {sum(dropped.values())} ({rejected})"
    )


def read_psk(path: str | None) -> bytes | None:
    """The key of ``--psk-file`` (facecast_common.key_files.load_psk: the daemon reads it the same way)."""
    return None if path is None else load_psk(path)


def build_sinks(outputs: OutputSpec) -> list[Any]:
    """Extra frame sinks for the avatar-app outputs: callables ``sink(frame, calibration)``.

    Each gets every applied frame; ``close()`` is called on those that have it at exit.
    """
    from animation_client.output.avatar_sinks import make_output_sinks

    try:
        return list(make_output_sinks(outputs))
    except (ValueError, OSError) as e:
        raise UserError(f"{e}" if str(e).startswith("--") else f"--vmc-out: {e}") from None


def load_morph(
    texture_path: str | None = None, points_path: str | None = None, edit_points: bool = False
) -> tuple[np.ndarray, Conformation]:
    """The morph face's texture and conformation points, checked (UserError on any problem).

    Without a texture, the painted face shipped with facecast and its points. A
    texture without ``--points`` takes the points file beside it with the same name
    (``my_face.png`` -> ``my_face.json``: what the tracker's preview saves with S).
    ``edit_points`` with a points file that does not exist yet starts from the
    shipped points placed on the texture (scaled, its aspect kept, centred).
    """
    if texture_path and not points_path:
        beside = face_points_path(texture_path)
        if beside.is_file():
            points_path = str(beside)
        elif not edit_points:
            raise UserError(
                f"--texture {texture_path} needs its conformation points: --points FILE, or "
                f"{beside} beside it (the tracker's preview writes both with S from your "
                "calibration frame; or place them with --edit-points --points FILE)"
            )
        else:
            points_path = str(beside)
    try:
        texture = load_texture(texture_path)
    except TextureError as e:
        raise UserError(str(e)) from None
    h, w = texture.shape[:2]
    try:
        if points_path and edit_points and not Path(points_path).exists():
            base = load_points(None)
            bw, bh = base.image_size
            k = min(w / bw, h / bh)
            pts = base.points * k + ((w - k * bw) / 2, (h - k * bh) / 2)
            conf = Conformation(pts, (w, h))
        else:
            conf = load_points(points_path if texture_path or points_path else None)
    except PointsError as e:
        raise UserError(str(e)) from None
    if tuple(conf.image_size) != (w, h):
        raise UserError(
            f"points file {points_path} is for a {conf.image_size[0]}x"
            f"{conf.image_size[1]} image but the texture is {w}x{h}"
        )
    return texture, conf


MAX_FAP_BYTES = 512 << 20


def fap_source(source: SourceOptions) -> StreamSource:
    """A FAP file played as a stream: converted in memory, then paced like a recording."""
    import io

    from protocol.fap import FapFormatError, fap_to_stream

    path = source.fap
    assert path is not None
    try:
        if Path(path).stat().st_size > MAX_FAP_BYTES:
            raise UserError(
                f"FAP file {path} is larger than {MAX_FAP_BYTES >> 20} MiB (hours of animation); split it"
            )
        text = Path(path).read_text(encoding="latin-1")
        data = fap_to_stream(text)
    except OSError as e:
        raise UserError(f"cannot read FAP file {path}: {e.strerror}") from None
    except (FapFormatError, ValueError) as e:
        why = str(e)
        if not why.isprintable() or len(why) > 200:  # binary junk would flood the terminal
            why = "it is not MPEG-4 FAP text (docs/interop.md describes the format)"
        raise UserError(f"{path} is not a playable FAP file: {why}") from None
    return StreamSource(path, speed=source.speed, block=source.fast, fileobj=io.BytesIO(data))


def make_source(options: ClientOptions, psk: bytes | None) -> Source | RoomSource:
    """The input asked for: a FAP file, a stream file or pipe, a daemon or a room."""
    src = options.source
    if src.fap is not None:
        return fap_source(src)
    if src.stream is not None:
        if src.stream != "-":
            try:
                check_stream_file(src.stream)
            except StreamOpenError as e:
                raise UserError(str(e)) from None
        return StreamSource(src.stream, speed=src.speed, block=src.fast)
    if src.fast:
        raise UserError("--fast steps the clock, which only makes sense with --stream or --fap")
    from protocol.rooms import RoomUrl

    if isinstance(src.connect, RoomUrl):
        from animation_client.input.room import open_room

        return open_room(src.connect, psk, options.room, wait=src.wait, vmc_out=options.outputs.vmc_out)
    from animation_client.input.network import NetSource

    assert src.connect is not None
    host, port = src.connect
    return NetSource(host, port, psk=psk, wait=src.wait)


def prepare_realtime() -> None:
    """Keep the garbage collector and the network thread's hand-off out of the display frames.

    Everything built before the loop starts (faces, GL objects, pyglet, numpy)
    lives for the whole run: collect once and freeze it, so later collections
    only look at what the loop allocates and take microseconds instead of a
    full pass over the heap in the middle of a frame. And let the network
    thread take the interpreter within a millisecond of a datagram (the
    default switch interval is 5 ms) while the display thread renders.
    """
    import gc

    gc.collect()
    gc.freeze()
    sys.setswitchinterval(0.001)


class _Stop:
    """Set by SIGINT/SIGTERM so loops end cleanly (files closed, exit status 0)."""

    def __init__(self) -> None:
        self.flag = False

    def install(self, signals: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)) -> None:
        for sig in signals:
            signal.signal(sig, self._handle)

    def _handle(self, signum: int, frame: object) -> None:
        self.flag = True

    def __call__(self) -> bool:
        return self.flag


def _open_dump(display: DisplayOptions, source: SourceOptions, stack: ExitStack) -> IO[str] | None:
    """The --dump-jsonl file, opened (None without one); never the file being played."""
    path = display.dump_jsonl
    if not path:
        return None
    if any(Path(path).resolve() == Path(x).resolve() for x in source.files):
        raise UserError(
            f"--dump-jsonl {path} is the file being played: writing "
            "it would destroy it; choose another dump file"
        )
    from facecast_common.safe_output import open_in_place

    try:
        return stack.enter_context(open_in_place(path))
    except OSError as e:
        raise UserError(f"cannot write {path}: {e.strerror}") from None
    except ValueError as e:  # a directory, a link or a file of another user
        raise UserError(f"cannot write --dump-jsonl: {e}") from None


def run(options: ClientOptions) -> int:
    """Play what ``options`` ask for until the input ends, --frames, a signal or the window closes."""
    psk = read_psk(options.source.psk_file)
    faces, display = options.faces, options.display
    morph_assets = (
        load_morph(faces.texture, faces.points, faces.edit_points)
        if faces.morph and not display.no_window
        else None
    )
    with ExitStack() as stack:
        dump = _open_dump(display, options.source, stack)
        if display.screenshot_dir:
            try:
                Path(display.screenshot_dir).mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise UserError(f"cannot create {display.screenshot_dir}: {e.strerror}") from None
        decoder = Decoder(psk)
        if dump is not None:
            decoder.sinks.append(JsonlDump(dump, f"--dump-jsonl {display.dump_jsonl}"))
        for sink in build_sinks(options.outputs):
            decoder.sinks.append(sink)
            if hasattr(sink, "close"):
                stack.callback(sink.close)
        source = make_source(options, psk)
        stack.callback(source.close)
        player: Player | RoomStage
        if isinstance(source, RoomSource):  # a whole room: a player per performer
            player = room_stage(source, options, psk, dump, warn, info)
        else:
            player = player_for(source, decoder, options, warn, info)
        stop = _Stop()
        if display.no_window:
            stop.install()
            status = _loop_no_window(options, player, stop)
        else:
            if display.headless:
                stop.install()
            else:
                stop.install((signal.SIGTERM,))  # Ctrl-C: KeyboardInterrupt, status 130
            status = _loop_window(options, player, morph_assets, stop)
        if player.fatal:
            raise UserError(player.fatal)
        info(summary(player))
        return status


def _face_specs(
    options: ClientOptions, player: Player | RoomStage, morph_assets: tuple[np.ndarray, Conformation] | None
) -> list[tuple[str, Any, int | None]]:
    """``(kind, face, place)`` for every face to show: one set, or one per room place.

    The faces of one place share their eyes (faces/eyes.py): they blink together, as the
    performer they show would."""
    faces = options.faces
    specs: list[tuple[str, Any, int | None]] = []
    rng = np.random.default_rng(faces.seed)
    places: Sequence[int | None] = range(len(player.players)) if isinstance(player, RoomStage) else (None,)
    for place in places:  # a room: faces for every place
        eyes = EyeDriver(rng)
        if faces.cartoon:
            specs.append(("cartoon", CartoonFace(preset(faces.cartoon_shape), rng=rng, eyes=eyes), place))
        if faces.morph:
            assert morph_assets is not None
            texture, conf = morph_assets
            face = MorphFace(
                conf, cells=faces.grid, canvas=CANVAS, head_motion=faces.head_motion, image=texture
            )
            specs.append(("morph", (face, texture, eyes), place))
    return specs


def _make_views(specs: list[tuple[str, Any, int | None]], head_motion: bool = True) -> list[Any]:
    from animation_client.gl.view import CartoonView, MorphView

    out: list[Any] = []
    for kind, obj, place in specs:
        v: Any
        if kind == "cartoon":
            v = CartoonView(obj, head_motion)
        else:
            face, texture, eyes = obj
            v = MorphView(face, texture, CANVAS, head_motion, eyes)
        if place is not None:
            from animation_client.playback.stage import PlaceView

            v = PlaceView(v, place)
        out.append(v)
    return out


def _client_window_class() -> type:
    from animation_client.gl.window import ClientWindow

    return ClientWindow


def face_layout(options: ClientOptions, player: Player | RoomStage, screen: tuple[int, int] | None) -> Any:
    """Where the faces go: one row for a stream, a grid of named blocks for a room (gl/layout.py).

    ``screen`` is the screen's size (None offscreen): a window is fitted to it; an
    offscreen stream keeps the size asked for, an offscreen room is laid out for
    the usual desktop screen (gl.layout.DEFAULT_SCREEN), as a window would be.
    """
    from animation_client.gl.layout import Layout, plan_layout

    faces = 2 if options.faces.face == "both" else 1
    size = options.faces.size
    if not isinstance(player, RoomStage):
        if screen is None:
            return Layout(size, faces)
        return plan_layout(1, faces, size, screen)
    return plan_layout(len(player.players), faces, size, screen)


def open_faces_window(
    options: ClientOptions,
    player: Player | RoomStage,
    morph_assets: tuple[np.ndarray, Conformation] | None = None,
    should_stop: Callable[[], bool] = lambda: False,
    say_warn: Callable[[str], None] = warn,
    say_info: Callable[[str], None] = info,
) -> Any:
    """The client's window (offscreen with ``--headless``) showing ``player``'s faces.

    For a caller that steps it itself (``update(dt)`` then ``render_frame(dt)``);
    ``morph_assets`` are :func:`load_morph`'s, needed when the morph face is shown.
    """
    from animation_client.gl.view import NoDisplay, open_window

    specs = _face_specs(options, player, morph_assets)

    def fit(screen):
        layout = face_layout(options, player, screen)
        if layout.size != options.faces.size:
            say_info(
                f"faces drawn at {layout.size} px (of --size {options.faces.size}) to fit "
                f"{layout.places} x {layout.faces} faces on the screen"
            )
        return layout.width, layout.height, {"layout": layout}

    try:
        return open_window(
            0,
            0,
            options.display.headless,
            window_class=_client_window_class,
            fit=fit,
            player=player,
            views=_make_views(specs, options.faces.head_motion),
            options=options,
            should_stop=should_stop,
            warn=say_warn,
            info=say_info,
            canvas=CANVAS,
        )
    except NoDisplay as e:
        raise UserError(str(e)) from None


def _loop_window(
    options: ClientOptions,
    player: Player | RoomStage,
    morph_assets: tuple[np.ndarray, Conformation] | None,
    stop: _Stop,
) -> int:
    """The faces in a window (interactive) or on an offscreen surface (--headless)."""
    headless = options.display.headless
    win = open_faces_window(options, player, morph_assets, should_stop=stop)
    prepare_realtime()
    if headless:
        win.run_stepped()
    else:
        win.run_interactive()
    return 0


def _loop_no_window(options: ClientOptions, player: Player | RoomStage, stop: _Stop) -> int:
    prepare_realtime()
    dt = 1.0 / options.playback.fps
    fast, frames = options.source.fast, options.display.frames
    t0 = time.monotonic()
    i = 0
    while not stop.flag and player.fatal is None:
        now = i * dt if fast else time.monotonic() - t0
        player.tick(now)
        i += 1
        if frames is not None and i >= frames:
            break
        if player.ended and frames is None:
            break
        if not fast:
            time.sleep(max(0.0, t0 + i * dt - time.monotonic()))
    return 0
