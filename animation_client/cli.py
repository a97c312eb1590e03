"""``animation-client`` command line.

    animation-client --connect HOST:PORT [--psk-file FILE] [--face cartoon|morph|both]
                     [--texture IMAGE --points POINTS.json]
    animation-client --stream FILE|-          (a stream file, or a pipe on stdin)

Errors a user can fix are one line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys

from animation_client import __version__
from animation_client.options import (
    ClientOptions,
    UsageError,
    bounded_int,
    connect_target,
    non_negative_float,
    positive_int,
)
from facecast_common.errors import UserError

__all__ = ["UserError", "build_parser", "main", "parse_options", "replay_vmc_main"]


def build_parser() -> argparse.ArgumentParser:
    """The ``animation-client`` argument parser (its options become a :class:`ClientOptions`)."""
    p = argparse.ArgumentParser(
        prog="animation-client",
        description="Play a facecast stream on a cartoon face and a Beier-Neely morphed face.",
        epilog="keys in the window: O overlay on/off, R ask the daemon to recalibrate (a live "
        "--connect session; it counts down 3, 2, 1 first), E edit the morph's points, "
        "S save them, Tab next point, Esc quit",
    )
    p.add_argument("--version", action="version", version=f"facecast animation client {__version__}")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--connect",
        type=connect_target,
        metavar="HOST:PORT",
        help="connect to a tracker-server daemon, or to a room through a NATS "
        "broker: nats://HOST:4222/ROOM[/PERFORMER]",
    )
    src.add_argument("--stream", metavar="FILE", help="play a stream file; - reads a pipe on stdin")
    src.add_argument("--fap", metavar="FILE", help="play an MPEG-4 FAP text file (docs/interop.md)")
    p.add_argument(
        "--psk-file", metavar="FILE", help="pre-shared key (the file's bytes) for authenticated sessions"
    )
    p.add_argument(
        "--wait", action="store_true", help="keep retrying the first connection instead of giving up"
    )
    p.add_argument(
        "--speed", type=non_negative_float, default=1.0, help="stream file playback speed factor (default 1)"
    )
    g = p.add_argument_group("faces")
    g.add_argument("--face", choices=("cartoon", "morph", "both"), default="both")
    g.add_argument(
        "--texture",
        metavar="IMAGE",
        help="face image for the morph face (default: the painted face shipped with facecast)",
    )
    g.add_argument(
        "--points",
        metavar="POINTS.json",
        help="conformation points of --texture; also where the edit mode saves",
    )
    g.add_argument(
        "--cartoon-shape",
        default="standard",
        choices=("standard", "narrow", "wide"),
        help="the cartoon's conformation",
    )
    g.add_argument(
        "--grid",
        type=bounded_int(2, 400),
        default=80,
        metavar="CELLS",
        help="morph grid cells per side (default 80)",
    )
    g.add_argument(
        "--size", type=bounded_int(16, 4096), default=512, metavar="PX", help="pixels per face (default 512)"
    )
    g.add_argument("--seed", type=int, default=None, help="seed for the random blinks")
    g.add_argument(
        "--no-head-motion",
        "--no-head-pose",
        dest="no_head_pose",
        action="store_true",
        help="keep the faces' heads still: ignore the stream's head pose (otherwise "
        "roll, tilt, turn, shift and scale move both heads)",
    )
    g.add_argument(
        "--edit-points",
        action="store_true",
        help="start in point edit mode (click a point and drag it; S saves)",
    )
    pb = p.add_argument_group("playback")
    pb.add_argument(
        "--jitter-ms",
        type=non_negative_float,
        default=None,
        help="fixed jitter buffer delay in ms (default: adaptive, as much as the "
        "network's jitter needs: close to zero on loopback and a quiet LAN)",
    )
    pb.add_argument(
        "--hold-s",
        type=non_negative_float,
        default=1.5,
        help="seconds to hold the last expression when frames stop",
    )
    pb.add_argument(
        "--ease-s", type=non_negative_float, default=1.0, help="seconds to ease back to neutral after holding"
    )
    pb.add_argument("--fps", type=positive_int, default=60, help="display rate (default 60)")
    o = p.add_argument_group("output and testing")
    o.add_argument("--headless", action="store_true", help="render offscreen (no display needed)")
    o.add_argument(
        "--no-window", action="store_true", help="no rendering at all: decode, dump and feed sinks only"
    )
    o.add_argument("--frames", type=positive_int, help="stop after N display frames")
    o.add_argument("--screenshot-dir", metavar="DIR", help="write frame PNGs here (headless)")
    o.add_argument(
        "--screenshot-every",
        type=positive_int,
        default=1,
        metavar="K",
        help="write every K-th frame (default 1)",
    )
    o.add_argument(
        "--dump-jsonl", metavar="FILE", help="write every applied frame as a JSON line (flushed as it goes)"
    )
    o.add_argument(
        "--fast",
        action="store_true",
        help="step the clock 1/fps per frame instead of following wall time "
        "(deterministic; stream files play as fast as frames render)",
    )
    ov = o.add_mutually_exclusive_group()
    ov.add_argument(
        "--overlay",
        dest="overlay",
        action="store_true",
        default=None,
        help="show the stream overlay (key O toggles it)",
    )
    ov.add_argument("--no-overlay", dest="overlay", action="store_false")
    add_vmc_arguments(p)
    add_room_arguments(p)
    return p


def add_vmc_arguments(parser: argparse.ArgumentParser, *, standalone: bool = False) -> None:
    """Add ``--vmc-out HOST:PORT`` and ``--vmc-map FILE.toml`` (and, for the client,
    ``--ifm-out``, ``--vts``, ``--vts-token``, ``--livelink-*``) to a parser."""
    from interop.cli import add_app_arguments
    from interop.vmc import DEFAULT_PORT

    g = parser.add_argument_group(
        "avatar app outputs (VSeeFace, VNyan, Warudo, VMagicMirror, VTube Studio, ...; docs/interop.md)"
    )
    g.add_argument(
        "--vmc-out",
        metavar="HOST:PORT",
        required=standalone,
        help=f"send expression weights and head rotation to a VMC receiver (default port {DEFAULT_PORT})",
    )
    names = ("--vmc-map", "--map") if standalone else ("--vmc-map",)
    g.add_argument(
        *names,
        dest="vmc_map",
        metavar="FILE.toml",
        help="blendshape mapping overrides for every output (docs/interop.md)",
    )
    if standalone:
        return
    add_app_arguments(g, also=True)


def add_room_arguments(p: argparse.ArgumentParser) -> None:
    """The room options of ``--connect nats://HOST:4222/ROOM[/PERFORMER]``."""
    from facecast_common.cli import add_nats_arguments

    g = p.add_argument_group("rooms (--connect nats://HOST:4222/ROOM[/PERFORMER])")
    g.add_argument(
        "--performers",
        type=int,
        metavar="N",
        help="a whole room: places for N performers side by side (default: as many "
        "as are in the room at start, at least 1, at most 8)",
    )
    add_nats_arguments(p)


def parse_options(argv: list[str] | None = None) -> ClientOptions:
    """The command line parsed and checked (argparse exits with status 2 on a usage error)."""
    parser = build_parser()
    try:
        return ClientOptions.from_namespace(parser.parse_args(argv))
    except UsageError as e:
        parser.error(str(e))


def with_room_credentials(options: ClientOptions) -> ClientOptions:
    """``options`` with the broker credential files of a room URL read (UserError if one is wrong)."""
    import dataclasses

    from facecast_common.cli import nats_credentials_of
    from protocol.rooms import RoomError, RoomUrl

    url = options.source.connect
    if not isinstance(url, RoomUrl):
        return options
    try:
        credentials = nats_credentials_of(url, options.room)
    except RoomError as e:
        raise UserError(str(e)) from None
    return dataclasses.replace(options, room=dataclasses.replace(options.room, credentials=credentials))


def main(argv: list[str] | None = None) -> int:
    """``animation-client``: run the client; exit status 2 for an error the user can fix."""
    options = parse_options(argv)
    from animation_client.app import run

    try:
        return run(with_room_credentials(options))
    except UserError as e:
        print(f"animation-client: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def replay_vmc_main(argv=None) -> int:
    """``python -m animation_client.vmc_replay --stream FILE|- --vmc-out HOST:PORT [--map FILE.toml]``."""
    import logging

    from animation_client.output.avatar_sinks import ConfigError, make_vmc_sink, play_fap, run_vmc_out
    from interop.vmc import DEFAULT_PORT

    ap = argparse.ArgumentParser(
        prog="python -m animation_client.vmc_replay",
        description="Replay a facecast stream file to a VMC receiver.",
    )
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--stream", metavar="FILE", help="stream file, or - for stdin")
    src.add_argument("--fap", metavar="FILE.fap", help="play an MPEG-4 FAP file instead")
    ap.add_argument("--speed", type=float, default=1.0, help="playback speed factor (default 1)")
    add_vmc_arguments(ap, standalone=True)
    a = ap.parse_args(argv)
    prog = "animation-client vmc"
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format=f"{prog}: %(message)s")
    if not a.speed > 0:
        print(f"{prog}: error: --speed must be positive, got {a.speed}", file=sys.stderr)
        return 2
    try:
        sink = make_vmc_sink(a.vmc_out, a.vmc_map)
    except (ValueError, ConfigError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    if sink is None:  # an empty --vmc-out passes argparse's required check
        print(
            f"{prog}: error: --vmc-out is empty: give HOST[:PORT] (default port {DEFAULT_PORT})",
            file=sys.stderr,
        )
        return 2
    sender = sink.sender
    import protocol

    try:
        if a.fap:
            st = play_fap(a.fap, sender, a.speed)
        else:
            f = sys.stdin.buffer if a.stream == "-" else open(a.stream, "rb")
            with f:
                st = run_vmc_out(f, sender, speed=a.speed)
    except OSError as e:
        print(f"{prog}: error: cannot read {a.stream or a.fap}: {e.strerror or e}", file=sys.stderr)
        return 2
    except protocol.ProtocolError as e:
        print(f"{prog}: error: {a.stream}: {e} (sent {sender.stats.sent} frames before it)", file=sys.stderr)
        return 2
    except ValueError as e:  # FapFormatError
        print(f"{prog}: error: {a.fap}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        sender.close()
    s = sender.stats
    print(
        f"{prog}: sent {s.sent} frames to {a.vmc_out} (largest datagram {s.largest} bytes"
        + (f"; {st.bad_packets} bad packets skipped" if st.bad_packets else "")
        + (
            f"; {st.before_calibration} frames before any calibration skipped"
            if st.before_calibration
            else ""
        )
        + ")",
        file=sys.stderr,
    )
    return 0
