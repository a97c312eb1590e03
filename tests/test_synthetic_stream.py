"""scripts/synthetic_stream.py: a calibration, then plausible 30 fps frames, through a pipe."""

import subprocess
import sys
from pathlib import Path

import numpy as np

import protocol as p

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "synthetic_stream.py"


def test_stream_through_a_pipe_has_calibration_then_frames():
    proc = subprocess.Popen(
        [sys.executable, str(SCRIPT), "--seconds", "20", "--seed", "3"], stdout=subprocess.PIPE
    )
    records = list(p.iter_records(proc.stdout))
    assert proc.wait(timeout=60) == 0
    cal = p.decode(records[0].data)
    assert isinstance(cal, p.CalibrationPacket)
    frames = [p.decode(r.data) for r in records[1:]]
    assert len(frames) == 600
    assert [f.seq for f in frames[:3]] == [0, 1, 2]
    t = np.array([r.t_us for r in records[1:]])
    assert np.all(np.diff(t) >= 33333) and np.all(np.diff(t) <= 33334)
    params = np.array([f.params_array() for f in frames])
    # Neutral first (calibration), then the mouth and brows actually move.
    assert np.nanmax(np.abs(params[:55])) == 0.0
    assert np.nanmax(params[:, 13, 1]) > 0.3  # jaw opens: bottom lip down
    assert np.nanmin(params[:, 3, 1]) < -0.3  # a brow raise
    assert np.nanmin(params[:, 10, 0]) < -0.2  # a smile pulls the left corner out
    assert all(f.head_pose is not None for f in frames)


def test_closed_reader_is_not_an_error():
    proc = subprocess.Popen(
        [sys.executable, str(SCRIPT), "--seconds", "600"], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    proc.stdout.read(5000)
    proc.stdout.close()
    assert proc.wait(timeout=60) == 0
    assert b"Traceback" not in proc.stderr.read()
