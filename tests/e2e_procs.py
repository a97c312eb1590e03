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

from facecast_devtools import processes
from facecast_devtools.processes import Proc, read_dump  # noqa: F401  (read_dump: for the tests)
from protocol.connection import CalibrationReceived, ClientSession, Failed, StatusReceived


def start_daemon(
    tmp_path: Path, *args: str, name: str = "daemon", source: str = "synthetic:demo", port: int = 0
) -> tuple[Proc, int]:
    return processes.start_daemon(
        ["--source", source, *args], tmp_path / f"{name}.log", timeout=90, listen=f"127.0.0.1:{port}"
    )


def start_client(tmp_path: Path, port: int, *args: str, name: str = "client") -> tuple[Proc, Path]:
    dump = tmp_path / f"{name}.jsonl"
    p = Proc(
        name,
        [
            sys.executable,
            "-m",
            "animation_client",
            "--connect",
            f"127.0.0.1:{port}",
            "--no-window",
            "--dump-jsonl",
            str(dump),
            *args,
        ],
        tmp_path / f"{name}.log",
    )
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
            raise AssertionError(f"{path.name}: {len(rows)} frames after {timeout} s, wanted {n}\n{logs}")
        await asyncio.sleep(0.1)


class Session:
    """A well-behaved session with the daemon (status and re-calibration requests), run by
    ``protocol.connection.ClientSession``."""

    def __init__(self, reader, writer, session: ClientSession):
        self.reader, self.writer, self.session = reader, writer, session
        self.statuses: list[dict] = []
        self.messages: list = []  # calibrations the daemon pushed

    @classmethod
    async def open(cls, port: int, psk: bytes | None = None) -> Session:
        r, w = await asyncio.open_connection("127.0.0.1", port)
        s = cls(r, w, ClientSession(os.urandom(16), psk=psk, peer="e2e-test"))
        s.session.start()
        s.flush()
        await s._until(lambda: s.session.established, 10.0)
        return s

    def flush(self) -> None:
        self.writer.write(self.session.data_to_send())

    async def _until(self, done, timeout: float) -> None:
        async def run():
            while not done():
                data = await self.reader.read(65536)
                if not data:
                    raise ConnectionError("daemon closed the session")
                for ev in self.session.receive_data(data):
                    if isinstance(ev, Failed):
                        raise ConnectionError(f"session failed: {ev.message}")
                    if isinstance(ev, StatusReceived):
                        self.statuses.append(ev.fields)
                    elif isinstance(ev, CalibrationReceived):
                        self.messages.append(ev.packet())
                self.flush()

        await asyncio.wait_for(run(), timeout)

    async def status(self) -> dict:
        self.statuses.clear()
        self.session.request_status()
        self.flush()
        await self._until(lambda: bool(self.statuses), 10.0)
        return self.statuses[0]

    def recalibrate(self) -> None:
        self.session.recalibrate()
        self.flush()

    async def close(self) -> None:
        try:
            self.session.close("test done")
            self.flush()
            await self.writer.drain()
        except ConnectionError:
            pass
        self.writer.close()
