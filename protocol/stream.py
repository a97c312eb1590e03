"""Stream files: a recorded session, written and read sequentially (pipes work).

Layout::

    header  8 bytes  b"FCSTREAM"
            2 bytes  stream format version (big-endian, 1)
            2 bytes  reserved, 0
    record  8 bytes  time the packet was sent, microseconds (big-endian)
            4 bytes  packet length n, 1..65536 (big-endian)
            n bytes  the packet exactly as sent (calibration, frame, ...)

A file that ends inside a record is reported with :class:`StreamTruncated`
after every complete record before it has been yielded.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from typing import BinaryIO

from .errors import BadMagic, FieldOutOfRange, StreamTruncated, Truncated, UnsupportedVersion

STREAM_MAGIC = b"FCSTREAM"
STREAM_VERSION = 1
STREAM_HEADER = struct.Struct(">8sHH")
RECORD = struct.Struct(">QI")
MAX_RECORD = 65536
# Record times are microseconds on the sender's clock (Unix time): 2**53 us is the year
# 2255, and exact as a float. A corrupt time beyond it is refused where it is read.
MAX_TIME_US = 1 << 53


@dataclass(frozen=True, slots=True)
class StreamRecord:
    """One record of a stream file: ``data`` (one packet's bytes) received at ``t_us``
    microseconds on the recorder's clock (Unix time)."""

    t_us: int
    data: bytes


class StreamWriter:
    """Append packets to a binary file or pipe; flushes each record unless told not to."""

    def __init__(self, f: BinaryIO, *, flush_each: bool = True):
        self.f = f
        self.flush_each = flush_each
        self.records = 0
        f.write(STREAM_HEADER.pack(STREAM_MAGIC, STREAM_VERSION, 0))
        if flush_each:
            f.flush()

    def write(self, data: bytes, t_us: int) -> None:
        """Append one packet's bytes with its time ``t_us`` (microseconds); FieldOutOfRange
        for an empty or oversized record or a time outside [0, 2**53)."""
        if not 0 < len(data) <= MAX_RECORD:
            raise FieldOutOfRange("record length", len(data), f"[1, {MAX_RECORD}]")
        if not 0 <= t_us < MAX_TIME_US:
            raise FieldOutOfRange("record time", t_us, "[0, 2**53) microseconds")
        self.f.write(RECORD.pack(t_us, len(data)) + data)
        self.records += 1
        if self.flush_each:
            self.f.flush()

    def flush(self) -> None:
        """Flush the file (records written with ``flush_each=False`` reach it)."""
        self.f.flush()


def _read_exact(f: BinaryIO, n: int) -> bytes:
    # Pipes may return short reads; keep reading until n bytes or end of file.
    chunks, got = [], 0
    while got < n:
        b = f.read(n - got)
        if not b:
            break
        chunks.append(b)
        got += len(b)
    return b"".join(chunks)


def iter_records(f: BinaryIO) -> Iterator[StreamRecord]:
    """The records of the stream file ``f``, in order, read as they are needed.

    Raises ProtocolError for a wrong header or a corrupt record, and StreamTruncated
    (after yielding every complete record) when the file ends inside one.
    """
    head = _read_exact(f, STREAM_HEADER.size)
    if len(head) < STREAM_HEADER.size:
        raise Truncated("stream header", STREAM_HEADER.size, len(head))
    magic, version, _ = STREAM_HEADER.unpack(head)
    if magic != STREAM_MAGIC:
        raise BadMagic(magic, STREAM_MAGIC)
    if version != STREAM_VERSION:
        raise UnsupportedVersion(version, (STREAM_VERSION,))
    offset, count = STREAM_HEADER.size, 0
    while True:
        rec = _read_exact(f, RECORD.size)
        if not rec:
            return
        if len(rec) < RECORD.size:
            raise StreamTruncated(offset, RECORD.size, len(rec), count)
        t_us, n = RECORD.unpack(rec)
        if not 0 < n <= MAX_RECORD:
            raise FieldOutOfRange(f"record length at byte {offset}", n, f"[1, {MAX_RECORD}]")
        if t_us >= MAX_TIME_US:
            raise FieldOutOfRange(
                f"send time of record {count} at byte {offset}", t_us, "[0, 2**53) microseconds"
            )
        data = _read_exact(f, n)
        if len(data) < n:
            raise StreamTruncated(offset, RECORD.size + n, RECORD.size + len(data), count)
        yield StreamRecord(t_us, data)
        offset += RECORD.size + n
        count += 1


def iter_stream(f: BinaryIO) -> Iterator[bytes]:
    """Yield each recorded packet's bytes in order (see :func:`iter_records` for times)."""
    for r in iter_records(f):
        yield r.data
