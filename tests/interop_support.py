"""Shared helpers for the interop tests: short synthetic streams (tracker_server.synthetic.stream)."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

import protocol
from tracker_server.synthetic.stream import NEUTRAL, generate

ROOT = Path(__file__).resolve().parent.parent
SESSION = b"interop1"
T0 = 1_700_000_000_000_000


def stream_bytes(seconds: float = 2.0, fps: float = 30.0, seed: int = 3, head_pose: bool = True) -> bytes:
    """A stream file (calibration + frames) as bytes, deterministic."""
    b = io.BytesIO()
    generate(b, seconds, fps, seed, False, head_pose, start_us=T0, session_id=SESSION)
    return b.getvalue()


def records(data: bytes):
    return list(protocol.iter_records(io.BytesIO(data)))


def frames(data: bytes):
    """[(record t_us, FramePacket)] of a stream."""
    out = []
    for r in records(data):
        p = protocol.decode(r.data)
        if isinstance(p, protocol.FramePacket):
            out.append((r.t_us, p))
    return out


def rewrite(data: bytes, keep) -> bytes:
    """The stream with only the records for which keep(index, record) is true."""
    b = io.BytesIO()
    w = protocol.StreamWriter(b, flush_each=False)
    for i, r in enumerate(records(data)):
        if keep(i, r):
            w.write(r.data, r.t_us)
    return b.getvalue()


def calibration(neutral=NEUTRAL) -> protocol.CalibrationPacket:
    return protocol.CalibrationPacket.from_neutral(SESSION, 0, (640, 480), np.asarray(neutral, float))


def serve(*args) -> subprocess.Popen:
    """``tracker-server serve --listen 127.0.0.1:0 ARGS`` as a process of this checkout, stderr piped."""
    return subprocess.Popen(
        [sys.executable, "-m", "tracker_server", "serve", "--listen", "127.0.0.1:0", *map(str, args)],
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )


def stop(p: subprocess.Popen) -> tuple[int | None, str]:
    """Stop a ``serve`` as Ctrl-C does (killed if it is not gone in 20 s): its exit code and stderr."""
    p.send_signal(signal.SIGINT)
    try:
        rc = p.wait(20)
    finally:
        if p.poll() is None:
            p.kill()
    return rc, p.stderr.read() if p.stderr else ""
