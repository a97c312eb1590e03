"""Daemon and client through a bad network: 20 % loss, duplicates, reordering, 50 ms jitter.

The relay (tests/e2e_support.py) sits between the real ``tracker-server serve``
and the real ``animation-client`` processes. The client must never apply an
older frame after a newer one, must keep animating through the loss, and must
get its calibration back after losing it: the session is cut while the daemon
re-calibrates, so the new calibration is pushed while the client is away.
"""

from __future__ import annotations

import asyncio

import pytest
from e2e_procs import Session, read_dump, start_client, start_daemon, wait_rows
from e2e_support import Impairment, TcpRelay, UdpImpairmentRelay

# every test here runs the daemon and the client as real processes for seconds
pytestmark = pytest.mark.slow


def _gaps(rows, t_from, t_to):
    ts = [r["t_us"] / 1e6 for r in rows if t_from <= r["t_us"] / 1e6 <= t_to]
    return max(b - a for a, b in zip(ts, ts[1:])) if len(ts) > 1 else float("inf")


async def test_client_through_impaired_network_never_goes_back_keeps_animating_and_recovers(tmp_path):
    # "calm": a frontal performer, so a re-calibration mid-stream finds all 14 beads.
    daemon, port = start_daemon(tmp_path, source="synthetic:calm")
    udp = await UdpImpairmentRelay(
        Impairment(loss=0.2, duplicate=0.1, reorder=0.1, jitter=0.050, seed=6)
    ).start()
    tcp = await TcpRelay(("127.0.0.1", port), udp_relay=udp).start()
    client, dump = start_client(tmp_path, tcp.port, "--wait")
    procs = (daemon, client)
    try:
        rows = await wait_rows(dump, 5, 90, procs)
        t_first = rows[0]["t_us"] / 1e6
        n0, sent0 = len(rows), udp.stats.received
        await asyncio.sleep(4.0)  # phase 1: impaired stream
        phase1 = read_dump(dump)
        sent1 = udp.stats.received - sent0
        t1 = phase1[-1]["t_us"] / 1e6

        # Phase 2: the session is cut and stays down while the daemon re-calibrates, so
        # the client misses the new calibration; it must get it back by itself.
        tcp.refusing = True
        assert tcp.cut() == 1
        n_cut = len(read_dump(dump))
        control = await Session.open(port)
        control.recalibrate()
        for _ in range(100):
            st = await control.status()
            if st["epoch"] >= 1:
                break
            await asyncio.sleep(0.1)
        assert st["epoch"] >= 1, f"the daemon did not re-calibrate: {st['tracking_reason']}"
        await asyncio.sleep(0.5)
        tcp.refusing = False
        # Frames are applied only under the calibration of their epoch: new rows mean the
        # client holds epoch 1's calibration, which it can only have had after reconnecting.
        rows = await wait_rows(dump, n_cut + 15, 40, procs)
        await control.close()
    finally:
        client.stop()
        daemon.stop()
        await tcp.close()
        udp.close()

    rows = read_dump(dump)
    seqs = [r["seq"] for r in rows]
    times = [r["t_us"] for r in rows]
    # Never an older (or repeated) frame after a newer one, in index and in capture time.
    assert all(b > a for a, b in zip(seqs, seqs[1:])), "client applied a frame out of order"
    assert all(b > a for a, b in zip(times, times[1:]))
    # The relay really did impair the stream.
    st = udp.stats
    assert st.dropped > 0.1 * st.received and st.duplicated > 0 and st.reordered() > 0, st
    # Phase 1: it kept animating: most surviving frames applied, no long freeze.
    # 80 % survive the loss; of those, the overtaken ones (held back, or out-jittered by
    # the next frame: about 16 % at 30 fps) are rightly dropped as stale: about 67 % apply.
    applied1 = len(phase1) - n0
    assert sent1 >= 10, f"the daemon sent only {sent1} frames in 4 s"
    assert applied1 >= 0.5 * sent1, (applied1, sent1)
    assert _gaps(phase1, t_first, t1) < 0.6
    # Phase 2: after losing the session and missing the re-calibration, it animates again.
    assert len(rows) >= n_cut + 15
    assert tcp.connections >= 2, "the client did not reconnect"
    assert tcp.calibrations_passed >= 2  # epoch 0 at first, epoch 1 on reconnecting
    client_log = client.log_text()
    assert "Traceback" not in client_log and "Traceback" not in daemon.log_text()
