"""The demo's fallback while daemon or client are missing: the performer tracked in-process."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from facecast_demo.media import VideoOut, pick_evenly, side_by_side
from facecast_demo.options import DemoOptions
from facecast_demo.report import finish, log

__all__ = ["draw_markers", "param_bars", "run_tracker_only"]


def run_tracker_only(a: DemoOptions) -> int:
    """The fallback while daemon or client are missing: track the performer in-process.

    Prints live figures once a second and, headless, writes the performer with
    the tracked beads next to a bar chart of the 20 parameters.
    """
    from tracker_server.config import TrackerConfig
    from tracker_server.pipeline import Pipeline
    from tracker_server.synthetic.performer import SyntheticPerformer

    perf = SyntheticPerformer(a.scenario, seed=a.seed)
    lo, hi = perf.hsv_low, perf.hsv_high  # the bead colour the performer was painted with
    pipe = Pipeline(TrackerConfig(hsv_low=(lo[0], lo[1], lo[2]), hsv_high=(hi[0], hi[1], hi[2])))
    n = int((a.seconds or 10.0) * perf.fps)
    log(
        f"tracking {n} frames of the synthetic performer ({a.scenario!r}) in-process "
        "(daemon or client not installed)"
    )
    video = VideoOut(a.out / "demo.avi", perf.fps)
    sheet_at = set(pick_evenly(n, 12))
    sheet: list[np.ndarray] = []
    captions: list[str] = []
    counts: dict[str, int] = {}
    err: list[float] = []
    bytes_sent, t_track = 0, 0.0
    wall0 = last = time.monotonic()
    for i in range(n):
        f = perf.frame(i)
        t = time.perf_counter()
        r = pipe.process(f.image, f.t_us)
        t_track += time.perf_counter() - t
        counts[r.status] = counts.get(r.status, 0) + 1
        if r.packet is not None:
            import protocol

            bytes_sent += len(protocol.encode(r.packet))
        if r.params is not None:
            d = np.abs(r.params - f.params)
            err.append(float(np.nanmean(d)))
        row = side_by_side(
            [draw_markers(f.image, r.markers, r.predicted), param_bars(r.params, f.params)],
            [f"performer frame {i}: {r.status}", "parameters (bars: tracked, ticks: truth)"],
        )
        video.write(row)
        if i in sheet_at:
            sheet.append(row)
            captions.append(f"t = {f.t_us / 1e6:5.2f} s")
        now = time.monotonic()
        if now - last >= 1.0 or i == n - 1:
            last = now
            log(
                f"{i + 1:5d} frames  {(i + 1) / t_track:7.0f} tracked frames/s of CPU  "
                f"status {counts}  mean |param error| "
                f"{(np.mean(err) if err else float('nan')):.3f}  "
                f"{bytes_sent / max(1, counts.get('tracked', 0) + counts.get('calibrated', 0)):.0f}"
                " B/frame"
            )
    video.close()
    return finish(a, sheet, captions, video, time.monotonic() - wall0)


def draw_markers(image: np.ndarray, markers: Any, predicted: Any) -> np.ndarray:
    """A copy of ``image`` with a ring on every tracked bead (orange where predicted)."""
    import cv2

    out = image.copy()
    for (x, y), p in zip(np.asarray(markers, float), np.asarray(predicted, bool)):
        if np.isfinite(x):
            cv2.circle(out, (round(x), round(y)), 7, (0, 165, 255) if p else (255, 255, 255), 1, cv2.LINE_AA)
    return out


def param_bars(
    params: np.ndarray | None, truth: np.ndarray | None, size: tuple[int, int] = (360, 360)
) -> np.ndarray:
    """The 10 expression markers' (h, v) as bars (tracked) with ticks (ground truth)."""
    import cv2

    import protocol

    h, w = size
    img = np.full((h, w, 3), 245, np.uint8)
    rows = [(m, ax) for m in protocol.EXPRESSION for ax in (0, 1)]
    bh = h / len(rows)
    mid = w // 2 + 30
    for k, (m, ax) in enumerate(rows):
        y = int(k * bh)
        cv2.putText(
            img,
            f"m{m} {'hv'[ax]}",
            (4, y + int(bh) - 3),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.35,
            (60, 60, 60),
            1,
            cv2.LINE_AA,
        )
        if params is not None and np.isfinite(params[m, ax]):
            x = mid + int(params[m, ax] * (w - mid - 8))
            cv2.rectangle(img, (min(mid, x), y + 2), (max(mid, x), y + int(bh) - 2), (180, 120, 40), -1)
        if truth is not None and np.isfinite(truth[m, ax]):
            x = mid + int(truth[m, ax] * (w - mid - 8))
            cv2.line(img, (x, y + 1), (x, y + int(bh) - 1), (0, 0, 200), 2)
    cv2.line(img, (mid, 0), (mid, h), (0, 0, 0), 1)
    return img
