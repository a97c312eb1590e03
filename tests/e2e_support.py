"""Test support for the end-to-end suite: an impairment relay and process helpers.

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
import os
import random
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import protocol
from protocol.session import MessageReader, Subscribe, frame_message

ROOT = Path(__file__).resolve().parent.parent
LOOPBACK = "127.0.0.1"


@dataclass
class Impairment:
    """What the relay does to each datagram (probabilities in [0, 1], times in seconds)."""

    loss: float = 0.20
    duplicate: float = 0.10
    reorder: float = 0.10          # chance a datagram is held back an extra reorder_delay
    reorder_delay: float = 0.060
    jitter: float = 0.050          # uniform extra delay in [0, jitter]
    base_delay: float = 0.0
    seed: int = 0


@dataclass
class RelayStats:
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
        self.enabled = True   # False: forward everything untouched (for a clean phase)

    async def start(self) -> "UdpImpairmentRelay":
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(
            lambda: self, local_addr=(LOOPBACK, 0))
        self.port = self.transport.get_extra_info("sockname")[1]
        # A separate unconnected socket to send from, so forwarded datagrams come from
        # a loopback address like the daemon's own.
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.out.bind((LOOPBACK, 0))
        self.out.setblocking(False)
        self.send_port = self.out.getsockname()[1]   # where forwarded frames come from
        return self

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
        if self.out is not None:
            self.out.close()
            self.out = None

    def datagram_received(self, data: bytes, addr) -> None:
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
        self.drop_calibrations = False   # swallow calibration pushes to the client
        self.calibrations_dropped = 0
        self.calibrations_passed = 0
        self.connections = 0
        self.subscribes = 0
        self._writers: set[asyncio.StreamWriter] = set()
        self._client_writers: set[asyncio.StreamWriter] = set()

    async def start(self) -> "TcpRelay":
        self.server = await asyncio.start_server(self._handle, LOOPBACK, 0)
        self.port = self.server.sockets[0].getsockname()[1]
        return self

    async def close(self) -> None:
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

    async def _pump(self, reader, writer, rewrite_from: str | None = None,
                    to_client: bool = False) -> None:
        msgs = MessageReader() if (rewrite_from and self.udp_relay) or to_client else None
        while True:
            try:
                data = await reader.read(65536)
            except OSError:
                return
            if not data:
                return
            if to_client:
                data = self._filter_to_client(msgs, data)
            elif msgs is not None:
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
            if self.udp_relay is not None and len(pkt) >= 3 and \
                    pkt[2] == int(protocol.PacketType.WELCOME):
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
            if isinstance(m, Subscribe):
                self.subscribes += 1
                self.udp_relay.target = (host, m.udp_port)
                pkt = protocol.encode(Subscribe(self.udp_relay.port))
            out += frame_message(pkt)
        return bytes(out)


# --- processes -------------------------------------------------------------------------------

def python_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def spawn(args: list[str], log: Path, **kw) -> subprocess.Popen:
    """Start ``python -m ...`` args with the worktree importable; stdout+stderr go to ``log``."""
    f = open(log, "ab")
    return subprocess.Popen([sys.executable, *args], stdout=f, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, env=python_env(), cwd=str(ROOT), **kw)


def stop(proc: subprocess.Popen, timeout: float = 5.0) -> int | None:
    """SIGINT, then SIGKILL if it does not exit; returns the exit status."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout)
    return proc.returncode


def free_port() -> int:
    """A currently free loopback TCP port (for a process that must be told one up front)."""
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def wait_for(pred, timeout: float, interval: float = 0.05, what: str = "condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def wait_for_port(port: int, timeout: float = 20.0) -> None:
    def ok():
        try:
            with socket.create_connection((LOOPBACK, port), 0.2):
                return True
        except OSError:
            return False
    wait_for(ok, timeout, 0.1, f"a listener on port {port}")


# --- hostile input -----------------------------------------------------------------------------

def malformed_datagrams(rng: random.Random, valid: list[bytes], n: int, *, signed: bool):
    """``n`` datagrams a receiver holding ``valid`` frames must reject, mostly mutations of them.

    With ``signed`` (the stream carries auth tags) a mutation that still decodes
    is kept too: its tag cannot verify. Without, only inputs the decoder itself
    rejects, or packets that are not frames, are kept, since a bit flip in a
    parameter byte of an unsigned frame makes another valid frame.
    """
    from protocol.session import Hello
    hello = protocol.encode(Hello())
    made = 0
    while made < n:
        base = rng.choice(valid)
        kind = rng.randrange(10)
        if kind <= 2:      # flip 1 to 3 bits
            b = bytearray(base)
            for _ in range(rng.randint(1, 3)):
                i = rng.randrange(len(b))
                b[i] ^= 1 << rng.randrange(8)
            d = bytes(b)
        elif kind == 3:    # truncate
            d = base[:rng.randrange(len(base))]
        elif kind == 4:    # trailing garbage
            d = base + rng.randbytes(rng.randint(1, 40))
        elif kind == 5:    # random bytes, sometimes with a facecast header
            d = rng.randbytes(rng.randint(0, 120))
            if d and rng.random() < 0.5:
                d = bytes([0xFC, rng.choice((1, 1, 2, 0, 255)), rng.choice((1, 2, 0x10, 0x7F))]) + d
        elif kind == 6:    # wrong version or type in an otherwise intact frame
            b = bytearray(base)
            if rng.random() < 0.5:
                b[1] = rng.choice((0, 2, 3, 200))
            else:
                b[2] = rng.choice((0, 3, 0x20, 0xFF))
            d = bytes(b)
        elif kind == 7:    # a session message or calibration-typed junk on the frame port
            d = hello if rng.random() < 0.5 else b"\xfc\x01\x02" + rng.randbytes(rng.randint(0, 60))
        elif kind == 8:    # overwrite a field (flags, states, a q byte with -128)
            b = bytearray(base)
            i = rng.choice((3, 10, 11, 12 + rng.randrange(20)))
            b[i] = rng.choice((0x80, 0xFF, 0x0F, 0xF0))
            d = bytes(b)
        else:              # large datagram
            d = base + rng.randbytes(rng.randint(200, 1400))
        if d == base:
            continue
        try:
            p = protocol.decode(d)
        except protocol.ProtocolError:
            pass
        else:
            if isinstance(p, protocol.FramePacket) and not signed:
                continue
        made += 1
        yield d


def malformed_messages(rng: random.Random, valid: list[bytes], n: int):
    """``n`` packets a client must reject if its daemon sent them: each fails to decode.

    Mutations of the daemon's real messages (calibration, status), session
    headers with junk bodies, unknown types and bad magic; all properly sized so
    they can be length-prefixed into the stream without breaking its framing.
    """
    made = 0
    while made < n:
        base = rng.choice(valid)
        kind = rng.randrange(5)
        if kind == 0:      # flip bits in a real message
            b = bytearray(base)
            for _ in range(rng.randint(1, 6)):
                i = rng.randrange(len(b))
                b[i] ^= 1 << rng.randrange(8)
            d = bytes(b)
        elif kind == 1:    # a real message cut short
            d = base[:rng.randrange(1, len(base))]
        elif kind == 2:    # a session or calibration header over a junk body
            d = bytes([0xFC, 1, rng.choice((0x02, 0x11, 0x18, 0x19, 0x1A))]) + \
                rng.randbytes(rng.randint(0, 80))
        elif kind == 3:    # unknown type or version
            d = bytes([0xFC, rng.choice((1, 9)), rng.choice((0x03, 0x40, 0xEE))]) + base[3:]
        else:              # not facecast at all
            d = rng.randbytes(rng.randint(1, 80))
        if not d or d == base:
            continue
        try:
            protocol.decode(d)
        except protocol.ProtocolError:
            made += 1
            yield d


def malformed_tcp_payloads(rng: random.Random, n: int):
    """``n`` byte strings, each what one hostile TCP connection sends before closing its side."""
    from protocol.session import MAX_MESSAGE_SIZE, Hello, StatusRequest, Subscribe, frame_message
    hello = protocol.encode(Hello(nonce=bytes(16)))
    for _ in range(n):
        kind = rng.randrange(9)
        if kind == 0:      # unframed random bytes
            yield rng.randbytes(rng.randint(1, 64))
        elif kind == 1:    # a framed random body
            yield frame_message(rng.randbytes(rng.randint(1, 200)))
        elif kind == 2:    # a mutated HELLO
            b = bytearray(hello)
            for _ in range(rng.randint(1, 4)):
                i = rng.randrange(len(b))
                b[i] ^= 1 << rng.randrange(8)
            yield frame_message(bytes(b))
        elif kind == 3:    # a HELLO offering only versions this daemon lacks
            yield frame_message(protocol.encode(Hello(versions=(rng.randint(2, 200),),
                                                      nonce=bytes(16))))
        elif kind == 4:    # zero or oversized length prefix
            yield rng.choice((b"\0\0\0\0", (MAX_MESSAGE_SIZE + 1).to_bytes(4, "big"),
                              b"\xff\xff\xff\xff")) + rng.randbytes(8)
        elif kind == 5:    # a message cut short, then end of stream
            m = frame_message(hello)
            yield m[:rng.randrange(1, len(m))]
        elif kind == 6:    # a valid message out of order (no HELLO first)
            yield frame_message(protocol.encode(rng.choice((Subscribe(9), StatusRequest()))))
        elif kind == 7:    # nothing at all
            yield b""
        else:              # HELLO with trailing junk inside the frame
            yield frame_message(hello + rng.randbytes(rng.randint(1, 30)))


async def fuzz_tcp(addr: tuple[str, int], payloads, concurrency: int = 16,
                   timeout: float = 10.0) -> dict[str, int]:
    """Send each payload on its own connection, half-close, wait for the peer to close.

    Returns how the connections ended: ``closed`` (peer closed after reading),
    ``reset`` (peer aborted), ``refused`` (could not connect), ``timeout``.
    """
    out = {"closed": 0, "reset": 0, "refused": 0, "timeout": 0}
    it = iter(payloads)

    async def one(data: bytes) -> str:
        try:
            reader, writer = await asyncio.open_connection(*addr)
        except OSError:
            return "refused"
        try:
            if data:
                writer.write(data)
            writer.write_eof()
            await writer.drain()
            async def drain_reader():
                while await reader.read(65536):
                    pass
            await asyncio.wait_for(drain_reader(), timeout)
            return "closed"
        except asyncio.TimeoutError:
            return "timeout"
        except OSError:
            return "reset"
        finally:
            writer.transport.abort()

    async def worker():
        for data in it:
            out[await one(data)] += 1

    await asyncio.gather(*(worker() for _ in range(concurrency)))
    return out


async def fuzz_udp(addr: tuple[str, int], datagrams, per_burst: int = 50,
                   burst_interval: float = 0.01) -> int:
    """Send datagrams in paced bursts (loopback buffers overrun otherwise); returns how many."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    n = 0
    try:
        burst = 0
        for d in datagrams:
            try:
                sock.sendto(d, addr)
            except OSError:
                pass  # e.g. EMSGSIZE never happens at these sizes; a refused port does not stop us
            n += 1
            burst += 1
            if burst >= per_burst:
                burst = 0
                await asyncio.sleep(burst_interval)
    finally:
        sock.close()
    return n


def udp_kernel_drops(port: int) -> int | None:
    """Datagrams the kernel dropped for the loopback UDP socket bound to ``port`` (a full
    receive buffer), from /proc/net/udp; None where that file is not available."""
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return None
    for line in lines:
        f = line.split()
        if f[1].endswith(f":{port:04X}"):
            return int(f[-1])
    return None
