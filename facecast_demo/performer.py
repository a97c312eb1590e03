"""The synthetic performer behind a demo session: which performer frame each applied row shows.

The daemon numbers the packets it sends; the performer numbers the frames it
renders. :func:`performer_indices` lines the client's ``--dump-jsonl`` rows up
with the performer's frames by their ground truth, so a panel of the performer
can be shown beside the faces it drove. The ``worker_*`` functions render
performer frames in a worker process (a ``ProcessPoolExecutor`` initialised
with :func:`init_worker`), since drawing the performer is the slow part.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from facecast_demo.media import pick_evenly

__all__ = [
    "activity",
    "init_worker",
    "performer_indices",
    "performer_offset",
    "recorded_poses",
    "worker_frame",
    "worker_image",
    "worker_offset",
]


def _params(row: dict[str, Any]) -> np.ndarray:
    return np.array([[np.nan, np.nan] if v is None else v for v in row["params"]], float)


def performer_offset(perf: Any, rows: list[dict[str, Any]], tries: int = 6) -> int:
    """Performer frame index minus sequence number: 0 unless frames were lost before calibration.

    The daemon numbers the packets it sends; the performer numbers the frames it
    renders. They differ by the frames captured but not sent (before the first
    calibration, or dropped). Pick the offset whose ground truth best matches
    the applied parameters, sampled across the session.
    """
    picks = [rows[i] for i in pick_evenly(len(rows), 12)]
    best, best_err = 0, float("inf")
    for k in range(tries):
        errs = []
        for r in picks:
            truth = perf.truth(r["seq"] + k)[2]
            errs.append(np.nanmean(np.abs(_params(r) - truth)))
        e = float(np.nanmean(errs))
        if e < best_err - 1e-4:
            best, best_err = k, e
    return best


def performer_indices(perf: Any, rows: list[dict[str, Any]]) -> list[int]:
    """The performer frame behind each applied row.

    Consecutive rows normally differ by as many performer frames as sequence
    numbers. Where more capture time passed than that, the daemon either
    captured frames it did not send (dropped, or no parameters) or its source
    stalled; the ground truth of the two candidates decides which.
    """
    if not rows:
        return []
    idx = [rows[0]["seq"] + performer_offset(perf, rows)]
    for prev, r in zip(rows, rows[1:]):
        ds = r["seq"] - prev["seq"]
        dt = round((r["t_us"] - prev["t_us"]) * perf.fps / 1e6)
        if dt <= ds:
            idx.append(idx[-1] + ds)
            continue
        got = _params(r)
        errs = [np.nanmean(np.abs(got - perf.truth(idx[-1] + d)[2])) for d in (ds, dt)]
        idx.append(idx[-1] + (ds, dt)[int(np.argmin(errs))])
    return idx


def recorded_poses(stream: Path) -> dict[int, np.ndarray]:
    """Head pose per sequence number (extended) from the daemon's recording, as playback
    carries it (rows of :func:`animation_client.playback.timeline.pose_rows`, shifts in the
    performer's face widths from the calibration); empty without a recording."""
    import protocol
    from animation_client.playback.timeline import pose_rows
    from protocol.frame import SEQ_MOD, unwrap

    out: dict[int, np.ndarray] = {}
    if not stream.exists():
        return out
    fw, last = None, None
    with open(stream, "rb") as f:
        try:
            for rec in protocol.iter_records(f):
                try:
                    pkt = protocol.decode(rec.data)
                except protocol.ProtocolError:
                    continue
                if isinstance(pkt, protocol.CalibrationPacket):
                    fw = pkt.metrics.face_width
                elif isinstance(pkt, protocol.FramePacket) and fw:
                    last = pkt.seq if last is None else unwrap(pkt.seq, last, SEQ_MOD)
                    hp = pkt.head_pose
                    if hp is not None:
                        out[last] = pose_rows(hp.roll, hp.scale, hp.x / fw, hp.y / fw, hp.yaw, hp.pitch)
        except protocol.StreamTruncated:
            pass
    return out


def activity(params: np.ndarray, pose: np.ndarray | None) -> float:
    """How far a frame is from the neutral face: expression plus head motion."""
    a = float(np.nanmean(np.abs(params))) if np.isfinite(params).any() else 0.0
    if pose is not None:
        a += abs(pose[2, 0]) / 60 + abs(pose[2, 1]) / 60 + abs(pose[0, 0]) / 30 + float(np.abs(pose[1]).sum())
    return a


# -- worker process -------------------------------------------------------------------

_PERFORMER: Any = None


def init_worker(scenario: str, seed: int) -> None:
    """Worker initialiser: the performer of ``scenario`` (the daemon's, by its seed)."""
    global _PERFORMER
    from tracker_server.synthetic.performer import SyntheticPerformer

    _PERFORMER = SyntheticPerformer(scenario, seed=seed)


def worker_image(i: int) -> np.ndarray:
    """Performer frame ``i`` (BGR, shape (h, w, 3))."""
    return np.asarray(_PERFORMER.frame(i).image)


def worker_frame(i: int) -> tuple[int, np.ndarray]:
    """``(i, performer frame i)``."""
    return i, worker_image(i)


def worker_offset(rows: list[dict[str, Any]]) -> int:
    """:func:`performer_offset` of the worker's performer."""
    return performer_offset(_PERFORMER, rows)
