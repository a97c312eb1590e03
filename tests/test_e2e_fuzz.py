"""Hostile input at both processes while a valid client is connected.

100,000 malformed inputs: datagrams at the client's frame port and at the
daemon's UDP socket, and TCP connections to the daemon each carrying a
malformed or out-of-order message. The session is authenticated (PSK), so
mutations of real frames are as hostile as it gets: they decode, but their tag
cannot verify (and, coming from another port than the daemon's, the client
drops them before decoding: ``foreign_source``). Nothing may crash, the valid client must receive every frame,
and the counters must account for every input.
"""

from __future__ import annotations

import asyncio
import random
import re

import pytest
from e2e_procs import Session, read_dump, start_client, start_daemon, wait_rows
from e2e_support import (
    fuzz_tcp,
    fuzz_udp,
    malformed_datagrams,
    malformed_tcp_payloads,
    udp_kernel_drops,
)

import protocol

N_CLIENT_UDP = 60_000
N_DAEMON_UDP = 25_000
N_DAEMON_TCP = 15_000

# every test here runs the daemon and the client as real processes for seconds
pytestmark = pytest.mark.slow


def _recorded_frames(path) -> list[bytes]:
    out = []
    with open(path, "rb") as f:
        try:
            for rec in protocol.iter_records(f):
                if rec.data[2] == int(protocol.PacketType.FRAME):
                    out.append(rec.data)
        except protocol.StreamTruncated:
            pass  # the daemon is still writing
    return out


def _summary(log: str) -> tuple[int, int, int]:
    m = re.search(r"applied (\d+) frames, lost (\d+), rejected (\d+)", log)
    assert m, f"no counters summary in the client's log:\n{log[-1500:]}"
    return tuple(int(x) for x in m.groups())


async def test_fuzz_both_processes_nothing_crashes_valid_client_gets_every_frame(tmp_path):
    key = tmp_path / "key"
    key.write_text("correct horse battery staple\n")
    rec = tmp_path / "sent.stream"
    daemon, port = start_daemon(tmp_path, "--psk-file", str(key), "--record", str(rec))
    client, dump = start_client(tmp_path, port, "--psk-file", str(key))
    try:
        await wait_rows(dump, 10, 90, (daemon, client))
        await asyncio.sleep(1.2)  # the recording is flushed once a second
        log = daemon.log_text()
        client_udp = int(re.search(r"subscribed: frames to udp 127\.0\.0\.1:(\d+)", log).group(1))
        daemon_udp = int(re.search(r"udp=127\.0\.0\.1:(\d+)", log).group(1))
        valid = _recorded_frames(rec)
        assert len(valid) >= 10
        control = await Session.open(port, psk=b"correct horse battery staple")
        before = await control.status()
        rng = random.Random(2026)
        results = await asyncio.gather(
            fuzz_udp(
                ("127.0.0.1", client_udp),
                malformed_datagrams(rng, valid, N_CLIENT_UDP, signed=True),
                per_burst=30,
                burst_interval=0.010,
            ),
            fuzz_udp(
                ("127.0.0.1", daemon_udp),
                malformed_datagrams(random.Random(7), valid, N_DAEMON_UDP, signed=True),
                per_burst=40,
                burst_interval=0.008,
            ),
            fuzz_tcp(
                ("127.0.0.1", port), malformed_tcp_payloads(random.Random(8), N_DAEMON_TCP), concurrency=12
            ),
        )
        sent_client, sent_daemon_udp, tcp_outcomes = results
        assert sent_client + sent_daemon_udp + sum(tcp_outcomes.values()) >= 100_000
        await asyncio.sleep(1.0)  # let the last inputs be counted
        after = await control.status()
        # A datagram that finds the receive buffer full is dropped by the kernel, which
        # counts it per socket; read those counts while the sockets exist.
        kernel_daemon = udp_kernel_drops(daemon_udp)
        kernel_client = udp_kernel_drops(client_udp)
        assert daemon.alive() and client.alive(), "a process died under fuzzing"
        n_applied_live = len(read_dump(dump))
        await control.close()
    finally:
        client.stop()
        daemon.stop()

    # Daemon: every TCP connection closed with a counted reason, every datagram counted.
    assert tcp_outcomes["refused"] == 0 and tcp_outcomes["timeout"] == 0, tcp_outcomes
    rejected = {k: after["rejected"].get(k, 0) - before["rejected"].get(k, 0) for k in after["rejected"]}
    assert sum(rejected.values()) == N_DAEMON_TCP, rejected
    counted = after["udp_inbound_dropped"] - before["udp_inbound_dropped"]
    assert counted + (kernel_daemon or 0) == N_DAEMON_UDP, (counted, kernel_daemon)
    assert counted >= 0.9 * N_DAEMON_UDP
    assert after["clients"]["subscribed"] == 1  # the valid client, still served
    # Client: every frame the daemon sent while it was subscribed, none lost, none forged.
    rows = read_dump(dump)
    seqs = [r["seq"] for r in rows]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "the valid client missed frames"
    assert len(rows) >= n_applied_live
    applied, lost, rejected_c = _summary(client.log_text())
    assert applied == len(rows) and lost == 0
    # Every datagram is counted: rejected by the client, or (on a starved machine) dropped
    # by the kernel for a full buffer; the valid frames above arrived either way.
    assert rejected_c + (kernel_client or 0) == N_CLIENT_UDP, (rejected_c, kernel_client)
    assert rejected_c >= 0.95 * N_CLIENT_UDP
    for p in (daemon, client):
        assert "Traceback" not in p.log_text(), p.log_text()[-2000:]


N_CLIENT_TCP = 5_000


async def test_client_ignores_and_counts_malformed_messages_on_its_session(tmp_path):
    """A hostile or broken daemon side: junk messages injected into a live session."""
    from e2e_support import TcpRelay, malformed_messages

    from protocol.session import Status

    daemon, port = start_daemon(tmp_path)
    relay = await TcpRelay(("127.0.0.1", port)).start()
    client, dump = start_client(tmp_path, relay.port)
    try:
        rows = await wait_rows(dump, 10, 90, (daemon, client))
        control = await Session.open(port)
        real = [protocol.encode(control.messages[0])] if control.messages else []
        real.append(protocol.encode(Status(await control.status())))
        await control.close()
        junk = list(malformed_messages(random.Random(11), real, N_CLIENT_TCP))
        # The client routes any message whose type byte says CALIBRATION to its decoder.
        n_cal = sum(1 for j in junk if len(j) >= 3 and j[2] == 0x02)
        n0 = len(rows)
        for i in range(0, N_CLIENT_TCP, 250):  # in bursts, between the daemon's messages
            assert relay.inject_to_client(junk[i : i + 250]) == 1
            await asyncio.sleep(0.02)
        rows = await wait_rows(dump, n0 + 30, 60, (daemon, client))
        assert client.alive() and daemon.alive()
    finally:
        client.stop()
        daemon.stop()
        await relay.close()
    log = client.log_text()
    # The session survived (one connection), the frames kept coming in order...
    assert relay.connections == 1, "the client dropped its session over the junk"
    seqs = [r["seq"] for r in read_dump(dump)]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    # ...and every junk message was rejected and counted (malformed session messages by
    # the network input, calibration-typed ones by the decoder), but only the first few
    # printed: a hostile daemon cannot flood the console.
    warned = log.count("ignored a malformed message from the daemon")
    applied, lost, rejected = _summary(log)
    assert rejected == N_CLIENT_TCP, (rejected, n_cal)
    assert 1 <= warned <= 5
    assert "Traceback" not in log
