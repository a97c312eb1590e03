"""Test doubles and a loopback test client for the daemon's network tests.

The network tests are about sessions and fan-out, so they use a tiny
deterministic source (8x8 images, controllable failures) and a stand-in
pipeline with the real Pipeline's surface; the end-to-end test runs the real
``serve`` path on the synthetic performer.
"""

from __future__ import annotations

import asyncio
import os
import socket
import threading
from dataclasses import dataclass

import numpy as np

import protocol
from protocol import CalibrationPacket, FrameReceiver, MessageReader, ProtocolError, frame_message
from protocol.connection import ClientSession, Failed
from protocol.layout import STANDARD_NEUTRAL
from tracker_server.capture.sources import CaptureThread, FrameClock, Source, SourceError, _Pacer
from tracker_server.daemon.service import Daemon
from tracker_server.daemon.session_server import Limits
from tracker_server.synthetic.expressions import ExpressionScript

NEUTRAL = STANDARD_NEUTRAL


class FakeSource(Source):
    """8x8 frames paced at ``fps``; ``broken`` (shared Event) makes reads and re-opens fail."""

    def __init__(self, fps: float = 60.0, broken: threading.Event | None = None):
        self.description = "fake:test"
        self.fps = fps
        self.broken = broken or threading.Event()
        self._pacer = _Pacer(fps)
        self._i = 0

    def read(self):
        if self.broken.is_set():
            raise SourceError("fake:test stopped delivering frames (unplugged)")
        img = np.full((8, 8, 3), self._i % 256, np.uint8)
        self._i += 1
        return img, self._pacer.wait()


@dataclass(frozen=True)
class FakeResult:
    index: int
    status: str
    markers: np.ndarray
    predicted: np.ndarray
    params: np.ndarray | None
    packet: protocol.FramePacket | None
    new_calibration: CalibrationPacket | None
    reason: str = ""


class FakePipeline:
    """Calibrates on the first frame and on request (epoch + 1); then scripted parameters."""

    def __init__(self, session_id: bytes, *, delay: float = 0.0):
        self.session_id = session_id
        self.calibration: CalibrationPacket | None = None
        self._recal = True
        self._epoch = -1
        self._i = 0
        self._seq = 0
        self.script = ExpressionScript(seed=1, duration=600)
        self.delay = delay
        self.t0: int | None = None

    def request_recalibration(self):
        self._recal = True

    def process(self, image, t_us):
        if self.delay:
            import time

            time.sleep(self.delay)
        i, self._i = self._i, self._i + 1
        new = None
        status = "tracked"
        if self._recal:
            self._recal = False
            self._epoch += 1
            self.t0 = t_us
            new = self.calibration = CalibrationPacket.from_neutral(
                self.session_id,
                self._epoch,
                (image.shape[1], image.shape[0]),
                NEUTRAL,
                tracker="fake",
                tracker_version="1",
                time_base_us=t_us,
            )
            status = "calibrated"
        params = self.script.params((t_us - self.t0) / 1e6)
        pkt = protocol.FramePacket.from_params(self._seq, t_us, self._epoch, params)
        self._seq += 1
        return FakeResult(i, status, NEUTRAL.copy(), np.zeros(14, bool), params, pkt, new)


def make_daemon(
    *,
    psk=None,
    fps=60.0,
    max_clients=32,
    broken=None,
    limits=None,
    record=None,
    backoff=(0.05, 0.2),
    send_delay_ms=0.0,
    pipeline_delay=0.0,
    recalibrate_countdown_s=0.0,
) -> Daemon:
    sid = os.urandom(8)
    broken = broken or threading.Event()
    clock = FrameClock()
    src = FakeSource(fps, broken)

    def reopen():
        if broken.is_set():
            raise SourceError("fake:test is not there")
        return FakeSource(fps, broken)

    cap = CaptureThread(src, reopen, clock=clock, backoff=backoff)
    lim = limits or Limits(
        max_clients=max_clients, handshake_timeout=1.0, message_timeout=1.0, close_grace=0.5
    )
    return Daemon(
        cap,
        FakePipeline(sid, delay=pipeline_delay),
        session_id=sid,
        psk=psk,
        limits=lim,
        record=record,
        record_name="test.stream" if record else "",
        send_delay_ms=send_delay_ms,
        recalibrate_countdown_s=recalibrate_countdown_s,
    )


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, client):
        self.client = client

    def datagram_received(self, data, addr):
        self.client._on_datagram(data, addr)


class TestClient:
    """A minimal client: handshake (ClientSession), subscribe, collect frames through
    protocol.FrameReceiver. Every message from the daemon is also kept in ``messages`` for
    the tests to examine, and ``send``/``send_raw`` let a test misbehave on purpose."""

    __test__ = False  # not a pytest class

    def __init__(self, psk: bytes | None = None):
        self.psk = psk
        self.receiver = FrameReceiver(psk)
        self.messages: asyncio.Queue = asyncio.Queue()
        self.calibrations: list[CalibrationPacket] = []
        self.frames: list = []  # AcceptedFrame
        self.rejected_all: list[tuple[str, tuple]] = []
        self.rejected_data: list = []
        self.sources: set = set()
        self.welcome = None
        self.session: ClientSession | None = None
        self.frame_key = None
        self.udp = None
        self.udp_port = None
        self._mr = MessageReader()
        self._reader_task = None
        self.closed = asyncio.Event()

    async def connect(self, addr):
        self.reader, self.writer = await asyncio.open_connection(*addr)
        self._reader_task = asyncio.create_task(self._read_loop())
        return self

    async def _read_loop(self):
        try:
            while True:
                data = await self.reader.read(65536)
                if not data:
                    break
                for chunk in self._mr.feed(data):
                    msg = protocol.decode(chunk)
                    if isinstance(msg, CalibrationPacket):
                        self.calibrations.append(msg)
                        self.receiver.set_calibration(msg)
                    await self.messages.put(msg)
        except (ConnectionError, ProtocolError):
            pass
        finally:
            self.closed.set()

    def send(self, msg):
        self.writer.write(frame_message(protocol.encode(msg)))

    def send_raw(self, data: bytes):
        self.writer.write(data)

    async def expect(self, kind, timeout=3.0):
        """Next message of type ``kind`` (others before it are discarded)."""

        async def get():
            while True:
                m = await self.messages.get()
                if isinstance(m, kind):
                    return m

        return await asyncio.wait_for(get(), timeout)

    async def request_status(self, timeout=3.0) -> dict:
        """A fresh status: drop queued messages (calibrations are kept in .calibrations)."""
        while not self.messages.empty():
            self.messages.get_nowait()
        self.send(protocol.StatusRequest())
        return (await self.expect(protocol.Status, timeout)).fields

    async def handshake(self, versions=protocol.SESSION_VERSIONS):
        """Run the handshake with ``protocol.connection.ClientSession``; the daemon's WELCOME,
        or its ERROR when it refused (a wrong daemon proof fails the test)."""
        session = self.session = ClientSession(
            os.urandom(16), psk=self.psk, versions=versions, peer="test-client"
        )
        session.start()
        self.send_raw(session.data_to_send())
        w = self.welcome = await self.expect((protocol.Welcome, protocol.Error))
        events = session.receive(w)
        while not isinstance(w, protocol.Error) and not session.established:
            failed = [e for e in events if isinstance(e, Failed)]
            assert not failed, failed[0].message
            self.send_raw(session.data_to_send())
            reply = await self.expect((protocol.AuthOk, protocol.Error))
            if isinstance(reply, protocol.Error):
                return reply
            events = session.receive(reply)
        if isinstance(w, protocol.Error):
            return w
        self.frame_key = session.frame_key
        self.receiver.set_session(w.session_id, key=session.frame_key, first_index=w.first_index)
        return w

    async def subscribe(self, rcvbuf=1 << 20):
        loop = asyncio.get_running_loop()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        sock.bind(("127.0.0.1", 0))
        self.udp, _ = await loop.create_datagram_endpoint(lambda: _Datagrams(self), sock=sock)
        self.udp_port = sock.getsockname()[1]
        assert self.session is not None and self.session.subscribe(self.udp_port)
        self.send_raw(self.session.data_to_send())

    def _on_datagram(self, data, addr):
        # Loopback is shared with other programs on this machine: a stray datagram from
        # elsewhere must not count against the daemon, so rejections keep their source.
        try:
            self.frames.append(self.receiver.receive(data))
            self.sources.add(addr)
        except ProtocolError as e:
            self.rejected_all.append((e.reason, addr))
            self.rejected_data.append((e, data[:40]))

    def rejected_from(self, addr) -> list[str]:
        return [r for r, a in self.rejected_all if a == tuple(addr)]

    async def wait_frames(self, n, timeout=5.0):
        async def poll():
            while len(self.frames) < n:
                await asyncio.sleep(0.01)

        await asyncio.wait_for(poll(), timeout)

    async def close(self):
        if self.udp is not None:
            self.udp.close()
        self.writer.close()
        try:
            await self.writer.wait_closed()
        except ConnectionError:
            pass
        if self._reader_task:
            self._reader_task.cancel()
