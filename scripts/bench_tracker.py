#!/usr/bin/env python3
"""Tracker speed on one core, against a full-frame OpenCV baseline on the same decoded frames.

    scripts/bench_tracker.py [--frames N] [--sizes 640x480,1280x720,1920x1080] [--repeat R]
        [--centres colour,threshold] [--first F] [--scenario NAME] [--fresh]

Frames of the synthetic performer ("calm") are rendered and held in memory
(decode excluded). For each size it reports the median cost per frame of
``Pipeline.process`` while tracking, of the baseline (cv2.cvtColor to HSV,
cv2.inRange and cv2.connectedComponentsWithStats of the whole frame: what a
tracker without sampled search regions pays before it even labels anything),
their ratio, and the median cost of calibration, both as wall-clock and as
process CPU time (the cost on one core, less disturbed by the other processes of
a shared machine). Frames are fed forwards then backwards (R times) so the
motion stays continuous, in alternating blocks of tracking and baseline for each
size, repeated, so that load hits them all and neither flushes the other's caches.
Medians, because the machine is shared; the ratios are measured in the same run.
Each centre estimator of ``--centres`` (config key ``centres``) tracks the same
frames in its own pipeline, in alternating blocks too, so their costs compare
within one run.

The same frames are also tracked, in blocks of their own between the others, by
the tracker without its compiled kernels (``tracker_server/vision/kernels.py``): the array version,
what the tracker cost before them.

The eyes' share (vision/eyes.py: both eyes resampled, found again and measured, the
eyes block of the packet) is measured in the same run against the same pipeline
with ``eyes = false`` in its config, the tracker as it was before the eyes, both
tracking every frame one after the other, each of the two reading the frame first
on every other frame (the first to read a frame pays its cache misses). The frames
are held in memory, and 40 frames of 640x480 do not fit the caches: each tracker
reads its frame's pixels from memory. A camera frame is read just after its decoder
wrote it: ``--fresh`` gives every pipeline its frame so (a copy, made before the
clock starts).

The head model's share (6-DoF pose, 3-D rectification, key-frame bookkeeping,
pose filter) is measured in the same run against the pipeline as it was
before it: a pipeline without the head model (homography rectification, no
head pose) plus, on its results, what that pipeline paid for its
weak-perspective head pose (``head_pose.estimate`` and the pose block of the
packet). Both process every frame, one after the other. ``--first`` starts the
frames later in the script (90: the head is moving).
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2
import numpy as np

from protocol.frame import FramePacket
from tracker_server.config import CENTRES, TrackerConfig
from tracker_server.pipeline import Pipeline, _clamp_pose
from tracker_server.synthetic.performer import SyntheticPerformer
from tracker_server.vision import head_pose
from tracker_server.vision.calibration import calibrate
from tracker_server.vision.segmentation import ColourBounds


def baseline(image, low, high):
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    mask = cv2.inRange(hsv, low, high)
    return cv2.connectedComponentsWithStats(mask, connectivity=8)


class Size:
    """One image size: its frames, a calibrated pipeline, and the timings so far."""

    def __init__(self, size, n, centres="colour", frames=None, first=0, scenario="calm", fresh=False):
        self.fresh = fresh
        perf = SyntheticPerformer(scenario, size=size, n_frames=first + n)
        self.size, self.low, self.high = size, perf.hsv_low, perf.hsv_high
        self.centres = centres
        self.frames = (
            frames
            if frames is not None
            else ([perf.frame(0).image] + [perf.frame(i).image for i in range(first + 1, first + n)])
        )
        bounds = ColourBounds(perf.hsv_low, perf.hsv_high)
        self.cal = []
        for _ in range(7):
            t0 = time.perf_counter()
            calibrate(self.frames[0], bounds)
            self.cal.append(time.perf_counter() - t0)
        self.pipeline = Pipeline(
            TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high, centres=centres),
            session_id=b"benchmrk",
        )
        r = self.pipeline.process(self.frames[0], 0)
        assert r.status == "calibrated", r.reason
        self.plain = Pipeline(
            TrackerConfig(
                hsv_low=perf.hsv_low, hsv_high=perf.hsv_high, centres=centres, rectification="homography"
            ),
            session_id=b"benchmrk",
            head_pose=False,
        )
        self.plain.process(self.frames[0], 0)
        self.plain_cpu = []
        # the same tracker without its compiled kernels (kernels.py): the array version
        self.array = Pipeline(
            TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high, centres=centres),
            session_id=b"benchmrk",
            compiled=False,
        )
        assert self.array.process(self.frames[0], 0).status == "calibrated"
        self.array_cpu = []
        self.array_t_us = 0
        # the same pipeline without the eyes (the tracker before them)
        self.noeyes = Pipeline(
            TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high, centres=centres, eyes=False),
            session_id=b"benchmrk",
        )
        assert self.noeyes.process(self.frames[0], 0).status == "calibrated"
        assert self.pipeline.eyes is not None, self.pipeline.eyes_reason
        self.noeyes_cpu = []
        self.wall, self.cpu, self.base, self.base_cpu = [], [], [], []
        self.statuses: dict[str, int] = {}
        self.t_us = 0

    def track_block(self, order):
        for n, i in enumerate(order):
            self.t_us += 33333
            # the pipeline without the eyes takes turns at touching the frame first: the first
            # to read a frame pays its cache misses, and that is no cost of the eyes
            if n % 2:
                self._noeyes(i)
            f = self._frame(i)
            c0, t0 = time.process_time(), time.perf_counter()
            res = self.pipeline.process(f, self.t_us)
            t1, c1 = time.perf_counter(), time.process_time()
            self.wall.append(t1 - t0)
            self.cpu.append(c1 - c0)
            self.statuses[res.status] = self.statuses.get(res.status, 0) + 1
            f = self._frame(i)
            c0 = time.process_time()
            plain = self.plain.process(f, self.t_us)
            c1 = time.process_time()
            # what the weak-perspective head pose cost on top
            pose = _clamp_pose(
                head_pose.estimate(plain.markers, self.plain.cal.neutral, self.plain.tracker.last_Hinv)
            )
            FramePacket.from_params(0, self.t_us, 0, plain.params, plain.predicted, pose)
            c2 = time.process_time()
            FramePacket.from_params(0, self.t_us, 0, plain.params, plain.predicted, None)
            c3 = time.process_time()
            self.plain_cpu.append((c1 - c0) + (c2 - c1) - (c3 - c2))
            if not n % 2:
                self._noeyes(i)

    def _noeyes(self, i):
        f = self._frame(i)
        c0 = time.process_time()
        self.noeyes.process(f, self.t_us)
        self.noeyes_cpu.append(time.process_time() - c0)

    def _frame(self, i):
        """Frame ``i`` as the tracker is given it: with --fresh just written (a copy, made
        before the clock starts), as a camera frame is when its decoder has just left it;
        else as held in memory, often out of the caches (40 frames do not fit them)."""
        return self.frames[i].copy() if self.fresh else self.frames[i]

    def array_block(self, order):
        for i in order:
            self.array_t_us += 33333
            c0 = time.process_time()
            self.array.process(self.frames[i], self.array_t_us)
            self.array_cpu.append(time.process_time() - c0)

    def baseline_block(self, order):
        for i in order:
            c0, t0 = time.process_time(), time.perf_counter()
            baseline(self.frames[i], self.low, self.high)
            t1, c1 = time.perf_counter(), time.process_time()
            self.base.append(t1 - t0)
            self.base_cpu.append(c1 - c0)


def ms(v):
    return float(np.median(v)) * 1e3


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sizes", default="640x480,1280x720,1920x1080")
    ap.add_argument(
        "--centres",
        default=",".join(CENTRES),
        help=f"centre estimators to time, comma-separated ({', '.join(CENTRES)})",
    )
    ap.add_argument(
        "--first",
        type=int,
        default=0,
        help="first tracked frame of the script (0: the neutral start; 90: the head moving)",
    )
    ap.add_argument("--scenario", default="calm", help="the synthetic scenario (blinks: the eyes moving)")
    ap.add_argument(
        "--fresh",
        action="store_true",
        help="give each pipeline its frame just written (a copy made untimed), as a camera's "
        "decoder leaves it, rather than as held in memory",
    )
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    sizes = [tuple(int(v) for v in s.split("x")) for s in a.sizes.split(",")]
    modes = a.centres.split(",")
    if not modes or any(m not in CENTRES for m in modes):
        ap.error(f"--centres: choose from {', '.join(CENTRES)}")
    runs = {}
    for size in sizes:
        frames = None
        for m in modes:
            runs[size, m] = Size(size, a.frames, m, frames, a.first, a.scenario, a.fresh)
            frames = runs[size, m].frames
    order = list(range(1, a.frames)) + list(range(a.frames - 2, 0, -1))
    # alternate blocks (one pass over the frames each) of tracking and baseline, size after
    # size, repeated: a busy spell of the shared machine hits all of them, and neither
    # method runs with the other's full-frame buffers flushing its caches every frame
    for r in runs.values():  # one untimed pass each: steady state, not first-call costs
        r.track_block(order)
        r.baseline_block(order)
        r.array_block(order)
        r.wall, r.cpu, r.base, r.base_cpu, r.statuses, r.plain_cpu, r.array_cpu = [], [], [], [], {}, [], []
        r.noeyes_cpu = []
    for _ in range(a.repeat):
        for r in runs.values():
            r.track_block(order)
            r.baseline_block(order)
            r.array_block(order)
    print(
        "| size | centres | tracking median ms (wall) | tracking median ms (CPU) | baseline median ms (wall) "
        "| baseline median ms (CPU) | baseline / tracking (CPU) | calibration median ms | frames |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for (size, m), r in runs.items():
        print(
            f"| {size[0]}x{size[1]} | {m} | {ms(r.wall):.3f} | {ms(r.cpu):.3f} | {ms(r.base):.3f} "
            f"| {ms(r.base_cpu):.3f} | {ms(r.base_cpu) / ms(r.cpu):.1f}x | {ms(r.cal):.1f} | {r.statuses} |"
        )
    print(
        "\n| size | centres | tracking median ms (CPU) | before the head model median ms (CPU) "
        "| head model ms |"
    )
    print("|---|---|---|---|---|")
    for (size, m), r in runs.items():
        print(
            f"| {size[0]}x{size[1]} | {m} | {ms(r.cpu):.3f} | {ms(r.plain_cpu):.3f} "
            f"| {ms(r.cpu) - ms(r.plain_cpu):+.3f} |"
        )
    print("\n| size | centres | tracking median ms (CPU) | without the eyes median ms (CPU) | the eyes ms |")
    print("|---|---|---|---|---|")
    for (size, m), r in runs.items():
        print(
            f"| {size[0]}x{size[1]} | {m} | {ms(r.cpu):.3f} | {ms(r.noeyes_cpu):.3f} "
            f"| {ms(r.cpu) - ms(r.noeyes_cpu):+.3f} |"
        )
    print(
        "\n| size | centres | tracking median ms (CPU) | the array version median ms (CPU) | array / compiled |"
    )
    print("|---|---|---|---|---|")
    for (size, m), r in runs.items():
        print(
            f"| {size[0]}x{size[1]} | {m} | {ms(r.cpu):.3f} | {ms(r.array_cpu):.3f} "
            f"| {ms(r.array_cpu) / ms(r.cpu):.2f}x |"
        )
    print()
    for m in modes:
        if ((640, 480), m) in runs and ((1920, 1080), m) in runs:
            lo, hi = runs[(640, 480), m], runs[(1920, 1080), m]
            print(
                f"growth 640x480 -> 1920x1080 ({m}): tracking {ms(hi.cpu) / ms(lo.cpu):.2f}x (CPU), "
                f"{ms(hi.wall) / ms(lo.wall):.2f}x (wall); baseline {ms(hi.base_cpu) / ms(lo.base_cpu):.2f}x"
            )
    if len(modes) > 1:
        for size in sizes:
            a0, b0 = runs[size, modes[0]], runs[size, modes[1]]
            print(
                f"{size[0]}x{size[1]}: {modes[0]} / {modes[1]} tracking cost {ms(a0.cpu) / ms(b0.cpu):.2f}x (CPU), "
                f"{ms(a0.wall) / ms(b0.wall):.2f}x (wall)"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
