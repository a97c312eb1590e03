"""Process-level helpers for the end-to-end tests: daemon and client as real processes.

Both run as ``python -m ...`` children of the test on loopback with port 0;
their output goes to log files in the test's tmp_path, which the assertion
messages quote, so a failure says what the processes said.
"""

from __future__ import annotations

import asyncio
import os
import sys
import time
from pathlib import Path

import protocol
from protocol.auth import handshake_proof
from protocol.session import Auth, AuthOk, Bye, Hello, MessageReader, Recalibrate, Status, StatusRequest, Welcome, \
    frame_message

from facecast_common import processes
from facecast_common.processes import Proc, read_dump  # noqa: F401  (read_dump: for the tests)
from tests.e2e_support import ROOT


def start_daemon(tmp_path: Path, *args: str, name: str = "daemon",
                 source: str = "synthetic:demo", port: int = 0) -> tuple[Proc, int]:
    return processes.start_daemon(["--source", source, *args], tmp_path / f"{name}.log",
                                  timeout=90, listen=f"127.0.0.1:{port}")


def start_client(tmp_path: Path, port: int, *args: str, name: str = "client") -> tuple[Proc, Path]:
    dump = tmp_path / f"{name}.jsonl"
    p = Proc(name, [sys.executable, "-m", "animation_client", "--connect", f"127.0.0.1:{port}",
                    "--no-window", "--dump-jsonl", str(dump), *args], tmp_path / f"{name}.log")
    return p, dump


async def wait_rows(path: Path, n: int, timeout: float, procs=()) -> list[dict]:
    end = time.monotonic() + timeout
    while True:
        rows = read_dump(path)
        if len(rows) >= n:
            return rows
        for p in procs:
            if not p.alive():
                raise AssertionError(f"{p.name} exited ({p.p.returncode}): {p.log_text()[-2000:]}")
        if time.monotonic() > end:
            logs = "\n".join(f"--- {p.name}\n{p.log_text()[-1500:]}" for p in procs)
            raise AssertionError(f"{path.name}: {len(rows)} frames after {timeout} s, wanted {n}\n"
                                 f"{logs}")
        await asyncio.sleep(0.1)


class Session:
    """A raw, well-behaved session with the daemon (for status and re-calibration requests)."""

    def __init__(self, reader, writer):
        self.reader, self.writer = reader, writer
        self.mr = MessageReader()
        self.messages: list = []

    @classmethod
    async def open(cls, port: int, psk: bytes | None = None) -> "Session":
        r, w = await asyncio.open_connection("127.0.0.1", port)
        s = cls(r, w)
        nonce = os.urandom(16)
        s.send(Hello(nonce=nonce, peer="e2e-test"))
        welcome = await s.expect(Welcome)
        if welcome.auth:
            s.send(Auth(handshake_proof(psk or b"", "client", nonce, welcome.nonce,
                                        welcome.session_id, first_index=welcome.first_index,
                                        udp_port=welcome.udp_port)))
            await s.expect(AuthOk)
        return s

    def send(self, m) -> None:
        self.writer.write(frame_message(protocol.encode(m)))

    async def expect(self, kind, timeout: float = 10.0):
        async def get():
            while True:
                while self.messages:
                    m = self.messages.pop(0)
                    if isinstance(m, kind):
                        return m
                data = await self.reader.read(65536)
                if not data:
                    raise ConnectionError("daemon closed the session")
                self.messages += [protocol.decode(b) for b in self.mr.feed(data)]
        return await asyncio.wait_for(get(), timeout)

    async def status(self) -> dict:
        self.messages = [m for m in self.messages if not isinstance(m, Status)]
        self.send(StatusRequest())
        return (await self.expect(Status)).fields

    def recalibrate(self) -> None:
        self.send(Recalibrate())

    async def close(self) -> None:
        try:
            self.send(Bye("test done"))
            await self.writer.drain()
        except ConnectionError:
            pass
        self.writer.close()
