"""Child processes for the demo and the benchmark: the daemon and the client, with logs.

Each child's stdout and stderr go to a log file; stopping sends SIGINT (both
programs shut down cleanly on it) and kills only if that does not work.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


class StartError(Exception):
    """A child did not start; the message says why (its last log line)."""


class Proc:
    """A child process whose stderr goes to a log file; stopped with SIGINT, then SIGKILL."""

    def __init__(self, name: str, cmd: list[str], log_path: Path):
        self.name, self.cmd, self.log_path = name, cmd, log_path
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(log_path, "wb")
        env = dict(
            os.environ,
            PYTHONUNBUFFERED="1",
            PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        )
        self.p = subprocess.Popen(
            cmd,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            cwd=str(ROOT),
            start_new_session=True,
        )  # Ctrl-C reaches us; we stop it

    def alive(self) -> bool:
        return self.p.poll() is None

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def last_line(self) -> str:
        lines = [ln for ln in self.log_text().splitlines() if ln.strip()]
        return lines[-1] if lines else "(no output)"

    def kill(self) -> int:
        """SIGKILL: the process gets no chance to say goodbye (a crash or a pulled plug)."""
        if self.alive():
            self.p.kill()
        self.p.wait(10)
        return self.p.returncode

    def stop(self, timeout: float = 5.0) -> int | None:
        if self.alive():
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(timeout)
        self._log.close()
        return self.p.returncode


def start_daemon(
    args: list[str], log_path: Path, timeout: float = 60.0, listen: str = "127.0.0.1:0"
) -> tuple[Proc, int]:
    """``python -m tracker_server serve ARGS --listen LISTEN``; returns it and its TCP port."""
    d = Proc("daemon", [sys.executable, "-m", "tracker_server", "serve", *args, "--listen", listen], log_path)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for line in d.log_text().splitlines():
            if "tracker-server: listening on" in line:
                return d, int(line.rsplit(":", 1)[1])
        if not d.alive():
            d.stop()
            raise StartError(f"the daemon did not start: {d.last_line()}")
        time.sleep(0.05)
    d.stop()
    raise StartError(f"the daemon reported no listening port within {timeout:g} s; see {log_path}")


def wait_listening(p: subprocess.Popen, timeout: float) -> int | None:
    """The TCP port a ``serve`` child prints ("listening on HOST:PORT") on its text stderr,
    or None if it ends or the time runs out first. The rest of stderr is then drained in
    a thread, so a chatty child never blocks on a full pipe."""
    import re
    import threading

    err = p.stderr
    if err is None:
        raise ValueError("wait_listening needs the child's stderr as a text pipe")
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = err.readline()
        if not line:
            return None
        m = re.search(r"listening on [\d.]+:(\d+)", line)
        if m:
            threading.Thread(target=lambda: [None for _ in err], daemon=True).start()
            return int(m.group(1))
    return None


def read_dump(path: Path) -> list[dict]:
    """The rows of a client's ``--dump-jsonl`` so far (a line being written is left out)."""
    import json

    rows = []
    try:
        with open(path) as f:
            for line in f:
                try:
                    rows.append(json.loads(line))
                except ValueError:
                    break  # the last line may be cut short by a stop, or still being written
    except OSError:
        pass
    return rows
