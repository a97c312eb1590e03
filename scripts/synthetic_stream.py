#!/usr/bin/env python3
"""Write a plausible facecast stream file to stdout (or --out): a calibration, then frames.

    scripts/synthetic_stream.py --seconds 120 | animation-client --stream -

Frames are stamped at --fps; by default they are written as fast as the pipe
takes them (the player paces by timestamp), with --realtime they are paced.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

import protocol  # noqa: E402
from protocol.frame import HeadPose  # noqa: E402
from protocol.layout import STANDARD_NEUTRAL  # noqa: E402
from tracker_server.synthetic.expressions import ExpressionScript  # noqa: E402

NEUTRAL = STANDARD_NEUTRAL


def generate(out, seconds: float, fps: float, seed: int, realtime: bool, head_pose: bool,
             start_us: int | None = None, session_id: bytes | None = None):
    script = ExpressionScript(seed=seed, duration=seconds)
    sid = session_id or os.urandom(8)
    t0 = start_us if start_us is not None else time.time_ns() // 1000
    cal = protocol.CalibrationPacket.from_neutral(
        sid, 0, (640, 480), NEUTRAL, tracker="synthetic-stream", tracker_version="1",
        time_base_us=t0)
    writer = protocol.StreamWriter(out, flush_each=realtime)
    writer.write(protocol.encode(cal), t0)
    n = int(seconds * fps)
    wall0 = time.monotonic()
    rng = np.random.default_rng(seed + 1)
    for i in range(n):
        t = i / fps
        t_us = t0 + round(t * 1e6)
        params = script.params(t)
        pose = None
        if head_pose:
            pose = HeadPose(yaw=6 * np.sin(0.4 * t), pitch=3 * np.sin(0.27 * t + 1),
                            roll=2 * np.sin(0.31 * t + 2), x=10 * np.sin(0.2 * t), y=0.0,
                            scale=1.0 + 0.03 * np.sin(0.15 * t))
        predicted = rng.random(14) < 0.01
        pkt = protocol.FramePacket.from_params(i, t_us, 0, params, predicted, pose)
        if realtime:
            delay = wall0 + t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        writer.write(protocol.encode(pkt), t_us)
    writer.flush()
    return n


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
        # The reader went away (e.g. a client closed): not an error for a generator.
        try:
            sys.stdout = None
        finally:
            return 0
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
