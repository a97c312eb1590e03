"""``tracker-server serve``: run the tracker daemon until SIGINT or SIGTERM.

tracker-server serve --source synthetic:demo
tracker-server serve --source v4l2:/dev/video0 --config beads.toml --psk-file key
tracker-server serve --source file:take1.avi --loop --record take1.stream
tracker-server serve --source webcam:0 --vmc-out 127.0.0.1:39539 --ifm-out 127.0.0.1 --vts
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tracker_server.capture.sources import (
    MAX_FRAME_SIDE,
    CaptureThread,
    FrameClock,
    SourceError,
    open_source,
    parse_source,
)
from tracker_server.cli import UserError
from tracker_server.cli.serve_options import ServeOptions
from tracker_server.daemon.session_server import Limits
from tracker_server.safe_output import PendingOutput, check_distinct

if TYPE_CHECKING:
    from interop.outputs import OutputSpec
    from tracker_server.daemon.service import Daemon

log = logging.getLogger("tracker_server.serve")

DEFAULT_PORT = 7370
# Works in bash, cmd and PowerShell alike.


def add_arguments(p) -> None:
    from tracker_server.synthetic.performer import SCENARIOS

    p.add_argument(
        "--source",
        default="synthetic",
        metavar="SOURCE",
        help="v4l2:/dev/videoN, webcam:N (tracker-server cameras lists them), "
        "file:PATH or synthetic[:SCENARIO], SCENARIO one of "
        f"{', '.join(SCENARIOS)} (default: synthetic, the synthetic performer)",
    )
    p.add_argument(
        "--listen",
        default=f"127.0.0.1:{DEFAULT_PORT}",
        metavar="HOST:PORT",
        help="TCP address to listen on (default %(default)s; another address only when given here)",
    )
    p.add_argument(
        "--web",
        metavar="HOST:PORT",
        help="also serve the viewer page and its WebSocket stream here, for any browser "
        "(phone or laptop, nothing to install): 127.0.0.1:8080 for this machine, "
        "0.0.0.0:8080 for the network; `tracker-server web-link` prints the link (docs/web.md)",
    )
    p.add_argument(
        "--web-dir",
        type=Path,
        metavar="DIR",
        help="with --web: the built page's folder (default: web/dist, built by scripts/setup.sh)",
    )
    p.add_argument(
        "--config",
        type=Path,
        metavar="FILE.toml",
        help="tracker config (TOML: marker colours, options); without one a real "
        "camera's bead colour is learned at calibration",
    )
    p.add_argument(
        "--psk-file",
        type=Path,
        metavar="KEYFILE",
        help="file holding the pre-shared key: clients must prove it, frames are signed",
    )
    p.add_argument(
        "--record", type=Path, metavar="FILE.stream", help="write every packet sent to this stream file"
    )
    p.add_argument(
        "--recalibrate-countdown",
        type=float,
        default=3.0,
        metavar="SECONDS",
        help='when a client asks for re-calibration, count down this long ("hold a '
        'relaxed face: 3, 2, 1") before calibrating (default 3; 0: at once)',
    )
    p.add_argument(
        "--record-video",
        type=Path,
        metavar="FILE.avi",
        help="also keep the camera's frames (Motion JPEG in AVI), to track the take "
        "again with other settings (tracker-server track) or share a clip",
    )
    p.add_argument(
        "--write-config",
        type=Path,
        metavar="FILE.toml",
        help="at every calibration, save the bead colour learned and the other "
        "tracker settings to this TOML file (use it later with --config)",
    )
    p.add_argument(
        "--preview",
        action="store_true",
        help="while serving, show what the tracker sees in a window (beads, labels, what it "
        "waits for; R recalibrates, closing it stops the daemon); drawn offscreen when "
        "there is no display",
    )
    p.add_argument(
        "--screenshot-dir",
        type=Path,
        metavar="DIR",
        help="with --preview: keep the preview's pictures here as PNG files",
    )
    p.add_argument(
        "--screenshot-every",
        type=int,
        default=1,
        metavar="K",
        help="with --screenshot-dir: every K-th picture (default 1)",
    )
    p.add_argument(
        "--max-clients",
        type=int,
        default=32,
        metavar="N",
        help="most clients served at once (default %(default)s)",
    )
    p.add_argument(
        "--as-fast-as-possible",
        action="store_true",
        help="file/synthetic sources: do not pace at the frame rate",
    )
    p.add_argument("--loop", action="store_true", help="file source: start again at the end")
    p.add_argument(
        "--size", default="640x480", metavar="WxH", help="camera resolution to ask for (default %(default)s)"
    )
    p.add_argument(
        "--fps",
        type=float,
        default=30.0,
        metavar="FPS",
        help="camera frame rate to ask for; synthetic frame rate (default 30)",
    )
    p.add_argument("--no-mjpg", action="store_true", help="do not ask the camera for MJPG")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="synthetic performer seed")
    p.add_argument("--no-head-pose", action="store_true", help="do not send head pose")
    p.add_argument(
        "--send-delay",
        type=float,
        default=0.0,
        metavar="MS",
        help="send each frame MS milliseconds after its capture, on the frame clock, "
        "instead of as soon as it is tracked: steadier sends for a fixed latency "
        "(default 0: as soon as tracked)",
    )
    from interop.cli import add_output_arguments
    from tracker_server.cli.publishing import add_room_arguments

    add_output_arguments(p)
    add_room_arguments(p)


WEB_PORT = 8080


def parse_listen(text: str, option: str = "--listen", default_port: int = DEFAULT_PORT) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = text, str(default_port)
    host = host.strip("[]")
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if host != "localhost":
            raise UserError(
                f"{option} {text!r}: {host!r} is not an IP address; give HOST:PORT "
                f"such as 127.0.0.1:{default_port} or 0.0.0.0:{default_port}"
            ) from None
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise UserError(f"{option} {text!r}: port must be a number in 0..65535")
    return host, int(port)


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
        if 0 < w <= MAX_FRAME_SIDE and 0 < h <= MAX_FRAME_SIDE:
            return w, h
    except ValueError:
        pass
    raise UserError(
        f"--size {text[:40]!r}: give WIDTHxHEIGHT up to {MAX_FRAME_SIDE} pixels per side, e.g. 640x480"
    )


def _loopback(host: str) -> bool:
    import ipaddress

    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return host == "localhost"


def read_psk(path: Path) -> bytes:
    """The key file's key (facecast_common.key_files.load_psk: the client reads key files the same way)."""
    from facecast_common.key_files import load_psk

    return load_psk(path)


def build_pipeline(options: ServeOptions, session_id: bytes, fps: float = 30.0):
    from tracker_server.config import load_config
    from tracker_server.pipeline import Pipeline

    config = None
    if options.config is not None:
        try:
            config = load_config(options.config)
        except ValueError as e:  # ConfigError names file, key and fix
            raise UserError(str(e)) from None
        except OSError as e:
            raise UserError(f"--config {options.config}: cannot read it ({e.strerror})") from None
    elif options.source.startswith("synthetic"):
        config = _synthetic_config(options)
    else:  # a real performer and no config: learn the bead colour at calibration, as track does
        from tracker_server.config import TrackerConfig

        config = TrackerConfig(auto_colour=True)
    return Pipeline(config, session_id=session_id, head_pose=not options.no_head_pose, fps=fps, realtime=True)


def _synthetic_config(options: ServeOptions):
    """Marker colours of the synthetic scenario, so ``serve`` with no options just works."""
    from tracker_server.config import TrackerConfig
    from tracker_server.synthetic import performer as synthetic

    scenario = parse_source(options.source).target
    if scenario not in synthetic.SCENARIOS:
        return None  # open_source reports the unknown scenario
    perf = synthetic.SyntheticPerformer(scenario, seed=options.seed, fps=options.fps)
    base = TrackerConfig()
    return _replace(base, hsv_low=tuple(perf.hsv_low), hsv_high=tuple(perf.hsv_high))


def _replace(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, **kw)


def run(args) -> int:
    """``serve`` for a parsed command line."""
    return serve_with(ServeOptions.from_namespace(args))


def serve_with(options: ServeOptions) -> int:
    """Check ``options``, build the daemon and serve until it stops (UserError when one is wrong)."""
    host, port = parse_listen(options.listen)
    if not 0 <= options.send_delay <= 1000:
        raise UserError("--send-delay must be between 0 and 1000 milliseconds")
    if options.max_clients < 1:
        raise UserError("--max-clients must be at least 1")
    if not 0 <= options.recalibrate_countdown <= 60:  # also rejects NaN
        raise UserError("--recalibrate-countdown must be between 0 and 60 seconds")
    if not 0 < options.fps <= 1000:  # also rejects NaN
        raise UserError(f"--fps must be a frame rate in (0, 1000], got {options.fps}")
    if options.seed is not None and options.seed < 0:
        raise UserError(f"--seed must be a non-negative whole number, got {options.seed}")
    if options.screenshot_dir is not None:
        if not options.preview:
            raise UserError("--screenshot-dir needs --preview")
        try:
            options.screenshot_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UserError(
                f"--screenshot-dir {options.screenshot_dir}: cannot create it: {e.strerror}"
            ) from None
    if options.screenshot_every < 1:
        raise UserError("--screenshot-every must be at least 1")
    psk = read_psk(options.psk_file) if options.psk_file else None
    web = web_files = None
    if options.web is not None:
        from tracker_server.daemon.web_server import WebFiles, WebPageMissing

        web = parse_listen(options.web, "--web", WEB_PORT)
        try:
            web_files = WebFiles(options.web_dir)
        except WebPageMissing as e:
            raise UserError(str(e)) from None
    elif options.web_dir is not None:
        raise UserError("--web-dir goes with --web HOST:PORT")
    from tracker_server.cli.publishing import room_from_flags

    room = room_from_flags(options.room)  # checked before anything is opened
    try:
        spec = parse_source(options.source)
    except SourceError as e:
        raise UserError(str(e)) from None
    outputs = build_outputs(options.outputs)
    try:
        return _run(options, host, port, psk, spec, outputs, room, web, web_files)
    finally:
        if outputs is not None:
            outputs.close()


def build_outputs(spec: OutputSpec):
    """The avatar-app outputs asked for on the command line, or None; UserError when one is wrong."""
    from interop.blendshapes import ConfigError
    from interop.outputs import outputs_from_spec

    try:
        return outputs_from_spec(spec)
    except (ValueError, ConfigError) as e:
        raise UserError(str(e)) from None


def _run(options: ServeOptions, host, port, psk, spec, outputs, room, web, web_files) -> int:
    from tracker_server.daemon.service import Daemon, new_session_id

    outputs_named = {
        k: v
        for k, v in (
            ("--record", options.record),
            ("--record-video", options.record_video),
            ("--write-config", options.write_config),
        )
        if v is not None
    }
    inputs = {"file source": Path(spec.target)} if spec.kind == "file" else {}
    if options.config is not None:
        inputs["--config"] = Path(options.config)
    try:
        check_distinct(inputs, outputs_named)
        for out in (options.write_config, options.record_video):
            if out is not None:
                PendingOutput(out)  # a directory, or one that does not exist: said now
    except ValueError as e:
        raise UserError(str(e)) from None
    session_id = new_session_id()
    clock = FrameClock()
    size = parse_size(options.size)

    def opener():
        return open_source(
            spec,
            size=size,
            fps=options.fps,
            mjpg=not options.no_mjpg,
            fast=options.as_fast_as_possible,
            loop=options.loop,
            seed=options.seed,
        )

    try:
        source = opener()
    except SourceError as e:
        raise UserError(str(e)) from None
    try:
        pipeline = build_pipeline(options, session_id, source.fps or options.fps)
    except BaseException:
        source.close()
        raise
    record = pending = None
    if options.record is not None:
        # Written under a temporary name until the daemon is listening, so a start that
        # fails (busy port, bad address) leaves an earlier recording of that name intact.
        try:
            pending = PendingOutput(options.record, private=True)
            record = pending.open("wb")
            if pending.note:
                log.info("--record: %s", pending.note)
        except (ValueError, OSError) as e:
            source.close()
            raise UserError(
                f"--record {options.record}: cannot write it ({getattr(e, 'strerror', None) or e})"
            ) from None
    video = None
    if options.record_video is not None:
        from tracker_server.capture.recorder import VideoRecorder

        try:
            video = VideoRecorder(options.record_video, source.fps or options.fps)
        except (ValueError, OSError) as e:
            source.close()
            if record is not None and pending is not None:  # no half-made recording left
                record.close()
                pending.discard()
            raise UserError(
                f"--record-video {options.record_video}: cannot write it ({getattr(e, 'strerror', None) or e})"
            ) from None
    capture = CaptureThread(source, opener, clock=clock)
    daemon = Daemon(
        capture,
        pipeline,
        session_id=session_id,
        host=host,
        port=port,
        psk=psk,
        limits=Limits(max_clients=options.max_clients, max_pending=max(64, options.max_clients)),
        record=record,
        record_name=str(options.record or ""),
        record_pending=pending,
        send_delay_ms=options.send_delay,
        outputs=outputs,
        recalibrate_countdown_s=options.recalibrate_countdown,
        write_config=options.write_config,
        video_recorder=video,
        room=room(session_id, psk) if room is not None else None,
        web=web,
        web_files=web_files,
    )
    # Short GIL slices: the loop thread sends frames while the tracker thread computes.
    sys.setswitchinterval(0.0005)
    if options.preview:
        from tracker_server.cli.serve_preview import run_with_preview

        return run_with_preview(
            daemon,
            serve,
            run_loop,
            fps=options.fps,
            shots_dir=options.screenshot_dir,
            shots_every=options.screenshot_every,
        )
    return run_loop(serve(daemon))


def run_loop(main, platform: str | None = None):
    """``asyncio.run`` with a selector event loop everywhere.

    The daemon's UDP socket is drained with ``loop.add_reader``, which Windows'
    default proactor loop does not implement; its selector loop does (for
    sockets, which is all the daemon waits on).
    """
    platform = platform or sys.platform
    if platform.startswith("win"):
        with asyncio.Runner(loop_factory=asyncio.SelectorEventLoop) as runner:
            return runner.run(main)
    return asyncio.run(main)


async def serve(daemon: Daemon, stop: asyncio.Event | None = None) -> int:
    """Run ``daemon`` until SIGINT/SIGTERM, ``stop`` or the end of a finite source.

    The room (if any) is connected first and the outputs started once the daemon
    listens; the recording keeps its real name only then.
    """
    loop = asyncio.get_running_loop()
    stop = stop or asyncio.Event()
    restore = install_stop_signals(loop, stop.set)
    room = daemon.room
    if room is not None:  # connect first: a broker that cannot be used is a start-up error
        from tracker_server.daemon.room_publisher import PublishError

        try:
            await asyncio.to_thread(room.start)
        except PublishError as e:
            daemon.source.capture.slot.close()
            daemon.recorder.discard()
            raise UserError(str(e)) from None
    try:
        await daemon.start()
    except OSError as e:
        daemon.source.capture.slot.close()
        daemon.recorder.discard()
        if room is not None:
            room.close()
        import errno

        hint = (
            "is another daemon running? choose another --listen (or --web) port"
            if e.errno == errno.EADDRINUSE
            else "that address is not one of this machine's; give one it has (ip addr shows them)"
            if e.errno == errno.EADDRNOTAVAIL
            else "check the --listen address"
        )
        raise UserError(f"cannot listen on {daemon.host}:{daemon.port}: {e.strerror}; {hint}") from None
    daemon.recorder.commit()  # the open file keeps recording under its real name
    if daemon.outputs is not None:
        daemon.outputs.start()
    print(f"tracker-server: listening on {daemon.host}:{daemon.port}", file=sys.stderr, flush=True)
    if daemon.psk is None and not _loopback(daemon.host):
        # docs/security.md: without a key there is no authentication, by design; say so
        # where it matters, once: anyone who reaches the port may take every client place
        print(
            f"tracker-server: warning: listening on {daemon.host}:{daemon.port} without "
            f"--psk-file: anyone who can reach this port can watch, fill the "
            f"{daemon.limits.max_clients} client places and re-calibrate; give both sides "
            "a --psk-file on a network you do not control",
            file=sys.stderr,
            flush=True,
        )
    if daemon.web_address is not None:
        host, port = daemon.web_address
        shown = f"[{host}]" if ":" in host else host
        print(
            f"tracker-server: viewer page on http://{shown}:{port}/"
            + (" (tracker-server web-link --psk-file KEY gives the link with the key)" if daemon.psk else ""),
            file=sys.stderr,
            flush=True,
        )
    stopped = asyncio.ensure_future(stop.wait())
    ended = asyncio.ensure_future(daemon.wait_ended())
    done, _ = await asyncio.wait({stopped, ended}, return_when=asyncio.FIRST_COMPLETED)
    reason = "end of source" if ended in done else "daemon shutting down"
    stopped.cancel()
    ended.cancel()
    await daemon.close(reason)
    if room is not None:
        await asyncio.to_thread(room.close)
    restore()
    return 0


def install_stop_signals(loop: asyncio.AbstractEventLoop, stop: Callable[[], object]) -> Callable[[], None]:
    """Call ``stop`` on SIGINT/SIGTERM (Ctrl+C on Windows); returns a function that undoes it.

    Unix loops take signal handlers; Windows loops do not (NotImplementedError),
    so there ``signal.signal`` is used, handing over to the loop thread-safely.
    Outside the main thread neither is possible and nothing is installed.
    """
    undo: list[Callable[[], object]] = []

    def forget(sig: signal.Signals) -> Callable[[], object]:
        return lambda: loop.remove_signal_handler(sig)

    def put_back(sig: signal.Signals, old: Any) -> Callable[[], object]:
        return lambda: signal.signal(sig, old)

    def wake_twice_a_second() -> Callable[[], object]:
        handle: asyncio.TimerHandle  # the next tick's, so that undoing cancels that one

        def tick() -> None:
            nonlocal handle
            handle = loop.call_later(0.5, tick)

        handle = loop.call_later(0.5, tick)
        return lambda: handle.cancel()

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop)
            undo.append(forget(sig))
            continue
        except NotImplementedError:  # (a RuntimeError subclass, so first) Windows loops
            pass
        except RuntimeError:  # not the main thread
            continue
        try:
            old = signal.signal(sig, lambda *_: loop.call_soon_threadsafe(stop))
            undo.append(put_back(sig, old))
        except (ValueError, OSError):  # not the main thread / not settable on this platform
            continue
        if len(undo) == 1:
            # Python runs a signal handler only when the main thread gets to run bytecode;
            # a Windows select() sleeping with no timeout would hold Ctrl+C back, so wake
            # the loop twice a second.
            undo.append(wake_twice_a_second())

    def restore() -> None:
        for u in undo:
            try:
                u()
            except (NotImplementedError, RuntimeError, ValueError):
                pass

    return restore
