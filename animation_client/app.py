"""Wiring: arguments -> faces, input source, decoder, playback, sinks -> a loop.

Three loops share :class:`animation_client.playback.player.Player`:

* interactive: a pyglet window and ``pyglet.app.run`` (needs a display);
* headless: an offscreen EGL surface, stepped by hand, writing screenshots;
* no window: decoding, dumping and sinks only.
"""

from __future__ import annotations

import signal
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from protocol import auth

from animation_client.faces.cartoon import CartoonFace, preset
from animation_client.cli import UserError
from animation_client.playback.decoder import Decoder, JsonlDump
from animation_client.faces.morph_face import MorphFace, ensure_mouth_slit
from animation_client.playback.player import Player
from animation_client.playback.timeline import Playback, PlaybackConfig
from animation_client.faces.points import Conformation, PointsError, load_points
from animation_client.input.stream import StreamOpenError, StreamSource, check_stream_file
from animation_client.faces.texture import TextureError, load_texture

CANVAS = 512


def warn(text: str) -> None:
    print(f"animation-client: warning: {text}", file=sys.stderr, flush=True)


def info(text: str) -> None:
    print(f"animation-client: {text}", file=sys.stderr, flush=True)


def summary(player) -> str:
    """One line of counters for the log at exit: applied, lost and rejected (by reason)."""
    if hasattr(player, "summary_line"):  # a room of several performers
        return player.summary_line()
    d = player.decoder
    dropped = dict(d.dropped)
    if getattr(player.source, "foreign", 0):  # datagrams not from the daemon's address/port
        dropped["foreign_source"] = player.source.foreign
    if getattr(player.source, "overflow", 0):  # datagrams beyond the bounded queue
        dropped["queue_overflow"] = player.source.overflow
    if getattr(player.source, "malformed", 0):  # session messages that did not decode
        dropped["malformed_message"] = player.source.malformed
    rejected = ", ".join(f"{k} {v}" for k, v in sorted(dropped.items())) or "none"
    return (f"applied {d.applied} frames, lost {d.receiver.lost}, "
            f"rejected {sum(dropped.values())} ({rejected})")


def read_psk(path: str | None) -> bytes | None:
    """The key of ``--psk-file`` (protocol.auth.load_psk: the daemon reads it the same way)."""
    return None if path is None else auth.load_psk(path)


def build_sinks(args) -> list:
    """Extra frame sinks from the command line: callables ``sink(frame, calibration)``.

    Each gets every applied frame; ``close()`` is called on those that have it at exit.
    """
    from animation_client.output.vmc import make_output_sinks
    try:
        return make_output_sinks(args)
    except (ValueError, OSError) as e:
        raise UserError(f"{e}" if str(e).startswith("--") else f"--vmc-out: {e}") from None


def load_morph(args):
    """The morph face's texture and conformation points, checked (UserError on any problem)."""
    if args.texture and not args.points:
        raise UserError(f"--texture {args.texture} needs --points FILE: the conformation points "
                        f"of that image (create them with --edit-points --points FILE)")
    try:
        texture = load_texture(args.texture)
    except TextureError as e:
        raise UserError(str(e)) from None
    h, w = texture.shape[:2]
    try:
        if args.points and args.edit_points and not Path(args.points).exists():
            base = load_points(None)
            pts = base.points * (w / base.image_size[0], h / base.image_size[1])
            conf = Conformation(pts, (w, h))
        else:
            conf = load_points(args.points if args.texture or args.points else None)
    except PointsError as e:
        raise UserError(str(e)) from None
    if tuple(conf.image_size) != (w, h):
        raise UserError(f"points file {args.points} is for a {conf.image_size[0]}x"
                        f"{conf.image_size[1]} image but the texture is {w}x{h}")
    return ensure_mouth_slit(texture, conf), conf


MAX_FAP_BYTES = 512 << 20


def fap_source(args) -> StreamSource:
    """A FAP file played as a stream: converted in memory, then paced like a recording."""
    import io

    from protocol.fap import FapFormatError, fap_to_stream

    try:
        if Path(args.fap).stat().st_size > MAX_FAP_BYTES:
            raise UserError(f"FAP file {args.fap} is larger than {MAX_FAP_BYTES >> 20} MiB "
                            "(hours of animation); split it")
        text = Path(args.fap).read_text(encoding="latin-1")
        data = fap_to_stream(text)
    except OSError as e:
        raise UserError(f"cannot read FAP file {args.fap}: {e.strerror}") from None
    except (FapFormatError, ValueError) as e:
        why = str(e)
        if not why.isprintable() or len(why) > 200:  # binary junk would flood the terminal
            why = "it is not MPEG-4 FAP text (docs/interop.md describes the format)"
        raise UserError(f"{args.fap} is not a playable FAP file: {why}") from None
    return StreamSource(args.fap, speed=args.speed, block=args.fast, fileobj=io.BytesIO(data))


def make_source(args, psk):
    if getattr(args, "fap", None) is not None:
        return fap_source(args)
    if args.stream is not None:
        if args.stream != "-":
            try:
                check_stream_file(args.stream)
            except StreamOpenError as e:
                raise UserError(str(e)) from None
        return StreamSource(args.stream, speed=args.speed, block=args.fast)
    if args.fast:
        raise UserError("--fast steps the clock, which only makes sense with --stream or --fap")
    from protocol.rooms import RoomUrl
    if isinstance(args.connect, RoomUrl):
        from animation_client.input.room import open_room
        return open_room(args, psk)
    from animation_client.input.network import NetSource
    host, port = args.connect
    return NetSource(host, port, psk=psk, wait=args.wait)


def recalibrate(player, info) -> bool:
    """Key R: ask the daemon to calibrate again (a live session only); True if asked."""
    ask = getattr(player.source, "request_recalibration", None)
    if ask is None:
        info("recalibration needs a live session with the daemon (--connect)")
        return False
    ask()
    info("asked the daemon to recalibrate: hold a relaxed face, looking at the camera")
    return True


def _fit(text: str, n: int) -> str:
    return text if len(text) <= n else text[:n - 3] + "..."


def overlay_lines(player: Player, sample, display_fps: float, jitter_ms: float | None = None) -> list[str]:
    s = player.stats
    pb = player.playback
    buf = (f"+{1000 * pb.delay:.0f} ms {'fixed ' if jitter_ms is not None else ''}buffer, "
           f"jitter {1000 * pb.jitter:.1f} ms")
    why = ("recorded capture times" if not getattr(player.source, "live", True)
           else "no calibrated frame yet")
    lat = (f"latency from capture: n/a ({why})" if s.latency_ms is None
           else f"latency from capture: {s.latency_ms:.0f} ms ({buf})")
    # Four short lines: the overlay sits in the band below the faces' chins.
    state = s.source_state if len(s.source_state) <= 44 else (
        s.source_state[:20] + "..." + s.source_state[-21:])
    return [
        f"stream: {state}   playback: {sample.state if sample else '-'}",
        *([f"tracker: {_fit(s.tracker_state, 60)}"] if s.tracker_state else []),
        f"frames: {s.frame_rate:.0f}/s   applied {s.received}   dropped {s.dropped}   "
        f"loss {100 * s.loss:.1f}%   buffered {sample.buffered if sample else 0}",
        f"{lat}   display: {display_fps:.0f} fps",
        "keys: O overlay  R recalibrate  E edit points  S save  Tab next  Esc quit",
    ]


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


class RenderLead:
    """How long a display frame takes from sampling to being drawn (seconds, smoothed).

    The loops sample the playback at ``now + lead``, the moment the frame will
    be seen, rather than at the moment rendering starts.
    """

    def __init__(self, initial: float = 0.005, gain: float = 0.1, most: float = 0.05):
        self.lead, self.gain, self.most = initial, gain, most

    def rendered(self, seconds: float) -> None:
        self.lead += (min(seconds, self.most) - self.lead) * self.gain


class _Stop:
    """Set by SIGINT/SIGTERM so loops end cleanly (files closed, exit status 0)."""

    def __init__(self):
        self.flag = False

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        self.flag = True


def run(args) -> int:
    psk = read_psk(args.psk_file)
    want_cartoon = args.face in ("cartoon", "both")
    want_morph = args.face in ("morph", "both")
    morph_assets = load_morph(args) if want_morph and not args.no_window else None
    with ExitStack() as stack:
        dump = None
        if args.dump_jsonl:
            inputs = [x for x in (args.stream, getattr(args, "fap", None)) if x and x != "-"]
            if any(Path(args.dump_jsonl).resolve() == Path(x).resolve() for x in inputs):
                raise UserError(f"--dump-jsonl {args.dump_jsonl} is the file being played: writing "
                                "it would destroy it; choose another dump file")
            try:
                dump = stack.enter_context(open(args.dump_jsonl, "w", encoding="utf-8"))
            except OSError as e:
                raise UserError(f"cannot write {args.dump_jsonl}: {e.strerror}") from None
        if args.screenshot_dir:
            try:
                Path(args.screenshot_dir).mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise UserError(f"cannot create {args.screenshot_dir}: {e.strerror}") from None
        decoder = Decoder(psk)
        if dump is not None:
            decoder.sinks.append(JsonlDump(dump, f"--dump-jsonl {args.dump_jsonl}"))
        for sink in build_sinks(args):
            decoder.sinks.append(sink)
            if hasattr(sink, "close"):
                stack.callback(sink.close)
        delay = None if args.jitter_ms is None else args.jitter_ms / 1000
        playback = Playback(PlaybackConfig(delay_s=delay, hold_s=args.hold_s, ease_s=args.ease_s))
        source = make_source(args, psk)
        stack.callback(source.close)
        if hasattr(source, "make_stage"):  # a whole room: a player per performer
            player = source.make_stage(args, psk, dump, warn, info)
        else:
            if hasattr(source, "bind"):  # a room performer: its receiver starts mid-show
                source.bind(decoder)
            player = Player(source, decoder, playback, warn=warn, info=info,
                            head_pose=not args.no_head_pose)
        stop = _Stop()
        if args.no_window:
            stop.install()
            status = _loop_no_window(args, player, stop)
        else:
            views = []
            rng = np.random.default_rng(args.seed)
            places = getattr(player, "players", None)  # a room: faces for every place
            for place in range(len(places)) if places else (None,):
                if want_cartoon:
                    views.append(("cartoon", CartoonFace(preset(args.cartoon_shape), rng=rng),
                                  place))
                if want_morph:
                    texture, conf = morph_assets
                    views.append(("morph", (MorphFace(conf, cells=args.grid, canvas=CANVAS,
                                                      head_motion=not args.no_head_pose),
                                            texture), place))
            if args.headless:
                stop.install()
                status = _loop_headless(args, player, views, stop)
            else:
                status = _loop_interactive(args, player, views, stop)
        if player.fatal:
            raise UserError(player.fatal)
        info(summary(player))
        return status


def _make_views(views, head_motion: bool = True):
    from animation_client.gl.view import CartoonView, MorphView
    out = []
    for kind, obj, place in views:
        if kind == "cartoon":
            v = CartoonView(obj, head_motion)
        else:
            face, texture = obj
            v = MorphView(face, texture, CANVAS, head_motion)
        if place is not None:
            from animation_client.playback.stage import PlaceView
            v = PlaceView(v, place)
        out.append(v)
    return out


def _window(args, views, headless):
    from animation_client.gl.view import FaceWindow, NoDisplay, open_window
    try:
        win = open_window(args.size * len(views), args.size, headless)
    except NoDisplay as e:
        raise UserError(str(e)) from None
    overlay = args.overlay if args.overlay is not None else not headless
    return FaceWindow(win, _make_views(views, not args.no_head_pose), args.size, overlay)


def _loop_no_window(args, player: Player, stop: _Stop) -> int:
    prepare_realtime()
    dt = 1.0 / args.fps
    t0 = time.monotonic()
    i = 0
    while not stop.flag and player.fatal is None:
        now = i * dt if args.fast else time.monotonic() - t0
        player.tick(now)
        i += 1
        if args.frames is not None and i >= args.frames:
            break
        if player.ended and args.frames is None:
            break
        if not args.fast:
            time.sleep(max(0.0, t0 + i * dt - time.monotonic()))
    return 0


def _save_png(path: Path, rgba: np.ndarray) -> None:
    import cv2
    cv2.imwrite(str(path), cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR))


def _loop_headless(args, player: Player, views, stop: _Stop) -> int:
    fw = _window(args, views, headless=True)
    dt = 1.0 / args.fps
    t0 = time.monotonic()
    i = 0
    shots = Path(args.screenshot_dir) if args.screenshot_dir else None
    fps_est = float(args.fps)
    last = time.monotonic()
    lead = RenderLead()
    prepare_realtime()
    try:
        while not stop.flag and player.fatal is None:
            if args.frames is not None and i >= args.frames:
                break
            now = i * dt if args.fast else time.monotonic() - t0
            r0 = time.perf_counter()
            sample = player.tick(now, None if args.fast else now + lead.lead)
            fw.update(sample.params, now, sample.pose)
            fw.draw(sample, player.stats,
                    overlay_lines(player, sample, fps_est, args.jitter_ms) if fw.overlay else [])
            if shots is not None and i % args.screenshot_every == 0:
                _save_png(shots / f"frame_{i:05d}.png", fw.read())
            fw.window.flip()
            lead.rendered(time.perf_counter() - r0)
            fw.window.dispatch_events()
            i += 1
            t = time.monotonic()
            fps_est += (1.0 / max(t - last, 1e-6) - fps_est) * 0.05
            last = t
            if not args.fast:
                time.sleep(max(0.0, t0 + i * dt - time.monotonic()))
    finally:
        fw.window.close()
    return 0


def _loop_interactive(args, player: Player, views, stop: _Stop) -> int:
    fw = _window(args, views, headless=False)
    import pyglet
    from pyglet.window import key, mouse
    win = fw.window
    t0 = time.monotonic()
    state = {"sample": None, "fps": float(args.fps), "last": t0, "frames": 0}
    morph_view = next((v for v in fw.views if v.name == "morph"), None)
    if morph_view is not None and args.edit_points:
        morph_view.edit = True

    # One clock: the display's. Each frame takes the input that has arrived and samples
    # the playback at the moment it is drawn, so it shows the newest state; input never
    # blocks it (the network thread only fills a queue).
    lead = RenderLead()

    def on_draw():
        r0 = time.perf_counter()
        now = time.monotonic() - t0
        state["sample"] = sample = player.tick(now, now + lead.lead)
        fw.update(sample.params, now, sample.pose)
        state["fps"] += (1.0 / max(now + t0 - state["last"], 1e-6) - state["fps"]) * 0.05
        state["last"] = now + t0
        fw.draw(sample, player.stats,
                overlay_lines(player, sample, state["fps"], args.jitter_ms) if fw.overlay else [])
        lead.rendered(time.perf_counter() - r0)
        if player.fatal or stop.flag:
            pyglet.app.exit()
        state["frames"] += 1
        if args.frames is not None and state["frames"] >= args.frames:
            pyglet.app.exit()

    win.event(on_draw)

    def save_points_now():
        if morph_view is None:
            return
        path = args.points or "face_points.json"
        try:
            conf = morph_view.editor.save(path)
        except (PointsError, OSError) as e:
            warn(f"points not saved: {e}")
            return
        info(f"saved conformation points to {path}")
        # Rebuild the morph with the new points (the texture stays).
        morph_view.face = MorphFace(conf, cells=args.grid, canvas=CANVAS,
                                    head_motion=not args.no_head_pose)

    @win.event
    def on_key_press(symbol, modifiers):
        if symbol == key.O:
            fw.overlay = not fw.overlay
        elif symbol == key.E and morph_view is not None:
            morph_view.edit = not morph_view.edit
        elif symbol == key.S and morph_view is not None and morph_view.edit:
            save_points_now()
        elif symbol == key.TAB and morph_view is not None and morph_view.edit:
            morph_view.editor.next()
        elif symbol == key.R:
            recalibrate(player, info)
        elif symbol == key.ESCAPE:
            pyglet.app.exit()
            return pyglet.event.EVENT_HANDLED

    @win.event
    def on_mouse_press(x, y, button, modifiers):
        v, c = fw.view_at(x, y)
        if v is morph_view and v is not None and v.edit and button == mouse.LEFT:
            v.editor.click(c / v.face.scale)

    @win.event
    def on_mouse_drag(x, y, dx, dy, buttons, modifiers):
        v, c = fw.view_at(x, y)
        if v is morph_view and v is not None and v.edit:
            v.editor.drag(c / v.face.scale)

    signal.signal(signal.SIGTERM, lambda *a: setattr(stop, "flag", True))
    prepare_realtime()
    pyglet.app.run(1.0 / args.fps)
    win.close()
    return 0
