"""Attacks on the daemon from the network: replay across clients and recordings, message
batching, log amplification, re-calibration churn, dual-stack listening."""

from __future__ import annotations

import asyncio
import io
import logging
import os
import socket

import msgpack
import pytest
from daemon_support import TestClient, make_daemon

import protocol
from protocol.frame import SEQ_MOD
from protocol.wire import pack_header
from tracker_server.daemon.session_server import Limits

pytestmark = pytest.mark.asyncio
PSK = b"correct horse battery staple"


async def subscribed(d, psk=None):
    c = await TestClient(psk).connect(d.tcp_address)
    w = await c.handshake()
    assert isinstance(w, protocol.Welcome), w
    await c.expect(protocol.CalibrationPacket)
    await c.subscribe()
    return c


async def _advance(d, to: int) -> None:
    """Move the daemon's frame counter on, as if it had run for a long time."""
    while d.next_index < to:  # the tracker thread increments it concurrently
        d.next_index = to
        await asyncio.sleep(0.05)


def _send_udp(port: int, data: bytes) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(data, ("127.0.0.1", port))


async def test_frames_seen_by_one_client_or_recorded_never_verify_for_a_later_client():
    """A keyless attacker replays an old frame (seen by another client, or from the
    recording) to a client that joined after the 16-bit wrap: it must be rejected, and
    the genuine frames keep flowing."""
    rec = io.BytesIO()
    rec.close = lambda: None
    d = make_daemon(psk=PSK, record=rec)
    await d.start()
    try:
        a = await subscribed(d, PSK)
        await a.wait_frames(20)
        old = [f for f in a.frames if f.index < 1000][5:15]
        assert old
        await _advance(d, SEQ_MOD + 30)  # past the wrap, as after ~36 min at 30 fps
        b = await subscribed(d, PSK)
        await b.wait_frames(5)
        assert b.frames[0].index >= SEQ_MOD  # full index, known from WELCOME
        assert b.welcome.first_index >= SEQ_MOD
        await d.close()
        d = None
        recorded = [
            r.data
            for r in protocol.iter_records(io.BytesIO(rec.getvalue()))
            if r.data[2] == protocol.PacketType.FRAME
        ]
        # What A saw and what the recording holds, replayed to B.
        seen_by_a = [protocol.sign_frame(a.frame_key, f.index, f.packet) for f in old]
        n_before = len(b.frames)
        for data in seen_by_a + recorded[5:15]:
            with pytest.raises(protocol.ProtocolError) as e:
                b.receiver.receive(data)
            assert e.value.reason in ("bad_tag", "stale"), e.value
        assert len(b.frames) == n_before
        # The recording verifies with the stream key (it is playable with the key file).
        player = protocol.FrameReceiver(PSK)
        cal = protocol.decode(next(r.data for r in protocol.iter_records(io.BytesIO(rec.getvalue()))))
        player.set_calibration(cal)
        assert [player.receive(x).index for x in recorded[:10]] == list(range(10))
        await a.close()
        await b.close()
    finally:
        if d is not None:
            await d.close()


async def test_one_forged_datagram_far_ahead_does_not_freeze_an_unkeyed_client():
    d = make_daemon()
    await d.start()
    try:
        c = await subscribed(d)
        await c.wait_frames(10)
        newest = c.frames[-1]
        forged = protocol.encode(newest.packet._replace(seq=(newest.index + 30_000) % SEQ_MOD))
        c._on_datagram(forged, tuple(d.udp_address))  # as if spoofed from the daemon itself
        n = len(c.frames)
        await c.wait_frames(n + 20)
        assert c.frames[n].index <= newest.index + 10  # the genuine stream carried on
        assert c.rejected_from(d.udp_address).count("jump") == 1
        await c.close()
    finally:
        await d.close()


def counting_status_calls(d):
    """``d`` with its status computation counted: returns (d, [calls so far])."""
    calls = [0]
    status = d.status

    def counting_status():
        calls[0] += 1
        return status()

    d.status = counting_status
    return d, calls


async def test_a_batch_of_thousands_of_requests_in_one_write_is_refused_cheaply():
    d, calls = counting_status_calls(make_daemon())
    await d.start()
    try:
        r, w = await asyncio.open_connection(*d.tcp_address)
        hello = protocol.frame_message(protocol.encode(protocol.Hello(nonce=os.urandom(16))))
        ask = protocol.frame_message(protocol.encode(protocol.StatusRequest()))
        w.write(hello + ask * 8191)  # one 64 KiB write
        calls_before = calls[0]
        fresh = await TestClient().connect(d.tcp_address)
        assert isinstance(await asyncio.wait_for(fresh.handshake(), 2.0), protocol.Welcome)
        data = await asyncio.wait_for(r.read(1 << 20), 3.0)
        while chunk := await asyncio.wait_for(r.read(1 << 20), 3.0):
            data += chunk
        replies = [protocol.decode(m) for m in protocol.MessageReader().feed(data)]
        assert [type(m).__name__ for m in replies] == ["Error"]
        assert "messages in a second" in replies[0].reason
        assert d.counters["flooding"] == 1
        assert calls[0] - calls_before <= 1
        w.close()
        await fresh.close()
    finally:
        await d.close()


async def test_status_is_computed_at_most_every_quarter_second():
    d, calls = counting_status_calls(make_daemon())
    await d.start()
    try:
        c = await subscribed(d)
        before = calls[0]
        for _ in range(20):
            await c.request_status()
        assert calls[0] - before <= 3
        await c.close()
    finally:
        await d.close()


async def test_oversized_hello_before_auth_writes_a_short_log_line_and_repeats_are_limited(caplog):
    caplog.set_level(logging.INFO, logger="tracker_server")
    d = make_daemon(
        psk=PSK,
        limits=Limits(handshake_timeout=1.0, message_timeout=1.0, close_grace=0.3, log_lines_per_peer=5),
    )
    await d.start()
    try:
        big = protocol.frame_message(
            pack_header(protocol.PacketType.HELLO) + msgpack.packb({"versions": [2], "nonce": b"x" * 60_000})
        )
        for _ in range(30):
            r, w = await asyncio.open_connection(*d.tcp_address)
            w.write(big)
            await r.read()
            w.close()
        for _ in range(50):
            if d.counters["bad_message"] == 30:
                break
            await asyncio.sleep(0.02)
        assert d.counters["bad_message"] == 30
        lines = [rec.getMessage() for rec in caplog.records if "closed" in rec.getMessage()]
        assert 1 <= len(lines) <= 5, lines
        assert max(len(x) for x in lines) < 400
    finally:
        await d.close()


async def test_peer_strings_are_logged_shortened_and_without_control_characters(caplog):
    caplog.set_level(logging.INFO, logger="tracker_server")
    d = make_daemon()
    await d.start()
    try:
        c = await TestClient().connect(d.tcp_address)
        c.send(protocol.Hello(nonce=os.urandom(16), peer="evil\nFAKE LOG LINE " + "x" * 200))
        await c.expect(protocol.Welcome)
        await asyncio.sleep(0.1)
        line = next(r.getMessage() for r in caplog.records if "connected" in r.getMessage())
        assert "\n" not in line and len(line) < 200
        await c.close()
    finally:
        await d.close()


async def test_recalibration_requests_are_honoured_at_most_every_two_seconds():
    d = make_daemon()
    await d.start()
    try:
        c = await subscribed(d)
        for _ in range(10):
            c.send(protocol.Recalibrate())
        await asyncio.sleep(0.3)
        # one re-calibration: the others joined it while it ran (restarting nothing) or,
        # once it had ended, came too soon
        ignored = d.counters.get("recalibrate_ignored", 0)
        assert d.source.calibration.epoch == 1 and d.source.recalibrations_joined + ignored == 9
        c.send(protocol.Recalibrate())
        await asyncio.sleep(0.1)
        assert d.counters["recalibrate_ignored"] == ignored + 1 and d.source.calibration.epoch == 1
        await c.close()
    finally:
        await d.close()


async def test_recalibrate_needs_the_key_when_the_daemon_has_one():
    d = make_daemon(psk=PSK)
    await d.start()
    try:
        c = await TestClient().connect(d.tcp_address)
        c.send(protocol.Hello(nonce=os.urandom(16)))
        await c.expect(protocol.Welcome)
        c.send(protocol.Recalibrate())
        err = await c.expect(protocol.Error)
        assert err.code == protocol.ErrorCode.AUTH_REQUIRED
        assert d.counters["auth_required"] == 1 and not d._recal.is_set()
    finally:
        await d.close()


async def test_listening_on_any_ipv6_address_accepts_ipv4_clients_too():
    if not socket.has_ipv6:
        pytest.skip("no IPv6 on this machine")
    d = make_daemon()
    d.host = "::"
    try:
        await d.start()
    except OSError as e:
        pytest.skip(f"cannot bind :: here: {e}")
    try:
        c = await TestClient().connect(("127.0.0.1", d.port))
        assert isinstance(await c.handshake(), protocol.Welcome)
        await c.expect(protocol.CalibrationPacket)
        await c.subscribe()
        await c.wait_frames(5)
        await c.close()
    finally:
        await d.close()


async def test_lag_watch_says_when_tracking_falls_behind_and_when_it_keeps_up_again():
    from tracker_server.daemon.source_loop import LagWatch

    w = LagWatch(window_s=2.0)
    assert w.update(0.0, 0, 0) is None
    assert w.update(2.0, 60, 58) is None and not w.behind  # 29 of 30: keeping up
    line = w.update(4.0, 120, 68)  # 5 of 30 frames/s
    assert w.behind and "falling behind its source: 5.0 of 30.0 frames/s" in line
    assert w.update(6.0, 180, 80) is None  # still behind: said once
    assert "keeps up" in w.update(8.0, 240, 138)
    assert w.update(10.0, 240, 138) is None  # a source that stopped is not the tracker's lag


async def test_a_daemon_whose_tracker_cannot_keep_up_says_so(caplog):
    # 60 frames/s from the source, 20 ms a frame in the tracker: about 45 % are tracked.
    # Before, nothing said so (frames were counted dropped, nothing more).
    caplog.set_level(logging.INFO, logger="tracker_server")
    d = make_daemon(fps=60.0, pipeline_delay=0.03)
    await d.start()
    try:
        c = await subscribed(d)
        for _ in range(60):
            await asyncio.sleep(0.1)
            if d.source.lag.behind:
                break
        assert d.source.lag.behind
        assert any("falling behind its source" in r.getMessage() for r in caplog.records)
        st = await c.request_status()
        assert st["behind"] is True and st["source_fps"] > 40
        await c.close()
    finally:
        await d.close()
