"""The daemon's TCP sessions and UDP fan-out on loopback (port 0), with a test-double source."""

from __future__ import annotations

import asyncio
import io
import os
import socket
import struct
import threading
import time

import pytest
from daemon_support import TestClient, make_daemon

import protocol
from protocol import ErrorCode
from protocol.frame import SEQ_MOD

pytestmark = pytest.mark.asyncio


@pytest.fixture
async def daemon():
    d = make_daemon()
    await d.start()
    yield d
    await d.close()


async def subscribed(d, psk=None):
    c = await TestClient(psk).connect(d.tcp_address)
    w = await c.handshake()
    assert isinstance(w, protocol.Welcome), w
    # Like a real client, take the calibration before asking for frames: UDP frames can
    # overtake the TCP push, and a receiver with a key rejects frames it cannot verify yet.
    # (The stand-in tracker calibrates on its first frame, so the push always comes.)
    await c.expect(protocol.CalibrationPacket)
    await c.subscribe()
    return c


def consecutive(frames):
    idx = [f.index for f in frames]
    return idx == list(range(idx[0], idx[0] + len(idx)))


async def test_several_clients_receive_every_frame_from_the_daemon(daemon):
    clients = [await subscribed(daemon) for _ in range(4)]
    for c in clients:
        await c.wait_frames(30)
    for c in clients:
        assert c.calibrations and c.calibrations[0].session_id == daemon.session_id
        assert c.welcome.session_id == daemon.session_id
        assert c.rejected_from(daemon.udp_address) == [], c.rejected_data
        assert c.receiver.lost == 0
        assert consecutive(c.frames) and all(f.calibrated for f in c.frames), c.frames[:3]
        assert all(f.index == f.packet.seq for f in c.frames)
        assert c.sources == {daemon.udp_address}  # frames come from the daemon's socket only
    # Every client gets the same frame for the same index.
    common = set.intersection(*({f.index for f in c.frames} for c in clients))
    assert len(common) >= 10
    i = max(common)
    pkts = {next(f.packet for f in c.frames if f.index == i) for c in clients}
    assert len(pkts) == 1
    st = daemon.status()
    assert st["clients"]["subscribed"] == 4 and st["clients"]["established"] == 4
    for c in clients:
        await c.close()


async def test_version_mismatch_gets_an_error_naming_both_versions(daemon):
    c = await TestClient().connect(daemon.tcp_address)
    err = await c.handshake(versions=(7, 9))
    assert isinstance(err, protocol.Error) and err.code == ErrorCode.VERSION_MISMATCH
    assert "[2]" in err.reason and "[7, 9]" in err.reason
    await asyncio.wait_for(c.closed.wait(), 3)
    assert daemon.counters["version_mismatch"] == 1
    assert daemon.connections == set()


@pytest.mark.parametrize(
    "first, code, counter",
    [
        (protocol.StatusRequest(), ErrorCode.UNEXPECTED, "bad_hello"),
        (protocol.Subscribe(4000), ErrorCode.UNEXPECTED, "bad_hello"),
    ],
)
async def test_a_session_must_start_with_hello(daemon, first, code, counter):
    c = await TestClient().connect(daemon.tcp_address)
    c.send(first)
    err = await c.expect(protocol.Error)
    assert err.code == code and "hello" in err.reason
    await asyncio.wait_for(c.closed.wait(), 3)
    assert daemon.counters[counter] == 1
    assert daemon.status()["clients"]["subscribed"] == 0


@pytest.mark.parametrize(
    "raw, counter, words",
    [
        (struct.pack(">I", 10) + b"\x00" * 10, "bad_message", "magic"),
        (struct.pack(">I", 1 << 30), "too_large", "exceeds"),
        (struct.pack(">I", 0), "bad_message", "length"),
        (b"GET / HTTP/1.1\r\nHost: x\r\n\r\n", "too_large", "exceeds"),
    ],
)
async def test_garbage_hello_gets_a_clear_error_and_a_close(daemon, raw, counter, words):
    c = await TestClient().connect(daemon.tcp_address)
    c.send_raw(raw)
    err = await c.expect(protocol.Error)
    assert err.code == ErrorCode.BAD_MESSAGE and words in err.reason
    await asyncio.wait_for(c.closed.wait(), 3)
    assert daemon.counters[counter] == 1


async def test_wrong_or_missing_key_is_refused_and_the_right_key_gets_signed_frames():
    psk = b"correct horse battery staple"
    d = make_daemon(psk=psk)
    await d.start()
    try:
        bad = await TestClient(b"wrong key").connect(d.tcp_address)
        err = await bad.handshake()
        assert isinstance(err, protocol.Error) and err.code == ErrorCode.AUTH_FAILED
        assert "key" in err.reason

        skip = await TestClient().connect(d.tcp_address)
        skip.send(protocol.Hello(protocol.SUPPORTED_VERSIONS, os.urandom(16)))
        w = await skip.expect(protocol.Welcome)
        assert w.auth is True
        skip.send(protocol.Subscribe(9))  # tries to skip the proof
        err2 = await skip.expect(protocol.Error)
        assert err2.code == ErrorCode.AUTH_REQUIRED
        assert d.counters["auth_failed"] == 1 and d.counters["auth_required"] == 1

        good = await subscribed(d, psk)
        await good.wait_frames(10)
        assert good.rejected_from(d.udp_address) == []
        assert all(f.packet.tag is not None for f in good.frames)
        # A receiver with another key rejects every one of those frames.
        other = protocol.FrameReceiver(b"another key")
        other.set_calibration(good.calibrations[0])
        with pytest.raises(protocol.BadTag):
            other.receive(protocol.encode(good.frames[-1].packet))
        assert d.status()["clients"]["subscribed"] == 1
        for c in (bad, skip, good):
            await c.close()
    finally:
        await d.close()


async def test_a_late_joiner_verifies_signed_frames_after_the_sequence_wrapped():
    psk = b"k" * 16
    d = make_daemon(psk=psk)
    d.next_index = 3 * SEQ_MOD + 65500  # as if the daemon had run for ~30 hours
    await d.start()
    try:
        c = await subscribed(d, psk)
        await c.wait_frames(60)  # crosses another wrap (65536) on the way
        assert c.rejected_from(d.udp_address) == [] and consecutive(c.frames)
        assert any(f.packet.seq < 100 for f in c.frames) and any(f.packet.seq > 65000 for f in c.frames)
        await c.close()
    finally:
        await d.close()


async def test_a_client_that_vanishes_is_unsubscribed_and_others_keep_going(daemon):
    a, b = await subscribed(daemon), await subscribed(daemon)
    await a.wait_frames(5)
    await b.wait_frames(5)
    a.writer.transport.abort()  # no bye, no FIN handshake: a reset
    a.udp.close()
    for _ in range(100):
        if daemon.status()["clients"]["subscribed"] == 1:
            break
        await asyncio.sleep(0.02)
    assert daemon.status()["clients"]["subscribed"] == 1
    n = len(b.frames)
    await b.wait_frames(n + 20)
    assert b.receiver.lost == 0 and b.rejected_from(daemon.udp_address) == []
    assert daemon.counters["vanished"] + daemon.counters["closed_by_peer"] + daemon.counters["eof"] >= 1
    await b.close()


async def test_a_source_that_fails_and_comes_back():
    broken = threading.Event()
    d = make_daemon(broken=broken)
    await d.start()
    try:
        c = await subscribed(d)
        await c.wait_frames(10)
        broken.set()

        async def status_with(state):
            while True:
                s = await c.expect(protocol.Status)
                if s.fields["state"] == state:
                    return s

        s = await asyncio.wait_for(status_with("waiting for frames"), 3)
        assert "unplugged" in s.fields["source_detail"] or "not there" in s.fields["source_detail"]
        await asyncio.sleep(0.5)  # several failed re-opens with back-off
        n = len(c.frames)
        assert d.state == "waiting for frames"
        broken.clear()
        await asyncio.wait_for(status_with("running"), 3)
        await c.wait_frames(n + 10)
        assert consecutive(c.frames)  # sequence numbers count sent frames: no gap, no reset
        st = d.status()
        assert st["frames"]["source_failures"] >= 1 and st["state"] == "running"
        await c.close()
    finally:
        await d.close()


async def test_recalibration_pushes_a_new_epoch_to_every_client(daemon):
    a, b = await subscribed(daemon), await subscribed(daemon)
    await a.wait_frames(5)
    await b.wait_frames(5)
    a.send(protocol.Recalibrate())
    for c in (a, b):
        cal = await c.expect(protocol.CalibrationPacket)
        while cal.epoch == 0:
            cal = await c.expect(protocol.CalibrationPacket)
        assert cal.epoch == 1 and cal.session_id == daemon.session_id
    n = len(b.frames)
    await b.wait_frames(n + 5)
    assert b.frames[-1].packet.epoch == 1 and b.frames[-1].calibrated
    # A client joining now is sent the current calibration right after the handshake.
    late = await subscribed(daemon)
    assert [k.epoch for k in late.calibrations] == [1]
    assert daemon.status()["epoch"] == 1
    for c in (a, b, late):
        await c.close()


async def test_status_reports_rates_counters_and_clients(daemon):
    c = await subscribed(daemon)
    await c.wait_frames(40)
    s = await c.request_status()
    assert s["state"] == "running" and s["tracking"] == "tracked" and s["calibrated"]
    assert 30 < s["fps"] < 90  # the fake source runs at 60 frames/s
    assert s["frames"]["sent"] >= 40 and s["frames"]["processed"] >= s["frames"]["sent"]
    assert s["clients"] == {"connected": 1, "established": 1, "subscribed": 1, "max": 32}
    assert s["send_latency_ms"]["p99"] >= s["send_latency_ms"]["p50"] > 0
    assert s["session_id"] == daemon.session_id.hex()
    await c.close()


async def test_the_client_limit_refuses_extra_clients_with_a_reason():
    d = make_daemon(max_clients=2)
    await d.start()
    try:
        a, b = await subscribed(d), await subscribed(d)
        c = await TestClient().connect(d.tcp_address)
        err = await c.expect(protocol.Error)
        assert err.code == ErrorCode.TOO_MANY_CLIENTS and "--max-clients" in err.reason
        await asyncio.wait_for(c.closed.wait(), 3)
        assert d.counters["too_many_clients"] == 1
        await a.close()
        for _ in range(100):
            if len(d.connections) == 1:
                break
            await asyncio.sleep(0.02)
        again = await subscribed(d)  # a freed slot is usable again
        await again.wait_frames(3)
        for x in (b, again):
            await x.close()
    finally:
        await d.close()


async def test_udp_datagrams_to_the_daemon_are_never_answered(daemon):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    # A well-formed subscribe sent over UDP must not start a stream to the sender.
    sub = protocol.encode(protocol.Subscribe(s.getsockname()[1]))
    for payload in (sub, frame := protocol.frame_message(sub), os.urandom(1200), b""):
        s.sendto(payload, daemon.udp_address)
    del frame
    await asyncio.sleep(0.4)
    with pytest.raises(BlockingIOError):
        s.recv(2048)
    assert daemon.status()["udp_inbound_dropped"] == 4
    s.close()


async def test_garbage_on_both_sockets_while_valid_clients_receive_every_frame():
    d = make_daemon()
    await d.start()
    try:
        good = [await subscribed(d) for _ in range(2)]
        for c in good:
            await c.wait_frames(5)
        loop = asyncio.get_running_loop()
        ends = []
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # Idle connections that never say hello (half-open from the daemon's view).
        for _ in range(20):
            ends.append(await asyncio.open_connection(*d.tcp_address))
        # Connections that send garbage, oversized lengths, or a hello cut in half.
        for payload in (
            os.urandom(300),
            struct.pack(">I", 70000) + b"x" * 100,
            protocol.frame_message(protocol.encode(protocol.Hello()))[:9],
            b"\xff" * 5000,
        ):
            r, w = await asyncio.open_connection(*d.tcp_address)
            w.write(payload)
            ends.append((r, w))
        # A flood of junk datagrams at the frame socket, paced so the test client is not starved.
        for i in range(300):
            udp.sendto(os.urandom(i % 1400 + 1), d.udp_address)
            if i % 30 == 0:
                await asyncio.sleep(0.005)
        # An established client that starts sending garbage mid-session.
        rogue = await subscribed(d)
        rogue.send_raw(struct.pack(">I", 5) + b"\xfc\x01\x99zz")
        await asyncio.sleep(1.6)  # past the handshake and message deadlines (1 s here)
        n = [len(c.frames) for c in good]
        for c, k in zip(good, n):
            await c.wait_frames(k + 10)
        for c in good:
            assert c.receiver.lost == 0 and consecutive(c.frames)
            assert c.rejected_from(d.udp_address) == []
        st = d.status()
        rej = st["rejected"]
        assert rej.get("handshake_timeout", 0) >= 20 + 1  # the idle ones and the half hello
        assert rej.get("bad_message", 0) + rej.get("too_large", 0) >= 4
        assert st["udp_inbound_dropped"] == 300
        assert st["clients"]["subscribed"] == 2 and st["clients"]["connected"] == 2
        loop.call_soon(udp.close)
        for _, w in ends:
            w.close()
        for c in good:
            await c.close()
    finally:
        await d.close()


async def test_shutdown_says_bye_and_the_recording_holds_every_packet_sent():
    buf = io.BytesIO()
    buf.close = lambda: None  # keep the bytes readable after the daemon closes the file
    d = make_daemon(record=buf)
    await d.start()
    c = await subscribed(d)
    await c.wait_frames(20)
    c.send(protocol.Recalibrate())
    while (await c.expect(protocol.CalibrationPacket)).epoch != 1:
        pass
    await d.close("maintenance")
    bye = await c.expect(protocol.Bye)
    assert bye.reason == "maintenance"
    await asyncio.wait_for(c.closed.wait(), 3)
    buf.seek(0)
    packets = [protocol.decode(p) for p in protocol.iter_stream(buf)]
    cals = [p for p in packets if isinstance(p, protocol.CalibrationPacket)]
    frames = [p for p in packets if isinstance(p, protocol.FramePacket)]
    assert isinstance(packets[0], protocol.CalibrationPacket)
    assert [k.epoch for k in cals] == [0, 1]
    assert [f.seq for f in frames] == list(range(len(frames)))
    assert len(frames) == d.sent_frames >= len(c.frames)
    got = {f.index: f.packet for f in c.frames}
    assert all(frames[i] == p for i, p in got.items())  # byte-for-byte what the client got
    await c.close()


async def test_each_client_gets_the_frame_parts_it_asked_for_and_the_recording_all():
    """Eyes and the pose-unsure flag go only to clients that named them in SUBSCRIBE:
    a client of an earlier version gets the frames it always got, which it decodes, and
    both clients' frames verify under their own keys; the recording keeps every part."""
    buf = io.BytesIO()
    buf.close = lambda: None
    psk = b"k" * 32
    d = make_daemon(record=buf, extras=True, psk=psk)
    await d.start()
    try:
        new = await subscribed(d, psk)
        old = await TestClient(psk).connect(d.tcp_address)
        await old.handshake()
        await old.expect(protocol.CalibrationPacket)
        await old.subscribe(ext=())
        await new.wait_frames(20)
        await old.wait_frames(20)
        for c in (new, old):
            assert c.rejected_from(d.udp_address) == [], c.rejected_data
        assert all(f.packet.eyes is not None for f in new.frames)
        assert any(f.packet.pose_unsure for f in new.frames)
        assert not any(f.packet.pose_unsure or f.packet.eyes is not None for f in old.frames)
        assert all(f.packet.head_pose is not None for f in old.frames)
        # the same frame, with and without the negotiated parts
        common = {f.index for f in new.frames} & {f.index for f in old.frames}
        i = max(common)
        a = next(f.packet for f in new.frames if f.index == i)
        b = next(f.packet for f in old.frames if f.index == i)
        assert a.without(protocol.frame.ALL_EXTENSIONS)._replace(tag=None) == b._replace(tag=None)
        await old.close()
        await new.close()
    finally:
        await d.close("done")
    buf.seek(0)
    frames = [
        p
        for p in (protocol.decode(x) for x in protocol.iter_stream(buf))
        if isinstance(p, protocol.FramePacket)
    ]
    assert frames and all(f.eyes is not None for f in frames)
    assert any(f.pose_unsure for f in frames)


async def test_a_slow_tracker_drops_frames_instead_of_falling_behind():
    d = make_daemon(fps=60.0, pipeline_delay=0.05)  # 50 ms per frame against a 16.7 ms clock
    await d.start()
    try:
        c = await subscribed(d)
        await c.wait_frames(15)
        st = await c.request_status()
        assert st["frames"]["dropped"] > st["frames"]["processed"]  # about 2 of 3 skipped
        assert 10 < st["fps"] < 25
        # Each frame sent is the newest one: capture-to-send stays one tracker time, no backlog.
        assert st["send_latency_ms"]["p50"] < 50 + 2 * 16.7 + 20
        assert consecutive(c.frames) and c.receiver.lost == 0  # seq counts frames sent
        await c.close()
    finally:
        await d.close()


async def test_a_send_delay_puts_frames_on_the_frame_clock():
    d = make_daemon(fps=60.0, send_delay_ms=25.0)
    await d.start()
    try:
        c = await subscribed(d)
        await c.wait_frames(30)
        st = await c.request_status()
        assert st["send_delay_ms"] == 25.0
        assert 25.0 <= st["send_latency_ms"]["p50"] < 25.0 + 2 * 16.7  # not before, and on the clock
        assert consecutive(c.frames)
        await c.close()
    finally:
        await d.close()


async def test_hundreds_of_connections_neither_stall_frames_nor_lock_out_for_long():
    d = make_daemon()
    await d.start()
    socks = []
    try:
        c = await subscribed(d)
        await c.wait_frames(5)
        for _ in range(300):  # opened and left silent: a connection flood
            s = socket.socket()
            s.setblocking(False)
            try:
                s.connect(d.tcp_address)
            except BlockingIOError:
                pass
            socks.append(s)
        n = len(c.frames)
        await c.wait_frames(n + 30)
        assert c.receiver.lost == 0 and consecutive(c.frames)
        st = d.status()
        assert st["rejected"].get("too_many_clients", 0) >= 1  # (the rest wait in the backlog)
        assert st["clients"]["connected"] <= d.limits.max_pending + 1
        for s in socks:
            s.close()
        await asyncio.sleep(1.3)  # the handshake deadline (1 s here) frees the pending slots
        late = await subscribed(d)
        await late.wait_frames(3)
        await late.close()
        await c.close()
    finally:
        for s in socks:
            s.close()
        await d.close()


async def test_a_client_that_stops_reading_is_dropped_not_buffered_for():
    from tracker_server.daemon.session_server import Limits

    d = make_daemon(
        limits=Limits(
            handshake_timeout=1.0,
            message_timeout=1.0,
            close_grace=0.5,
            write_buffer_limit=8192,
            max_messages_per_second=10_000,
        )
    )
    await d.start()
    try:
        good = await subscribed(d)
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.connect(d.tcp_address)
        s.setblocking(False)
        hello = protocol.frame_message(protocol.encode(protocol.Hello(nonce=os.urandom(16))))
        ask = protocol.frame_message(protocol.encode(protocol.StatusRequest())) * 100
        s.send(hello)
        for _ in range(8):  # ~800 status replies of ~1 KB that it never reads
            try:
                s.send(ask)
            except (BlockingIOError, ConnectionError):
                break
            await asyncio.sleep(0.05)
        for _ in range(100):
            if d.counters["slow_reader"]:
                break
            await asyncio.sleep(0.02)
        assert d.counters["slow_reader"] == 1
        assert len(d.connections) == 1  # only the good client is left
        n = len(good.frames)
        await good.wait_frames(n + 10)
        assert consecutive(good.frames)
        s.close()
        await good.close()
    finally:
        await d.close()


async def test_while_calibration_waits_the_daemon_says_why_on_stderr_and_in_status_without_flooding(caplog):
    import logging

    import numpy as np
    from daemon_support import FakeResult

    d = make_daemon()
    why = "looking for beads: found 11 of 14 markers; none near your mouth corners; face the camera"
    r = FakeResult(0, "searching", np.full((14, 2), np.nan), np.zeros(14, bool), None, None, None, why)
    with caplog.at_level(logging.WARNING, logger="tracker_server.daemon"):
        for _ in range(30):  # a second of frames that all wait
            d._on_result(None, r, None, 1000)
    said = [rec.getMessage() for rec in caplog.records if "looking for beads" in rec.getMessage()]
    assert said == [why]  # once, not every frame
    st = d.status()
    assert st["tracking"] == "searching" and st["tracking_reason"] == why and not st["calibrated"]


async def test_recalibration_counts_down_in_the_status_then_makes_a_new_epoch():
    # The performer asked (key R in the client): every client's STATUS says what to do
    # ("hold a relaxed face ...: 3, 2, 1"), then comes a calibration with the next epoch.
    d = make_daemon(recalibrate_countdown_s=2.0)
    await d.start()
    try:
        a, b = await subscribed(d), await subscribed(d)
        a.send(protocol.Recalibrate())
        reason, t0 = "", time.monotonic()
        while not reason.startswith("hold") and time.monotonic() - t0 < 1.5:
            await asyncio.sleep(0.1)  # STATUS is recomputed every 0.25 s at most
            reason = (await b.request_status())["tracking_reason"]
        assert reason.startswith("hold a relaxed face, looking at the camera: ")
        assert [k.epoch for k in b.calibrations] == [0]  # not yet: the countdown runs
        cal = await b.expect(protocol.CalibrationPacket, timeout=10)
        while cal.epoch == 0:
            cal = await b.expect(protocol.CalibrationPacket, timeout=10)
        assert cal.epoch == 1
        await b.wait_frames(len(b.frames) + 3)
        assert not (await b.request_status())["tracking_reason"].startswith("hold")
    finally:
        await d.close()
