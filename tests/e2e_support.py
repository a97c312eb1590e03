"""Test support for the end-to-end suite: process helpers and malformed input.

The impairment relays (``Impairment``, ``UdpImpairmentRelay``, ``TcpRelay``) live in
:mod:`facecast_devtools.impairment`, shared with the benchmarks; they are re-exported here.
"""

from __future__ import annotations

import asyncio
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import protocol
from facecast_devtools.impairment import Impairment, RelayStats, TcpRelay, UdpImpairmentRelay  # noqa: F401

ROOT = Path(__file__).resolve().parent.parent
LOOPBACK = "127.0.0.1"


# --- processes -------------------------------------------------------------------------------


def python_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def spawn(args: list[str], log: Path, **kw) -> subprocess.Popen:
    """Start ``python -m ...`` args with the worktree importable; stdout+stderr go to ``log``."""
    f = open(log, "ab")
    return subprocess.Popen(
        [sys.executable, *args],
        stdout=f,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        env=python_env(),
        cwd=str(ROOT),
        **kw,
    )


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
        if kind <= 2:  # flip 1 to 3 bits
            b = bytearray(base)
            for _ in range(rng.randint(1, 3)):
                i = rng.randrange(len(b))
                b[i] ^= 1 << rng.randrange(8)
            d = bytes(b)
        elif kind == 3:  # truncate
            d = base[: rng.randrange(len(base))]
        elif kind == 4:  # trailing garbage
            d = base + rng.randbytes(rng.randint(1, 40))
        elif kind == 5:  # random bytes, sometimes with a facecast header
            d = rng.randbytes(rng.randint(0, 120))
            if d and rng.random() < 0.5:
                d = bytes([0xFC, rng.choice((1, 1, 2, 0, 255)), rng.choice((1, 2, 0x10, 0x7F))]) + d
        elif kind == 6:  # wrong version or type in an otherwise intact frame
            b = bytearray(base)
            if rng.random() < 0.5:
                b[1] = rng.choice((0, 2, 3, 200))
            else:
                b[2] = rng.choice((0, 3, 0x20, 0xFF))
            d = bytes(b)
        elif kind == 7:  # a session message or calibration-typed junk on the frame port
            d = hello if rng.random() < 0.5 else b"\xfc\x01\x02" + rng.randbytes(rng.randint(0, 60))
        elif kind == 8:  # overwrite a field (flags, states, a q byte with -128)
            b = bytearray(base)
            i = rng.choice((3, 10, 11, 12 + rng.randrange(20)))
            b[i] = rng.choice((0x80, 0xFF, 0x0F, 0xF0))
            d = bytes(b)
        else:  # large datagram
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
        if kind == 0:  # flip bits in a real message
            b = bytearray(base)
            for _ in range(rng.randint(1, 6)):
                i = rng.randrange(len(b))
                b[i] ^= 1 << rng.randrange(8)
            d = bytes(b)
        elif kind == 1:  # a real message cut short
            d = base[: rng.randrange(1, len(base))]
        elif kind == 2:  # a session or calibration header over a junk body
            d = bytes([0xFC, 1, rng.choice((0x02, 0x11, 0x18, 0x19, 0x1A))]) + rng.randbytes(
                rng.randint(0, 80)
            )
        elif kind == 3:  # unknown type or version
            d = bytes([0xFC, rng.choice((1, 9)), rng.choice((0x03, 0x40, 0xEE))]) + base[3:]
        else:  # not facecast at all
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
        if kind == 0:  # unframed random bytes
            yield rng.randbytes(rng.randint(1, 64))
        elif kind == 1:  # a framed random body
            yield frame_message(rng.randbytes(rng.randint(1, 200)))
        elif kind == 2:  # a mutated HELLO
            b = bytearray(hello)
            for _ in range(rng.randint(1, 4)):
                i = rng.randrange(len(b))
                b[i] ^= 1 << rng.randrange(8)
            yield frame_message(bytes(b))
        elif kind == 3:  # a HELLO offering only versions this daemon lacks
            yield frame_message(protocol.encode(Hello(versions=(rng.randint(2, 200),), nonce=bytes(16))))
        elif kind == 4:  # zero or oversized length prefix
            yield rng.choice(
                (b"\0\0\0\0", (MAX_MESSAGE_SIZE + 1).to_bytes(4, "big"), b"\xff\xff\xff\xff")
            ) + rng.randbytes(8)
        elif kind == 5:  # a message cut short, then end of stream
            m = frame_message(hello)
            yield m[: rng.randrange(1, len(m))]
        elif kind == 6:  # a valid message out of order (no HELLO first)
            yield frame_message(protocol.encode(rng.choice((Subscribe(9), StatusRequest()))))
        elif kind == 7:  # nothing at all
            yield b""
        else:  # HELLO with trailing junk inside the frame
            yield frame_message(hello + rng.randbytes(rng.randint(1, 30)))


async def fuzz_tcp(
    addr: tuple[str, int], payloads, concurrency: int = 16, timeout: float = 10.0
) -> dict[str, int]:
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
        except TimeoutError:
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


async def fuzz_udp(
    addr: tuple[str, int], datagrams, per_burst: int = 50, burst_interval: float = 0.01
) -> int:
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
