"""Recorded sessions read back and plotted (scripts/plot_session.py): a PNG, losses and
predictions counted."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from e2e_support import ROOT, python_env

import protocol
from animation_client.playback import session_log
from animation_client.playback import session_plot as plot_session
from protocol.layout import STANDARD_NEUTRAL


def _stream(path, n=90, skip=(), predicted_at=()):
    sid = b"plottest"
    cal = protocol.CalibrationPacket.from_neutral(sid, 0, (640, 480), STANDARD_NEUTRAL, time_base_us=10**9)
    with open(path, "wb") as f:
        w = protocol.StreamWriter(f, flush_each=False)
        w.write(protocol.encode(cal), 10**9)
        for i in range(n):
            if i in skip:
                continue
            params = np.zeros((14, 2))
            params[list(protocol.REFERENCE)] = np.nan
            params[10, 0] = np.sin(i / 10) * 0.5
            pred = np.zeros(14, bool)
            pred[12] = i in predicted_at
            t = 10**9 + i * 33_333
            w.write(protocol.encode(protocol.FramePacket.from_params(i, t, 0, params, pred)), t + 2_000)
        w.flush()


def test_stream_is_read_with_losses_predictions_and_send_latency(tmp_path):
    f = tmp_path / "s.fcs"
    _stream(f, skip={10, 11, 12, 40}, predicted_at={5, 6, 50})
    s = session_log.read_session(f)
    assert len(s) == 86
    assert sum(s.lost_before) == 4
    assert s.lost_before[10] == 3 and s.lost_before[37] == 1
    assert sum(int(p.sum()) for p in s.predicted) == 3
    assert s.status[0] == "calibrated" and set(s.status[1:]) == {"tracked"}
    assert s.latency_ms["capture to send"] == pytest.approx([2.0] * 86)
    assert s.params_array()[20, 10, 0] == pytest.approx(np.sin(2.3) * 0.5, abs=1 / 127)  # frame 23


def test_plot_script_writes_a_png(tmp_path):
    f = tmp_path / "s.fcs"
    _stream(f, skip={30})
    out = tmp_path / "plot.png"
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts/plot_session.py"), str(f), "-o", str(out)],
        capture_output=True,
        text=True,
        env=python_env(),
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(out)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_client_jsonl_with_latency_fields(tmp_path):
    f = tmp_path / "d.jsonl"
    rows = []
    for i in range(20):
        p = [None] * 14
        p[10] = [0.1 * (i % 5), 0.0]
        rows.append(
            {
                "index": i if i < 10 else i + 2,
                "t_us": 5_000_000 + 33_333 * i,
                "params": p,
                "apply_us": 5_000_000 + 33_333 * i + 1500,
            }
        )
    f.write_text("".join(json.dumps(r) + "\n" for r in rows))
    s = session_log.read_session(f)
    assert s.kind == "client-jsonl" and len(s) == 20
    assert sum(s.lost_before) == 2 and s.lost_before[10] == 2
    assert s.latency_ms["capture to apply"] == pytest.approx([1.5] * 20)
    out = plot_session.plot(s, tmp_path / "d.png")
    assert out.stat().st_size > 20_000


def test_bad_input_is_one_line_error(tmp_path):
    f = tmp_path / "junk.jsonl"
    f.write_text("this is not json\n")
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts/plot_session.py"), str(f)],
        capture_output=True,
        text=True,
        env=python_env(),
        timeout=60,
    )
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "not JSON" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts/plot_session.py"), str(tmp_path / "missing.fcs")],
        capture_output=True,
        text=True,
        env=python_env(),
        timeout=60,
    )
    assert r.returncode == 2 and "no such file" in r.stderr


def test_missing_matplotlib_is_a_clear_message(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(SystemExit, match="matplotlib is not installed.*facecast\\[plot\\]"):
        plot_session._pyplot()
