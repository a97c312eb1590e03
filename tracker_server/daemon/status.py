"""The daemon's status: the close counters and the STATUS message every client can ask for.

:class:`DaemonStatus` counts every closed or refused connection by reason (the
``rejected`` field) and assembles the STATUS fields from the parts of the
daemon: the source loop (source, tracking, frame counts, time per frame), the
fan-out (clients, UDP, send latency and jitter) and the recorder. Requests
are cheap for clients to send, so the framed answer is cached for
``STATUS_CACHE_S``; a change clients must see at once (the source's state)
invalidates it. The tracker thread only appends to the windows read here
(``deque.copy`` is atomic under the GIL), so nothing locks.
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable, Collection, Sequence
from typing import Any

import numpy as np

import protocol
from tracker_server import __version__
from tracker_server.daemon.fan_out import FanOut
from tracker_server.daemon.recording import Recorder
from tracker_server.daemon.source_loop import SourceLoop

STATUS_CACHE_S = 0.25  # STATUS answers computed at most this often (requests are cheap)


def percentiles_ms(values: Collection[float], qs: Sequence[int] = (50, 99)) -> dict[str, float]:
    """``{"p50": ms, "p99": ms}`` of nanosecond ``values`` (0.0 when there are none)."""
    if not values:
        return {f"p{q}": 0.0 for q in qs}
    a = np.fromiter(values, dtype=np.float64, count=len(values))
    return {f"p{q}": round(float(np.percentile(a, q)) / 1e6, 4) for q in qs}


def _eyes_field(src: SourceLoop, cal) -> str:
    """STATUS ``eyes``: "measured" once a calibration found them, else why they are not."""
    pipe = getattr(src, "pipeline", None)
    if cal is None or pipe is None:
        return "not calibrated yet"
    reason = getattr(pipe, "eyes_reason", "")
    return "measured" if not reason else f"not measured: {reason}"


def _web_fields(out: FanOut) -> dict[str, Any]:
    """The WebSocket viewers' figures: how many, frames dropped for ones behind, send latency."""
    lat = out.web_latency.copy()
    jitter: list[float] = []
    if lat:
        med = float(np.median(lat))
        jitter = [abs(v - med) for v in lat]
    return {
        "viewers": out.web_count,
        "frames_dropped_behind": out.web_frames_dropped,
        "send_latency_ms": percentiles_ms(lat),
        "send_jitter_ms": percentiles_ms(jitter),
    }


class DaemonStatus:
    """Counters and STATUS fields of one daemon run.

    Parameters
    ----------
    source : SourceLoop
    fan_out : FanOut
    recorder : Recorder
        The parts whose figures the status reports.
    session_id : bytes
        The run's session id.
    auth : bool
        True when clients must prove the pre-shared key.
    """

    def __init__(
        self, source: SourceLoop, fan_out: FanOut, recorder: Recorder, *, session_id: bytes, auth: bool
    ):
        self._source, self._fan_out, self._recorder = source, fan_out, recorder
        self._session_id = session_id
        self._auth = auth
        self.counters: collections.Counter[str] = collections.Counter()
        self._started_mono = time.monotonic()
        self._cache: tuple[float, bytes] | None = None

    def count(self, reason: str) -> None:
        """One more connection closed or refused for ``reason``."""
        self.counters[reason] += 1

    def invalidate(self) -> None:
        """The next :meth:`message` is computed afresh."""
        self._cache = None

    def message(self, fields: Callable[[], dict[str, Any]]) -> bytes:
        """The framed STATUS message of ``fields()``, called at most every STATUS_CACHE_S."""
        now = time.monotonic()
        cached = self._cache
        if cached is None or now - cached[0] >= STATUS_CACHE_S:
            cached = self._cache = (now, protocol.frame_message(protocol.encode(protocol.Status(fields()))))
        return cached[1]

    def fields(self, state: str) -> dict[str, Any]:
        """The STATUS fields now; ``state`` is the daemon's ("running", "shutting down", ...)."""
        src, out = self._source, self._fan_out
        capture, cal = src.capture, src.calibration
        now = time.monotonic()
        lat = out.latency.copy()  # deque.copy is atomic under the GIL; the tracker appends
        jitter: list[float] = []
        if lat:
            med = float(np.median(lat))
            jitter = [abs(v - med) for v in lat]
        udp = out.udp
        return {
            "state": state,
            "source": capture.description,
            "source_detail": capture.detail if state != "running" else "",
            "tracking": src.tracking,
            "tracking_reason": src.tracking_reason,
            "pose_quality": src.pose_quality,
            "pose_unsure": src.pose_unsure,
            "calibrated": cal is not None,
            "epoch": cal.epoch if cal is not None else -1,
            "recalibration": src.recalibration_fields(now),
            "eyes": _eyes_field(src, cal),
            "fps": round(src.fps, 2),
            # the tracker's rate below 80 % of the source's over the last 2 s (LagWatch)
            "behind": src.lag.behind,
            "source_fps": round(src.lag.rates[0], 2),
            "frames": {
                "captured": capture.captured,
                "dropped": capture.dropped,
                "processed": src.processed,
                "sent": out.sender.sent,
                "tracker_errors": src.pipeline_errors,
                "source_failures": capture.failures,
                "late": src.late_frames,
                # camera frames whose bytes were damaged: skipped by the source, or
                # refused by the decoder (restart markers that lie, a corrupt scan)
                "damaged": getattr(capture, "damaged", 0) + getattr(src.pipeline, "damaged", 0),
            },
            "clients": {
                "connected": len(out.connections),
                "established": out.established_count,
                "subscribed": out.subscribed_count,
                "max": out.limits.max_clients,
            },
            "rejected": dict(self.counters),
            "udp_inbound_dropped": udp.inbound if udp else 0,
            "udp_send_errors": udp.send_errors if udp else 0,
            "send_delay_ms": src.send_delay_ns / 1e6,
            "send_latency_ms": percentiles_ms(lat),
            "send_jitter_ms": percentiles_ms(jitter),
            "fanout_first_ms": percentiles_ms(out.first_latency.copy()),
            **({"web": _web_fields(out)} if out.web_latency or out.web_count else {}),
            "process_ms": percentiles_ms(src.process_ns.copy()),
            "cpu_seconds": round(time.process_time(), 4),
            "uptime_s": round(now - self._started_mono, 3),
            "session_id": self._session_id.hex(),
            "auth": self._auth,
            **self._recorder.status(),
            "outputs": out.outputs.status() if out.outputs is not None else {},
            **({"room": out.room.status()} if out.room is not None else {}),
            "version": __version__,
        }
