"""The daemon's parts on their own: source loop, fan-out, recorder, and their composition."""

from __future__ import annotations

import asyncio
import logging
import os
import select
import socket
import time

import numpy as np
import pytest
from daemon_support import FakeResult, FakeSource, make_daemon

import protocol
from protocol.auth import derive_connection_key
from protocol.layout import STANDARD_NEUTRAL
from tracker_server.capture.sources import CapturedFrame, CaptureThread, FrameClock
from tracker_server.daemon.fan_out import FanOut
from tracker_server.daemon.recording import Recorder
from tracker_server.daemon.session_server import Limits
from tracker_server.daemon.source_loop import SourceLoop

SID = bytes(range(8))
PSK = b"parts key"
CAL = protocol.CalibrationPacket.from_neutral(
    SID, 0, (8, 8), STANDARD_NEUTRAL, tracker="t", tracker_version="1", time_base_us=1_000_000
)
PACKET = protocol.FramePacket.from_params(0, 1_000_000, 0, np.zeros((14, 2)))


def _frame(i: int = 0) -> CapturedFrame:
    return CapturedFrame(i, np.zeros((8, 8, 3), np.uint8), time.monotonic_ns(), 1_000_000 + i)


def _result(packet=PACKET, cal=None, status="tracked") -> FakeResult:
    return FakeResult(0, status, STANDARD_NEUTRAL.copy(), np.zeros(14, bool), None, packet, cal)


class Sink:
    def __init__(self):
        self.events: list[tuple] = []

    def on_image(self, frame):
        self.events.append(("image", frame.index))

    def on_calibration(self, cal):
        self.events.append(("calibration", cal.epoch))

    def on_frame(self, frame, packet, cal):
        self.events.append(("frame", frame.index, cal.epoch))


def test_the_source_loop_passes_a_calibration_on_before_its_frames_and_no_frame_before_one():
    sink = Sink()
    loop = SourceLoop(CaptureThread(FakeSource(), FakeSource, clock=FrameClock()), None, sink)
    loop.on_result(_frame(0), _result(), None, 1000)  # not calibrated yet
    loop.on_result(_frame(1), _result(cal=CAL, status="calibrated"), None, 1000)
    loop.on_result(_frame(2), _result(packet=None, status="searching"), None, 1000)
    loop.on_result(_frame(3), None, RuntimeError("tracker bug"), 1000)
    loop.on_result(_frame(4), _result(), None, 1000)
    assert sink.events == [("calibration", 0), ("frame", 1, 0), ("frame", 4, 0)]
    assert (loop.processed, loop.pipeline_errors, loop.tracking) == (5, 1, "tracked")
    t = time.monotonic()
    assert loop.request_recalibration(t) and loop.recalibration.is_set()
    assert loop.request_recalibration(t + 0.1) and loop.recalibrations_joined == 1  # joins it
    loop.recalibration_state = "calibrating"  # the tracker thread took the request
    loop.on_result(_frame(5), _result(cal=CAL, status="calibrated"), None, 1000)
    assert loop.recalibration_state == "idle"
    ended = time.monotonic()
    assert not loop.request_recalibration(ended + 1.0)  # within two seconds of its end
    assert loop.request_recalibration(ended + 2.5)


class FakeConnection:
    """What the fan-out uses of a ClientConnection."""

    def __init__(self, port: int, key: bytes | None):
        self.peer = ("127.0.0.1", port)
        self.signer = protocol.FrameSigner(key) if key is not None else None
        self.session = type("S", (), {"established": True, "client_software": "", "version": 2})()
        self.closing = False
        self.close_reason = ""
        self.transport = None
        self.sent: list = []

    def log(self, level, fmt, *args):
        pass

    def send(self, message):
        self.sent.append(message)


def _udp_sink() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _received(s: socket.socket) -> list[bytes]:
    out = []
    while select.select([s], [], [], 0.2)[0]:
        out.append(s.recv(2048))
    return out


def test_the_fan_out_signs_for_each_subscriber_with_its_key_and_only_for_subscribers():
    loop = asyncio.new_event_loop()
    fan = FanOut(SID, PSK, Limits(max_clients=4))
    socks = [_udp_sink() for _ in range(3)]
    try:
        fan.start(loop, "127.0.0.1")
        keys = [derive_connection_key(PSK, SID, os.urandom(16), os.urandom(16)) for _ in range(2)]
        conns = [FakeConnection(s.getsockname()[1], k) for s, k in zip(socks, keys + [None])]
        for c, s in zip(conns, socks):
            assert fan.admit(c)
            assert fan.subscribe(c, s.getsockname()[1])
        fan.established(conns[0], CAL)
        assert conns[0].sent == [CAL]
        out = fan.send(_frame(), PACKET, CAL)
        fan.unsubscribe(conns[1])
        fan.send(_frame(1), PACKET, CAL)
        got = [_received(s) for s in socks]
        assert [len(g) for g in got] == [2, 1, 0]  # B left after one; C never proved the key
        for g, k in zip(got, keys):
            rx = protocol.FrameReceiver(PSK)
            rx.set_session(SID, key=k, first_index=0)
            assert [rx.receive(d).index for d in g] == list(range(len(g)))
        with pytest.raises(protocol.BadTag):  # A's frame is no good to B
            rx.receive(got[0][1])
        player = protocol.FrameReceiver(PSK)  # the room's and the recording's bytes
        player.set_calibration(CAL)
        assert player.receive(out.for_stream()).index == 0
        assert fan.sender.sent == 2 and fan.subscribed_count == 2
    finally:
        fan.close()
        loop.close()
        for s in socks:
            s.close()


def test_a_client_gets_each_calibration_once_when_its_handshake_meets_the_push():
    """A calibration reached the clients by two roads: the handshake's current calibration, and
    the push the tracker thread queued on the loop. A client established in between gets it once;
    the next calibration reaches everyone, and a client that left is forgotten."""
    fan = FanOut(SID, PSK, Limits(max_clients=4))
    early, late = FakeConnection(1, None), FakeConnection(2, None)
    assert fan.admit(early) and fan.admit(late)
    fan.established(early, None)  # before the first calibration
    fan.established(late, CAL)  # the calibration is current, and its push still queued
    fan.push(CAL)
    assert early.sent == [CAL] and late.sent == [CAL]
    status = protocol.Status({"state": "tracking"})
    fan.push(status)
    fan.push(status)  # anything but a calibration goes as often as it is pushed
    assert late.sent == [CAL, status, status]
    again = protocol.CalibrationPacket.from_neutral(
        SID, 1, (8, 8), STANDARD_NEUTRAL, tracker="t", tracker_version="1", time_base_us=1_000_000
    )
    fan.push(again)
    assert early.sent[-1] == again and late.sent[-1] == again
    fan.remove(late)
    assert late not in fan._calibrated


def test_the_recording_holds_the_calibration_then_the_frames(tmp_path):
    path = tmp_path / "take.stream"
    rec = Recorder(FrameClock(), record=open(path, "wb"), record_name=str(path))
    rec.on_calibration(CAL, object())
    rec.on_frame(protocol.encode(PACKET))
    rec.close()
    with open(path, "rb") as f:
        kinds = [type(protocol.decode(r.data)).__name__ for r in protocol.iter_records(f)]
    assert kinds == ["CalibrationPacket", "FramePacket"]
    assert rec.status() == {"recording": str(path)}


def test_a_full_disk_stops_the_recording_not_the_tracker(tmp_path, caplog):
    class FullDisk:
        closed = False
        writes = 0

        def write(self, data):
            self.writes += 1
            if self.writes > 1:  # the stream header goes in; the first record does not
                raise OSError(28, "No space left on device")

        def flush(self):
            pass

        def close(self):
            self.closed = True

    f = FullDisk()
    rec = Recorder(FrameClock(), record=f, record_name="take.stream")
    with caplog.at_level(logging.ERROR, logger="tracker_server"):
        rec.on_frame(protocol.encode(PACKET))
        rec.on_frame(protocol.encode(PACKET))
    assert not rec.recording and f.closed
    assert [r.getMessage() for r in caplog.records] == [
        "recording take.stream failed, stopped: No space left on device"
    ]
    rec.close()


def test_the_daemon_is_wired_before_it_starts_and_its_frame_counter_never_goes_back():
    async def run():
        d = make_daemon()
        d.next_index = 500
        await d.start()
        try:
            with pytest.raises(RuntimeError, match="before it starts"):
                d.room = None
            with pytest.raises(ValueError, match="only moves forward"):
                d.next_index = 10
            assert d.next_index >= 500
        finally:
            await d.close()

    asyncio.run(run())
