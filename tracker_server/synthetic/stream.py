"""A plausible facecast stream without a camera or a tracker: a calibration, then frames.

The expressions come from :class:`~tracker_server.synthetic.expressions.ExpressionScript`
(the synthetic performer's script), quantised and framed exactly as the daemon records
them, so a client, an avatar output or a plot can be tried on a stream of any length.
``python scripts/synthetic_stream.py`` writes one to a pipe.
"""

from __future__ import annotations

import os
import time
from typing import BinaryIO

import numpy as np

import protocol
from protocol.frame import HeadPose
from protocol.layout import STANDARD_NEUTRAL
from tracker_server.synthetic.expressions import ExpressionScript

NEUTRAL = STANDARD_NEUTRAL


def generate(
    out: BinaryIO,
    seconds: float,
    fps: float,
    seed: int,
    realtime: bool,
    head_pose: bool,
    start_us: int | None = None,
    session_id: bytes | None = None,
) -> int:
    """Write a calibration and ``seconds * fps`` frames of a scripted expression to ``out``.

    Parameters
    ----------
    out : binary file
        Where the stream file goes (a pipe, a file, a BytesIO).
    seconds, fps : float
        Length and frame rate; frames are stamped ``1 / fps`` apart.
    seed : int
        The expression script's seed (the same seed, the same stream).
    realtime : bool
        Pace the writes at ``fps`` (a live-looking pipe) instead of as fast as possible.
    head_pose : bool
        Include a slowly moving head pose in each frame.
    start_us, session_id : optional
        The first capture time (default now) and the 8-byte session id (default random),
        fixed to make the bytes reproducible.

    Returns
    -------
    int
        The number of frames written.
    """
    script = ExpressionScript(seed=seed, duration=seconds)
    sid = session_id or os.urandom(8)
    t0 = start_us if start_us is not None else time.time_ns() // 1000
    cal = protocol.CalibrationPacket.from_neutral(
        sid, 0, (640, 480), NEUTRAL, tracker="synthetic-stream", tracker_version="1", time_base_us=t0
    )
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
            pose = HeadPose(
                yaw=6 * np.sin(0.4 * t),
                pitch=3 * np.sin(0.27 * t + 1),
                roll=2 * np.sin(0.31 * t + 2),
                x=10 * np.sin(0.2 * t),
                y=0.0,
                scale=1.0 + 0.03 * np.sin(0.15 * t),
            )
        predicted = rng.random(14) < 0.01
        pkt = protocol.FramePacket.from_params(i, t_us, 0, params, predicted, pose)
        if realtime:
            delay = wall0 + t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        writer.write(protocol.encode(pkt), t_us)
    writer.flush()
    return n
