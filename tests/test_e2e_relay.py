"""The impairment relay does what the fault tests rely on: loss, duplication, reordering, jitter.

If the relay silently forwarded everything in order, the fault tests on the
daemon and client would pass without proving anything; these tests pin it.
"""

from __future__ import annotations

import asyncio
import socket
import time

import numpy as np
import pytest
from e2e_support import Impairment, TcpRelay, UdpImpairmentRelay

import protocol
from protocol.session import MessageReader, Subscribe, frame_message

N = 600


def _frame(i: int) -> bytes:
    params = np.zeros((14, 2))
    params[list(protocol.REFERENCE)] = np.nan
    params[2, 0] = (i % 200) / 200
    return protocol.encode(protocol.FramePacket.from_params(i, 1000 * i, 0, params))


async def _run_relay(imp: Impairment):
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    rx.setblocking(False)
    relay = await UdpImpairmentRelay(imp, target=rx.getsockname()).start()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    arrivals: list[tuple[float, int]] = []
    sent_at = {}
    try:
        for i in range(N):
            sent_at[i] = time.monotonic()
            tx.sendto(_frame(i), ("127.0.0.1", relay.port))
            if i % 20 == 19:
                await asyncio.sleep(0.004)
        await asyncio.sleep(imp.jitter + imp.reorder_delay + 0.2)
        while True:
            try:
                data = rx.recv(2048)
            except BlockingIOError:
                break
            arrivals.append((time.monotonic(), protocol.decode(data).seq))
    finally:
        relay.close()
        rx.close()
        tx.close()
    return relay.stats, arrivals


async def test_udp_relay_loses_duplicates_and_reorders_at_the_configured_rates():
    stats, arrivals = await _run_relay(Impairment(seed=1))
    assert stats.received == N
    assert 0.15 * N < stats.dropped < 0.25 * N
    assert 0.05 * N < stats.duplicated < 0.15 * N
    seqs = [s for _, s in arrivals]
    assert len(seqs) == stats.forwarded == N - stats.dropped + stats.duplicated
    assert len(set(seqs)) == N - stats.dropped  # each surviving frame, some twice
    assert len(seqs) - len(set(seqs)) == stats.duplicated
    late = sum(1 for a, b in zip(seqs, seqs[1:]) if b < a)
    assert late > 0.05 * N  # genuinely out of order
    assert stats.reordered() > 0.05 * N


async def test_udp_relay_is_reproducible_from_its_seed():
    a, _ = await _run_relay(Impairment(seed=7, jitter=0.0, reorder=0.0))
    b, _ = await _run_relay(Impairment(seed=7, jitter=0.0, reorder=0.0))
    assert (a.dropped, a.duplicated) == (b.dropped, b.duplicated)
    assert a.order == b.order


async def test_tcp_relay_rewrites_subscribe_and_cut_resets_both_sides():
    udp = await UdpImpairmentRelay(Impairment(loss=0.0)).start()
    got: list[bytes] = []
    closed = asyncio.Event()

    async def daemon(reader, writer):
        msgs = MessageReader()
        while data := await reader.read(4096):
            got.extend(msgs.feed(data))
            writer.write(frame_message(protocol.encode(protocol.Bye("ok"))))
        closed.set()

    server = await asyncio.start_server(daemon, "127.0.0.1", 0)
    relay = await TcpRelay(server.sockets[0].getsockname()[:2], udp_relay=udp).start()
    try:
        reader, writer = await asyncio.open_connection("127.0.0.1", relay.port)
        writer.write(frame_message(protocol.encode(Subscribe(4242))))
        await writer.drain()
        reply = await asyncio.wait_for(reader.read(4096), 5)
        assert protocol.decode(MessageReader().feed(reply)[0]) == protocol.Bye("ok")
        assert protocol.decode(got[0]) == Subscribe(udp.port)
        assert udp.target == ("127.0.0.1", 4242)
        assert relay.cut() == 1
        await asyncio.wait_for(closed.wait(), 5)
        with pytest.raises((ConnectionError, asyncio.IncompleteReadError)):
            data = await asyncio.wait_for(reader.read(4096), 5)
            if not data:
                raise ConnectionResetError("closed")
    finally:
        writer.close()
        await relay.close()
        server.close()
        udp.close()
