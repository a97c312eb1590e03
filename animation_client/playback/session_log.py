"""Read a recorded facecast session into per-frame rows, whatever form it was kept in.

Three forms are understood:

* a stream file (``FCSTREAM`` header; ``tracker-server serve --record``,
  ``scripts/synthetic_stream.py``): packets as sent, with send times;
* the tracker's offline JSONL (``tracker-server track --jsonl``): one object
  per input frame with ``frame``, ``status``, ``markers``, ``predicted``, ``params``;
* the client's ``--dump-jsonl``: one object per applied frame with ``t_us``
  (capture time), ``params`` and, when the client records them, apply/draw
  times and loss counters.

The result is a :class:`Session`: parallel lists, one entry per frame, so the
plotter and the benchmark need not care where the data came from.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import protocol
from protocol.frame import SEQ_MOD, TIME_MOD, unwrap

STATUSES = ("calibrated", "tracked", "searching", "dropped")


@dataclass
class Session:
    """One recorded session as parallel per-frame lists (see the module docstring)."""

    source: str
    kind: str  # "stream" | "track-jsonl" | "client-jsonl"
    t_s: list[float] = field(default_factory=list)  # seconds from the first frame
    params: list[np.ndarray] = field(default_factory=list)  # (14, 2), NaN where missing
    predicted: list[np.ndarray] = field(default_factory=list)  # (14,) bool
    status: list[str] = field(default_factory=list)
    lost_before: list[int] = field(default_factory=list)  # frames missing before this one
    latency_ms: dict[str, list[float]] = field(default_factory=dict)  # name -> per frame (NaN)
    calibrations: list[float] = field(default_factory=list)  # times a calibration arrived
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.t_s)

    def params_array(self) -> np.ndarray:
        """All frames' parameters, shape (n, 14, 2)."""
        if not self.params:
            return np.full((0, 14, 2), np.nan)
        return np.stack(self.params)


def _params_from_json(p) -> np.ndarray:
    out = np.full((14, 2), np.nan)
    if p is None:
        return out
    for i, hv in enumerate(p[:14]):
        if hv is not None:
            out[i] = hv
    return out


def _pred_from_json(p) -> np.ndarray:
    if not p:
        return np.zeros(14, bool)
    return np.array([bool(x) for x in p[:14]] + [False] * (14 - len(p[:14])))


def read_stream(path: Path) -> Session:
    """A stream file's frames; undecodable records and a cut-off end become notes."""
    s = Session(str(path), "stream")
    t0_capture = None
    last_t = None
    last_seq = None
    with open(path, "rb") as f:
        try:
            for rec in protocol.iter_records(f):
                try:
                    pkt = protocol.decode(rec.data)
                except protocol.ProtocolError as e:
                    s.notes.append(f"undecodable record: {e}")
                    continue
                if isinstance(pkt, protocol.CalibrationPacket):
                    if pkt.time_base_us is not None and last_t is None:
                        last_t = pkt.time_base_us
                    s.calibrations.append(
                        math.nan if t0_capture is None or last_t is None else (last_t - t0_capture) / 1e6
                    )
                    continue
                if not isinstance(pkt, protocol.FramePacket):
                    continue
                t = pkt.t_us if last_t is None else unwrap(pkt.t_us, last_t, TIME_MOD)
                last_t = t
                if t0_capture is None:
                    t0_capture = t
                    s.calibrations = [0.0 if math.isnan(c) else c for c in s.calibrations]
                lost = 0 if last_seq is None else (pkt.seq - last_seq - 1) % SEQ_MOD
                last_seq = pkt.seq
                s.t_s.append((t - t0_capture) / 1e6)
                s.params.append(pkt.params_array())
                s.predicted.append(np.array(pkt.predicted_flags()))
                s.status.append("tracked")
                s.lost_before.append(lost)
                # The record's time is when the packet was sent: send minus capture is the
                # tracker's own latency, when both clocks are the daemon's.
                s.latency_ms.setdefault("capture to send", []).append((rec.t_us - t) / 1e3)
        except protocol.StreamTruncated as e:
            s.notes.append(f"stream ends inside a record ({e}); plotted what came before")
    if s.status:
        s.status[0] = "calibrated"
    lat = s.latency_ms.get("capture to send")
    if lat and (not all(-1e3 < v < 60e3 for v in lat) or not any(lat)):
        # Send times on another clock, or stamped equal to capture (a synthetic
        # stream): not a latency worth drawing.
        del s.latency_ms["capture to send"]
    return s


# Latency fields a client dump may carry, as (label, key of a time in microseconds).
_CLIENT_TIMES = (
    ("capture to apply", "apply_us"),
    ("capture to draw", "draw_us"),
    ("capture to receive", "recv_us"),
)


def read_jsonl(path: Path) -> Session:
    """The tracker's ``track --jsonl`` or the client's ``--dump-jsonl``; ValueError naming
    the line when it is not such a log."""
    rows = []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line:
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise ValueError(f"{path}:{n}: not JSON ({e.msg}); is this a facecast JSONL log?") from None
    if not rows:
        raise ValueError(f"{path}: no records")
    frames = [r for r in rows if isinstance(r, dict) and ("params" in r)]
    if not frames:
        raise ValueError(f"{path}: no record has a 'params' field; expected tracker or client JSONL")
    kind = "client-jsonl" if "t_us" in frames[0] else "track-jsonl"
    s = Session(str(path), kind)
    t0 = None
    prev_index = None
    for r in frames:
        if kind == "client-jsonl":
            t = r["t_us"]
            t0 = t if t0 is None else t0
            s.t_s.append((t - t0) / 1e6)
        else:
            s.t_s.append(r.get("frame", len(s.t_s)) / float(r.get("fps", 30.0)))
        s.params.append(_params_from_json(r.get("params")))
        s.predicted.append(_pred_from_json(r.get("predicted")))
        status = r.get("status") or ("tracked" if r.get("params") is not None else "dropped")
        if r.get("calibrated") is False:
            status = "searching"
        s.status.append(status if status in STATUSES else "tracked")
        index = r.get("index", r.get("seq"))
        if "lost" in r and isinstance(r["lost"], int) and "index" not in r:
            lost = r["lost"]
        elif isinstance(index, int) and prev_index is not None:
            lost = max(0, index - prev_index - 1)
        else:
            lost = 0
        prev_index = index if isinstance(index, int) else prev_index
        s.lost_before.append(lost)
        for label, key in _CLIENT_TIMES:
            if key in r:
                s.latency_ms.setdefault(label, []).append(
                    math.nan if r[key] is None else (r[key] - r["t_us"]) / 1e3
                )
        for key, v in r.items():
            if key.startswith("latency_") and key.endswith("_ms") and isinstance(v, (int, float)):
                s.latency_ms.setdefault(key[8:-3].replace("_", " "), []).append(float(v))
        if r.get("new_calibration") or r.get("calibration"):
            s.calibrations.append(s.t_s[-1])
    # Only keep latency series that cover every frame, so they line up with t_s.
    s.latency_ms = {k: v for k, v in s.latency_ms.items() if len(v) == len(s)}
    return s


def read_session(path: str | Path) -> Session:
    """Whatever form ``path`` is in (a stream file by its header, else JSONL).

    Raises FileNotFoundError, OSError or ValueError with a one-line reason.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    with open(path, "rb") as f:
        head = f.read(8)
    if head == b"FCSTREAM":
        return read_stream(path)
    return read_jsonl(path)
