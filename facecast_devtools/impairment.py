"""A bad network between a facecast daemon and a client, on loopback: for tests and benchmarks.

``UdpImpairmentRelay`` sits between the daemon's frame sender and the client's
UDP socket and does to datagrams what a bad network does: drops some, sends
some twice, delays each by a random jitter (so packets overtake each other)
and holds some back further (explicit reordering). Every decision comes from a
seeded ``random.Random`` so a failing run can be repeated exactly.

``TcpRelay`` forwards the session connection and can cut every connection
through it at once (a cable pulled) or refuse new ones for a while. It also
rewrites the client's SUBSCRIBE so the daemon sends frames to the UDP relay
rather than to the client directly: the client does not need to know it is
being impaired.

Both bind to 127.0.0.1 on port 0 only.
"""

from __future__ import annotations

import asyncio
import dataclasses
import random
import socket
from dataclasses import dataclass, field

import protocol
from protocol.session import MessageReader, Subscribe, frame_message

LOOPBACK = "127.0.0.1"


@dataclass
class Impairment:
    """What the relay does to each datagram (probabilities in [0, 1], times in seconds)."""

    loss: float = 0.20
    duplicate: float = 0.10
    reorder: float = 0.10  # chance a datagram is held back an extra reorder_delay
    reorder_delay: float = 0.060
    jitter: float = 0.050  # uniform extra delay in [0, jitter]
    base_delay: float = 0.0
    seed: int = 0


@dataclass
class RelayStats:
    """What the UDP relay did so far: datagrams received, dropped, duplicated, held back, sent."""

    received: int = 0
    dropped: int = 0
    duplicated: int = 0
    held_back: int = 0
    forwarded: int = 0
    # Arrival order (1-based) of each forwarded datagram, to measure reordering.
    order: list[int] = field(default_factory=list)

    def reordered(self) -> int:
        """Forwarded datagrams that left after one that arrived later than them."""
        n, highest = 0, 0
        for k in self.order:
            if k < highest:
                n += 1
            highest = max(highest, k)
        return n


class UdpImpairmentRelay(asyncio.DatagramProtocol):
    """Forward datagrams arriving at ``port`` to ``target`` with loss, duplication, jitter, reordering.

    ``target`` may be set later (``TcpRelay`` sets it from the client's SUBSCRIBE).
    Replies from the target side are not relayed: facecast frames flow one way.
    """

    def __init__(self, impairment: Impairment | None = None, target: tuple[str, int] | None = None):
        self.imp = impairment or Impairment()
        self.rng = random.Random(self.imp.seed)
        self.target = target
        self.stats = RelayStats()
        self.transport: asyncio.DatagramTransport | None = None
        self.out: socket.socket | None = None
        self.port = 0
        self.enabled = True  # False: forward everything untouched (for a clean phase)

    async def start(self) -> UdpImpairmentRelay:
        """Bind to 127.0.0.1 on a free port (:attr:`port`) and start relaying."""
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=(LOOPBACK, 0))
        self.port = self.transport.get_extra_info("sockname")[1]
        # A separate unconnected socket to send from, so forwarded datagrams come from
        # a loopback address like the daemon's own.
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.out.bind((LOOPBACK, 0))
        self.out.setblocking(False)
        self.send_port = self.out.getsockname()[1]  # where forwarded frames come from
        return self

    def close(self) -> None:
        """Stop relaying and close both sockets."""
        if self.transport is not None:
            self.transport.close()
        if self.out is not None:
            self.out.close()
            self.out = None

    def datagram_received(self, data: bytes, addr) -> None:
        """Drop, duplicate, delay or hold back one datagram, as :attr:`imp` says."""
        st = self.stats
        st.received += 1
        k = st.received
        if not self.enabled:
            self._send(data, k)
            return
        r = self.rng
        if r.random() < self.imp.loss:
            st.dropped += 1
            return
        copies = 2 if r.random() < self.imp.duplicate else 1
        if copies == 2:
            st.duplicated += 1
        loop = asyncio.get_running_loop()
        for _ in range(copies):
            delay = self.imp.base_delay + r.uniform(0.0, self.imp.jitter)
            if r.random() < self.imp.reorder:
                st.held_back += 1
                delay += self.imp.reorder_delay
            loop.call_later(delay, self._send, data, k)

    def _send(self, data: bytes, k: int) -> None:
        if self.target is None or self.out is None:
            return
        try:
            self.out.sendto(data, self.target)
        except OSError:
            return  # the client's socket is gone (it is being restarted): a lost datagram
        self.stats.forwarded += 1
        self.stats.order.append(k)


class TcpRelay:
    """Forward TCP connections from ``port`` to ``target``; cut them on demand.

    With ``udp_relay`` set, a client's SUBSCRIBE {udp_port} is rewritten to the
    UDP relay's port and the UDP relay's target becomes the client's real port, and
    the daemon's WELCOME {udp} names the UDP relay's port (clients take frames only
    from the port WELCOME names; unkeyed sessions only: with a key the proofs cover it).
    """

    def __init__(self, target: tuple[str, int], udp_relay: UdpImpairmentRelay | None = None):
        self.target = target
        self.udp_relay = udp_relay
        self.server: asyncio.base_events.Server | None = None
        self.port = 0
        self.refusing = False
        self.drop_calibrations = False  # swallow calibration pushes to the client
        self.calibrations_dropped = 0
        self.calibrations_passed = 0
        self.connections = 0
        self.subscribes = 0
        self._writers: set[asyncio.StreamWriter] = set()
        self._client_writers: set[asyncio.StreamWriter] = set()

    async def start(self) -> TcpRelay:
        """Listen on 127.0.0.1 on a free port (:attr:`port`)."""
        self.server = await asyncio.start_server(self._handle, LOOPBACK, 0)
        self.port = self.server.sockets[0].getsockname()[1]
        return self

    async def close(self) -> None:
        """Stop listening and cut every connection."""
        self.cut()
        if self.server is not None:
            self.server.close()
            await self.server.wait_closed()

    def inject_to_client(self, packets: list[bytes]) -> int:
        """Write length-prefixed ``packets`` to every client, between the daemon's messages.

        The relay re-frames the daemon's stream and writes whole messages, so an
        injected message never splits one of the daemon's. Returns the connections written to.
        """
        data = b"".join(frame_message(p) for p in packets)
        n = 0
        for w in list(self._client_writers):
            if not w.transport.is_closing():
                w.write(data)
                n += 1
        return n

    def cut(self) -> int:
        """Abort every connection through the relay (both sides see a reset). Returns how many."""
        n = 0
        for w in list(self._writers):
            w.transport.abort()
            n += 1
        self._writers.clear()
        return n // 2

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self.refusing:
            writer.transport.abort()
            return
        try:
            up_reader, up_writer = await asyncio.open_connection(*self.target)
        except OSError:
            writer.transport.abort()
            return
        self.connections += 1
        self._writers |= {writer, up_writer}
        self._client_writers.add(writer)
        client_host = writer.get_extra_info("peername")[0]
        to_daemon = asyncio.create_task(self._pump(reader, up_writer, rewrite_from=client_host))
        to_client = asyncio.create_task(self._pump(up_reader, writer, to_client=True))
        try:
            await asyncio.wait({to_daemon, to_client}, return_when=asyncio.FIRST_COMPLETED)
        except asyncio.CancelledError:
            pass  # the relay is closing
        finally:
            for t in (to_daemon, to_client):
                t.cancel()
            self._client_writers.discard(writer)
            for w in (writer, up_writer):
                self._writers.discard(w)
                w.transport.abort()

    async def _pump(self, reader, writer, rewrite_from: str | None = None, to_client: bool = False) -> None:
        msgs = MessageReader() if (rewrite_from and self.udp_relay) or to_client else None
        while True:
            try:
                data = await reader.read(65536)
            except OSError:
                return
            if not data:
                return
            if to_client and msgs is not None:
                data = self._filter_to_client(msgs, data)
            elif msgs is not None and rewrite_from is not None:
                data = self._rewrite(msgs, data, rewrite_from)
            if data:
                writer.write(data)
                try:
                    await writer.drain()
                except OSError:
                    return

    def _filter_to_client(self, msgs: MessageReader, data: bytes) -> bytes:
        # The daemon's stream is well-formed; re-frame it to see (and maybe drop) calibrations.
        out = bytearray()
        for pkt in msgs.feed(data):
            if self.udp_relay is not None and len(pkt) >= 3 and pkt[2] == int(protocol.PacketType.WELCOME):
                w = protocol.decode(pkt)
                pkt = protocol.encode(dataclasses.replace(w, udp_port=self.udp_relay.send_port))
            if len(pkt) >= 3 and pkt[2] == int(protocol.PacketType.CALIBRATION):
                if self.drop_calibrations:
                    self.calibrations_dropped += 1
                    continue
                self.calibrations_passed += 1
            out += frame_message(pkt)
        return bytes(out)

    def _rewrite(self, msgs: MessageReader, data: bytes, host: str) -> bytes:
        # Re-frame the client's messages so a SUBSCRIBE can be swapped; anything
        # the de-framer rejects is passed on untouched for the daemon to judge.
        try:
            packets = msgs.feed(data)
        except protocol.ProtocolError:
            return data
        out = bytearray()
        for pkt in packets:
            try:
                m = protocol.decode(pkt)
            except protocol.ProtocolError:
                m = None
            if isinstance(m, Subscribe) and self.udp_relay is not None:
                self.subscribes += 1
                self.udp_relay.target = (host, m.udp_port)
                pkt = protocol.encode(Subscribe(self.udp_relay.port, m.ext))
            out += frame_message(pkt)
        return bytes(out)
