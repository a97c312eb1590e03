"""The asyncio adapter of ClientSession against small servers on 127.0.0.1."""

from __future__ import annotations

import ast
import asyncio
import os
import random
import struct
from pathlib import Path

import pytest

import protocol
from protocol import frame_message
from protocol.connection import (
    ByeReceived,
    CalibrationReceived,
    ClientSession,
    Close,
    Failed,
    Ready,
    Send,
    ServerSession,
    StatusReceived,
    SubscribeTo,
)
from protocol.layout import STANDARD_NEUTRAL
from protocol.session_asyncio import Closed, SessionStream, Tick

SID = b"S" * 8
ROOT = Path(__file__).resolve().parent.parent


def _wire(message) -> bytes:
    return frame_message(protocol.encode(message))


async def _serve(handler):
    """A server on an ephemeral port running ``handler(reader, writer)``; (server, port)."""

    async def run(reader, writer):
        try:
            await handler(reader, writer)
        finally:
            writer.close()

    server = await asyncio.start_server(run, "127.0.0.1", 0)
    return server, server.sockets[0].getsockname()[1]


def _daemon(after_subscribe, received: list | None = None):
    """A daemon's session: handshake, then ``after_subscribe`` messages once subscribed."""

    async def handler(reader, writer):
        server = ServerSession(SID, os.urandom(16), peer="test-daemon", udp_port=7371)
        while data := await reader.read(65536):
            for act in server.feed(data):
                if received is not None:
                    received.append(act)
                if isinstance(act, Send):
                    writer.write(_wire(act.message))
                elif isinstance(act, SubscribeTo):
                    for m in after_subscribe:
                        writer.write(_wire(m))
            await writer.drain()
            if server.closed:
                return

    return handler


async def _events(port, *, timeout=None, on_ready=None) -> list:
    session = ClientSession(os.urandom(16), peer="test-client", handshake_timeout=timeout)
    stream = await SessionStream.open("127.0.0.1", port, session, timeout=5.0)
    out = []
    try:
        async with asyncio.timeout(5.0):  # a hang fails the test instead of the suite
            async for ev in stream:
                out.append(ev)
                if isinstance(ev, Ready):
                    session.subscribe(9999)
    finally:
        await stream.aclose()
    return out


async def test_events_come_in_order_and_the_iterator_ends_with_the_session():
    cal = protocol.CalibrationPacket.from_neutral(
        SID, 0, (640, 480), STANDARD_NEUTRAL, tracker="t", tracker_version="1"
    )
    server, port = await _serve(_daemon([cal, protocol.Status({"tracking": "ok"}), protocol.Bye("stopping")]))
    async with server:
        events = await _events(port)
    assert [type(e) for e in events] == [Ready, CalibrationReceived, StatusReceived, ByeReceived]
    assert events[0].session_id == SID and events[0].udp_port == 7371
    assert events[1].packet() == cal
    assert events[2].fields == {"tracking": "ok"} and events[3].reason == "stopping"


async def test_requests_made_while_iterating_reach_the_daemon_and_bye_on_close():
    received: list = []
    server, port = await _serve(_daemon([protocol.Status({})], received))
    async with server:
        stream = await SessionStream.open("127.0.0.1", port, ClientSession(os.urandom(16)))
        async for ev in stream:
            if isinstance(ev, Ready):
                stream.session.subscribe(4242)
            elif isinstance(ev, StatusReceived):
                break
        await stream.aclose("done here")
        await asyncio.sleep(0.05)
    assert any(isinstance(a, SubscribeTo) and a.udp_port == 4242 for a in received)
    assert received[-1] == Close("bye", "done here")


@pytest.mark.parametrize("handshaken", [False, True])
async def test_a_closed_socket_is_one_closed_event(handshaken):
    async def handler(reader, writer):
        if handshaken:
            server = ServerSession(SID, os.urandom(16))
            for act in server.feed(await reader.read(65536)):
                if isinstance(act, Send):
                    writer.write(_wire(act.message))
            await writer.drain()
        # then hang up

    server, port = await _serve(handler)
    async with server:
        events = await _events(port)
    assert events[-1] == Closed(established=handshaken)
    assert [type(e) for e in events] == ([Ready] if handshaken else []) + [Closed]


async def test_a_silent_daemon_times_the_handshake_out():
    async def handler(reader, writer):
        await reader.read()  # says nothing, until the client hangs up

    server, port = await _serve(handler)
    async with server:
        t0 = asyncio.get_running_loop().time()
        events = await _events(port, timeout=0.2)
        took = asyncio.get_running_loop().time() - t0
    assert len(events) == 1 and isinstance(events[0], Failed) and events[0].kind == "timeout"
    assert took < 2.0


async def test_wake_at_gives_ticks_with_the_loops_clock():
    server, port = await _serve(_daemon([]))
    async with server:
        stream = await SessionStream.open("127.0.0.1", port, ClientSession(os.urandom(16)))
        loop = asyncio.get_running_loop()
        ticks = []
        async with asyncio.timeout(5.0):
            async for ev in stream:
                if isinstance(ev, Ready):
                    stream.wake_at(loop.time() + 0.05)
                elif isinstance(ev, Tick):
                    ticks.append(ev.now)
                    if len(ticks) == 2:
                        break
                    stream.wake_at(ev.now + 0.05)
        await stream.aclose()
    assert ticks[1] - ticks[0] >= 0.05 and stream.now == ticks[1]


NOT_A_DAEMON = [
    (struct.pack(">I", 10) + b"\x00" * 10, "bad_message"),  # not a facecast packet
    (b"HTTP/1.1 400 Bad Request\r\n\r\n", "too_large"),  # not a daemon at all
    (struct.pack(">I", 1 << 30), "too_large"),  # oversize
    (_wire(protocol.Status({})), "unexpected"),  # not WELCOME
]


@pytest.mark.parametrize("garbage, kind", NOT_A_DAEMON)
async def test_a_hostile_peers_garbage_is_the_sessions_failed_event(garbage, kind):
    async def handler(reader, writer):
        await reader.read(65536)
        writer.write(garbage)
        await writer.drain()
        await reader.read()  # hold the socket open: the failure must not wait for the close

    server, port = await _serve(handler)
    async with server:
        events = await _events(port, timeout=3.0)
    assert len(events) == 1 and isinstance(events[0], Failed) and events[0].kind == kind, events


@pytest.mark.parametrize("seed", range(12))
async def test_random_bytes_from_a_peer_end_the_stream_in_one_event(seed):
    rng = random.Random(seed)
    garbage = rng.randbytes(rng.randrange(1, 300))

    async def handler(reader, writer):
        await reader.read(65536)
        writer.write(garbage)
        await writer.drain()
        await reader.read()

    server, port = await _serve(handler)
    async with server:
        events = await _events(port, timeout=0.2)
    # Whatever the bytes, the stream ends with the session's one failure (a partial
    # message waits for the handshake deadline), and nothing raises.
    assert len(events) == 1 and isinstance(events[0], Failed), events


async def test_no_daemon_raises_oserror_from_open():
    server, port = await _serve(_daemon([]))
    server.close()
    await server.wait_closed()
    with pytest.raises(OSError):
        await SessionStream.open("127.0.0.1", port, ClientSession(os.urandom(16)), timeout=2.0)


def test_only_the_adapter_drives_a_client_session():
    """Every module of the applications and benchmarks that makes a ClientSession runs it
    through SessionStream: one loop, not one per caller."""
    bad = []
    for top in ("animation_client", "tracker_server", "scripts"):
        for path in sorted((ROOT / top).rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            names = {
                alias.name
                for node in ast.walk(tree)
                if isinstance(node, ast.ImportFrom)
                for alias in node.names
            }
            where = str(path.relative_to(ROOT))
            # bench_web.py carries the session over a WebSocket, not a TCP stream.
            if "ClientSession" in names and "SessionStream" not in names and where != "scripts/bench_web.py":
                bad.append(where)
    assert bad == []
