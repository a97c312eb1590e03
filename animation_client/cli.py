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

__all__ = ["UserError", "build_parser", "main", "parse_options"]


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
    from animation_client.output.vmc import add_vmc_arguments

    add_vmc_arguments(p)
    from animation_client.input.room import add_room_arguments

    add_room_arguments(p)
    return p


def parse_options(argv: list[str] | None = None) -> ClientOptions:
    """The command line parsed and checked (argparse exits with status 2 on a usage error)."""
    parser = build_parser()
    try:
        return ClientOptions.from_namespace(parser.parse_args(argv))
    except UsageError as e:
        parser.error(str(e))


def main(argv: list[str] | None = None) -> int:
    """``animation-client``: run the client; exit status 2 for an error the user can fix."""
    options = parse_options(argv)
    from animation_client.app import run

    try:
        return run(options)
    except UserError as e:
        print(f"animation-client: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
