"""Killing and restarting either process mid-stream: the other side reports it and carries on.

SIGKILL, not a polite shutdown: the killed side sends no BYE, exactly as when
it crashes or its machine loses power.
"""

from __future__ import annotations

import asyncio

import pytest
from e2e_procs import Session, read_dump, start_client, start_daemon, wait_rows

# every test here runs the daemon and the client as real processes for seconds
pytestmark = pytest.mark.slow


async def _status_until(port: int, pred, timeout: float = 30.0) -> dict:
    """Poll the daemon's status over a session of our own until ``pred(status)`` holds."""
    s = await Session.open(port)
    try:
        for _ in range(int(timeout * 10)):
            st = await s.status()
            if pred(st):
                return st
            await asyncio.sleep(0.1)
        raise AssertionError(f"daemon status never matched: clients {st['clients']}")
    finally:
        await s.close()


async def test_daemon_killed_and_restarted_client_reports_and_reconnects(tmp_path):
    daemon, port = start_daemon(tmp_path)
    client, dump = start_client(tmp_path, port)
    daemon2 = None
    try:
        await wait_rows(dump, 10, 90, (daemon, client))
        daemon.kill()
        await asyncio.sleep(1.0)
        assert client.alive(), "the client exited when the daemon died"
        n_before = len(read_dump(dump))
        daemon2, port2 = start_daemon(tmp_path, name="daemon2", port=port)
        assert port2 == port
        rows = await wait_rows(dump, n_before + 10, 60, (daemon2, client))
    finally:
        client.stop()
        if daemon2 is not None:
            daemon2.stop()
        daemon.stop()
    log = client.log_text()
    # It said so: the connection state changes are on its console.
    assert "reconnecting in" in log, log
    assert log.count("connected to 127.0.0.1") >= 2, log
    assert "Traceback" not in log
    # The new daemon is a new session (a new id), whose frames play in order.
    import re

    sessions = re.findall(r"connected to 127\.0\.0\.1:\d+, session ([0-9a-f]+)", log)
    assert len(set(sessions)) >= 2, sessions
    new = rows[n_before:]
    assert new[0]["t_us"] > rows[n_before - 1]["t_us"]
    assert all(b["seq"] > a["seq"] for a, b in zip(new, new[1:]))


async def test_client_killed_and_restarted_daemon_reports_and_serves_it_again(tmp_path):
    daemon, port = start_daemon(tmp_path)
    client, dump = start_client(tmp_path, port)
    client2 = None
    try:
        await wait_rows(dump, 10, 90, (daemon, client))
        client.kill()
        # The daemon notices the vanished client and stops sending to it.
        await _status_until(port, lambda st: st["clients"]["subscribed"] == 0)
        client2, dump2 = start_client(tmp_path, port, name="client2")
        await wait_rows(dump2, 10, 60, (daemon, client2))
        st = await _status_until(port, lambda st: st["clients"]["subscribed"] == 1)
        assert daemon.alive()
    finally:
        if client2 is not None:
            client2.stop()
        client.stop()
        daemon.stop()
    log = daemon.log_text()
    assert "gone" in log, log[-2000:]
    assert log.count("subscribed: frames to udp") >= 2
    assert sum(st["rejected"].get(k, 0) for k in ("vanished", "eof", "closed_by_peer")) >= 1, st["rejected"]
    assert "Traceback" not in log
