"""A recorded session replayed through the client decodes to exactly what the client applied live."""

from __future__ import annotations

import subprocess
import sys

import pytest
from e2e_procs import read_dump, start_client, start_daemon, wait_rows
from e2e_support import ROOT, python_env

# every test here runs the daemon and the client as real processes for seconds
pytestmark = pytest.mark.slow


async def test_recorded_session_replays_to_the_same_parameters_as_live(tmp_path):
    rec = tmp_path / "session.stream"
    daemon, port = start_daemon(tmp_path, "--record", str(rec))
    client, dump = start_client(tmp_path, port)
    try:
        await wait_rows(dump, 60, 120, (daemon, client))
    finally:
        client.stop()
        daemon.stop()  # closes the recording cleanly
    live = read_dump(dump)
    replay_dump = tmp_path / "replay.jsonl"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "animation_client",
            "--stream",
            str(rec),
            "--no-window",
            "--fast",
            "--dump-jsonl",
            str(replay_dump),
        ],
        capture_output=True,
        text=True,
        env=python_env(),
        cwd=str(ROOT),
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    replay = {row["seq"]: row for row in read_dump(replay_dump)}
    assert len(live) >= 60
    # Every frame applied live is in the recording and decodes to the same parameters
    # (bit for bit: both are the same quantised bytes) and the same capture time.
    missing = [row["seq"] for row in live if row["seq"] not in replay]
    assert not missing, f"live frames absent from the replay: {missing[:10]}"
    for row in live:
        assert replay[row["seq"]]["params"] == row["params"], row["seq"]
        assert replay[row["seq"]]["t_us"] == row["t_us"], row["seq"]
    # And the replay holds the frames sent before this client subscribed as well.
    assert min(replay) <= live[0]["seq"] and max(replay) >= live[-1]["seq"]
    assert any(any(p is not None and p != [0.0, 0.0] for p in row["params"]) for row in live), (
        "the session never moved: the comparison would prove little"
    )
