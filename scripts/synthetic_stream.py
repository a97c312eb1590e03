#!/usr/bin/env python3
"""Write a plausible facecast stream file to stdout (or --out): a calibration, then frames.

    scripts/synthetic_stream.py --seconds 120 | animation-client --stream -

Frames are stamped at --fps; by default they are written as fast as the pipe
takes them (the player paces by timestamp), with --realtime they are paced.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tracker_server.synthetic.stream import generate


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=180.0)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--realtime", action="store_true", help="pace writes at --fps")
    ap.add_argument("--no-head-pose", action="store_true")
    ap.add_argument("--out", type=Path, help="write to this file instead of stdout")
    a = ap.parse_args(argv)
    if not 0 < a.seconds <= 24 * 3600:  # also rejects NaN
        ap.error(f"--seconds must be in (0, 86400], got {a.seconds}")
    if not 0 < a.fps <= 1000:
        ap.error(f"--fps must be in (0, 1000], got {a.fps}")
    if a.seed < 0:
        ap.error(f"--seed must not be negative, got {a.seed}")
    if a.out is None and sys.stdout.isatty():
        ap.error("the stream is binary: pipe it (| animation-client --stream -) or give --out FILE")
    if a.out is not None and (a.out.is_dir() or not a.out.parent.is_dir()):
        ap.error(f"--out {a.out}: not a file in an existing directory")
    try:
        if a.out:
            with open(a.out, "wb") as f:
                generate(f, a.seconds, a.fps, a.seed, a.realtime, not a.no_head_pose)
        else:
            generate(sys.stdout.buffer, a.seconds, a.fps, a.seed, a.realtime, not a.no_head_pose)
    except (BrokenPipeError, KeyboardInterrupt):
        # The reader went away (e.g. a client closed): not an error for a generator. Dropping
        # sys.stdout keeps the interpreter's flush at exit from failing on the closed pipe.
        sys.stdout = None
        return 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
