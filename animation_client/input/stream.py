"""Play a stream file or a pipe: a reader thread prefetches records, the loop releases them on time.

The thread does all the blocking reads (a pipe that stalls never stalls a
display frame). The loop calls :meth:`StreamSource.poll` with its clock; a
record is released when the clock has advanced as far past the previous
record's release as its timestamp is past the previous record's, so playback
follows the recorded pacing whatever clock the loop runs (wall time, or the
stepped clock of a deterministic headless run).

Record times come from a file, so playback never waits on them unchecked: a
gap longer than :data:`MAX_GAP_S` (a pause in the recording, or a corrupt
time) is shortened to it, and a time that goes backwards releases the record
at once; both are reported once as a warning.
"""

from __future__ import annotations

import enum
import queue
import sys
import threading
from pathlib import Path

import protocol
from animation_client.input.events import End, Fatal, Packet, State, Warning
from animation_client.input.source import InputEvent, QuietSource


class _Eof(enum.Enum):
    # An enum member rather than a bare object(): ``item is _EOF`` then narrows the type.
    EOF = enum.auto()


_EOF = _Eof.EOF
MAX_GAP_S = 5.0  # the longest wait between two records, in recorded seconds
MAX_PREFETCH_BYTES = 8 << 20  # records (up to 64 KiB each) read ahead of playback

# What the reader thread hands to playback: a record, a problem it met, or the end.
_Queued = protocol.StreamRecord | Warning | Fatal | _Eof


class StreamOpenError(Exception):
    """The stream cannot be played: a one-line message for the user."""


def check_stream_file(path: str) -> None:
    """Fail fast, before any window opens, on a missing file or one that is not a stream."""
    p = Path(path)
    if not p.exists():
        raise StreamOpenError(f"stream file {p} does not exist")
    if p.is_dir():
        raise StreamOpenError(f"stream file {p} is a directory")
    try:
        with open(p, "rb") as f:
            head = f.read(12)
    except OSError as e:
        raise StreamOpenError(f"cannot read stream file {p}: {e.strerror}") from None
    if len(head) < 12 or head[:8] != protocol.stream.STREAM_MAGIC:
        raise StreamOpenError(
            f"{p} is not a facecast stream file (it does not start with "
            f"FCSTREAM); record one with scripts/synthetic_stream.py --out"
        )


class StreamSource(QuietSource):
    """Records of a stream file (``"-"`` = stdin) released by their timestamps.

    Parameters
    ----------
    path : str
        File path, or ``"-"`` for standard input.
    speed : float
        Playback speed factor (2 = twice as fast).
    prefetch : int
        Records the reader may hold ahead of playback.
    block : bool
        Wait for the reader rather than release late (deterministic stepped-clock runs).
    """

    live = False  # recorded capture times: latency from capture means nothing

    def __init__(
        self, path: str, speed: float = 1.0, prefetch: int = 4096, block: bool = False, fileobj=None
    ):
        self._fileobj = fileobj  # an open binary stream to read instead of ``path``
        self.block = block
        self.path = path
        self.speed = speed
        self._q: queue.Queue[_Queued] = queue.Queue(maxsize=prefetch)
        # Bytes of records read ahead = read - released; each counter has one writer thread.
        self._bytes_read = self._bytes_released = 0
        self._head: _Queued | None = None
        # (time of the previous record released, clock time it was due)
        self._t0: tuple[int, float] | None = None
        self._gap_warned = False
        self.finished = False
        self.records = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="stream-reader", daemon=True)
        self._thread.start()

    def _put(self, item: _Queued) -> bool:
        size = len(getattr(item, "data", b""))
        while self._bytes_read - self._bytes_released + size > MAX_PREFETCH_BYTES and not self._stop.is_set():
            self._stop.wait(0.01)  # a file of large records must not fill the memory
        self._bytes_read += size
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _read(self) -> None:
        name = "standard input" if self.path == "-" else self.path
        try:
            # Raw, unbuffered stdin: a reader blocked in it holds no lock that
            # interpreter shutdown (after SIGTERM) would need.
            f = (
                self._fileobj
                if self._fileobj is not None
                else open(sys.stdin.fileno(), "rb", buffering=0, closefd=False)
                if self.path == "-"
                else open(self.path, "rb")
            )
        except OSError as e:
            self._put(Fatal(f"cannot open stream {name}: {e.strerror}"))
            return
        try:
            for rec in protocol.iter_records(f):
                if not self._put(rec):
                    return
            self._put(_EOF)
        except protocol.StreamTruncated as e:
            self._put(Warning(f"stream {name}: {e}"))
            self._put(_EOF)
        except protocol.ProtocolError as e:
            self._put(Fatal(f"{name} is not a playable facecast stream: {e}"))
        except OSError as e:
            self._put(Fatal(f"error reading stream {name}: {e}"))
        finally:
            f.close()

    def poll(self, now: float) -> list[InputEvent]:
        """Events due at clock time ``now`` (seconds)."""
        out: list[InputEvent] = []
        while not self.finished:
            if self._head is None:
                try:
                    self._head = self._q.get(timeout=30) if self.block else self._q.get_nowait()
                except queue.Empty:
                    break
            item = self._head
            if item is _EOF:
                self.finished = True
                out.append(End("end of stream"))
                break
            if isinstance(item, (Warning, Fatal)):
                self._head = None
                out.append(item)
                if isinstance(item, Fatal):
                    self.finished = True
                continue
            if self._t0 is None:
                self._t0 = (item.t_us, now)
                name = "standard input" if self.path == "-" else self.path
                out.append(State(f"playing {name}" + (f" at {self.speed:g}x" if self.speed != 1 else "")))
            t0_rec, t0_clock = self._t0
            gap = (item.t_us - t0_rec) / 1e6
            if not 0 <= gap <= MAX_GAP_S and not self._gap_warned:
                self._gap_warned = True
                name = "standard input" if self.path == "-" else self.path
                out.append(
                    Warning(
                        f"stream {name}: record {self.records} is {gap:+.3g} s from the one before "
                        f"it; played {'at once' if gap < 0 else f'{MAX_GAP_S:g} s later'} "
                        "(recorded times are never waited on beyond that)"
                    )
                )
            due = t0_clock + min(max(gap, 0.0), MAX_GAP_S) / self.speed
            if due > now + 1e-9:
                break
            self._t0 = (item.t_us, due)
            self._head = None
            self._bytes_released += len(item.data)
            self.records += 1
            out.append(Packet(item.data))
        return out

    def close(self) -> None:
        self._stop.set()
