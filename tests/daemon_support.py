"""A loopback test client for the daemon's network tests, beside the stand-in daemon.

The network tests are about sessions and fan-out, so they run the daemon of
:mod:`tracker_server.daemon.network_only` (a tiny deterministic source and a
stand-in pipeline); the end-to-end tests run the real ``serve`` path on the
synthetic performer.
"""

from __future__ import annotations

import asyncio
import os
import socket

import protocol
from protocol import CalibrationPacket, FrameReceiver, MessageReader, ProtocolError, frame_message
from protocol.connection import ClientSession, Failed
from tracker_server.daemon.network_only import NEUTRAL, FakePipeline, FakeResult, FakeSource, make_daemon

__all__ = ["NEUTRAL", "FakePipeline", "FakeResult", "FakeSource", "TestClient", "make_daemon"]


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

    async def subscribe(self, rcvbuf=1 << 20, ext=None):
        loop = asyncio.get_running_loop()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        sock.bind(("127.0.0.1", 0))
        self.udp, _ = await loop.create_datagram_endpoint(lambda: _Datagrams(self), sock=sock)
        self.udp_port = sock.getsockname()[1]
        assert self.session is not None
        assert (
            self.session.subscribe(self.udp_port)
            if ext is None
            else self.session.subscribe(self.udp_port, ext)
        )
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
