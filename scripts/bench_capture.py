#!/usr/bin/env python3
"""Capture-to-packet CPU per frame from the camera's bytes, decode included, on one core.

    scripts/bench_capture.py [--frames N] [--sizes 640x480,1280x720,1920x1080] [--repeat R]

Frames of the synthetic performer ("calm") are rendered at each size and
encoded as a webcam sends them: Motion JPEG (OpenCV's encoder, quality 90,
4:2:0) without restart markers, with one restart interval per MCU row, and
with an interval every 4 MCUs, and as raw YUYV. Each way of turning them into
frame packets is timed per frame in process CPU time (OpenCV limited to one
thread), in alternating blocks so that the machine's other load hits them all:

* baseline: ``cv2.imdecode`` of the whole frame, then ``Pipeline.process``
  (what the daemon did before frames were decoded where tracked), with the
  tracker's compiled kernels and, as the tracker was before them, without
  (:mod:`tracker_server.vision.kernels`);
* the daemon now: ``Pipeline.process`` on a :mod:`tracker_server.capture.frames` frame,
  which decodes only around the search regions where the JPEG's restart
  markers allow it (the whole frame otherwise, with simplejpeg when installed);
* tracking alone on frames decoded beforehand (the floor: decode excluded).

Every path ends with the packet's wire bytes. The markers of every path are
compared with those of the same pixels decoded whole (the baseline's for
JPEG, a whole YUYV conversion for YUYV): partial decoding must not change the
tracker's result (the largest difference is printed, in pixels).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2
import numpy as np

from protocol.frame import encode_frame
from tracker_server.capture import frames
from tracker_server.config import TrackerConfig
from tracker_server.pipeline import Pipeline
from tracker_server.synthetic.performer import SyntheticPerformer

QUALITY = 90


def bgr_to_yuyv(img: np.ndarray) -> np.ndarray:
    """A YUYV 4:2:2 frame (h, w, 2) as a camera would send this image."""
    yuv = cv2.cvtColor(img, cv2.COLOR_BGR2YUV).astype(np.float32)
    h, w = img.shape[:2]
    out = np.empty((h, w, 2), np.uint8)
    out[:, :, 0] = yuv[:, :, 0]
    u = (yuv[:, 0::2, 1] + yuv[:, 1::2, 1]) / 2
    v = (yuv[:, 0::2, 2] + yuv[:, 1::2, 2]) / 2
    out[:, 0::2, 1] = np.clip(np.rint(u), 0, 255)
    out[:, 1::2, 1] = np.clip(np.rint(v), 0, 255)
    return out


# the tracker as it was before its compiled kernels, in the same run
ARRAY = "cv2.imdecode + the array-version tracker (no compiled kernels)"


class Size:
    def __init__(self, size, n):
        perf = SyntheticPerformer("calm", size=size, n_frames=n)
        self.size = size
        self.cfg = TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high)
        images = [f.image for f in perf]
        per_row = -(-size[0] // 16)
        enc = {}
        for name, rst in (
            ("MJPG", 0),
            ("MJPG, restart every MCU row", per_row),
            ("MJPG, restart every 4 MCUs", 4),
        ):
            p = [cv2.IMWRITE_JPEG_QUALITY, QUALITY] + ([cv2.IMWRITE_JPEG_RST_INTERVAL, rst] if rst else [])
            enc[name] = [cv2.imencode(".jpg", im, p)[1].tobytes() for im in images]
        self.jpeg = enc
        self.yuyv = [bgr_to_yuyv(im) for im in images]
        self.decoded = [cv2.imdecode(np.frombuffer(d, np.uint8), cv2.IMREAD_COLOR) for d in enc["MJPG"]]
        # (label, frame maker); the frame maker turns frame i into what Pipeline.process takes
        whole = lambda i: cv2.imdecode(np.frombuffer(self.jpeg["MJPG"][i], np.uint8), cv2.IMREAD_COLOR)  # noqa: E731
        self.methods = [
            ("baseline: cv2.imdecode + tracker", whole),
            (ARRAY, whole),
        ]
        for name in enc:
            self.methods.append(
                (f"{name}: decoded where tracked", lambda i, name=name: frames.JpegFrame(self.jpeg[name][i]))
            )
        self.methods.append(
            ("YUYV: converted whole", lambda i: cv2.cvtColor(self.yuyv[i], cv2.COLOR_YUV2BGR_YUYV))
        )
        self.methods.append(("YUYV: converted where tracked", lambda i: frames.YuyvFrame(self.yuyv[i])))
        self.methods.append(("tracking alone (decoded beforehand)", lambda i: self.decoded[i]))
        self.pipes = {}
        for label, make in self.methods:
            pipe = Pipeline(self.cfg, session_id=b"benchcap", compiled=label != ARRAY)
            r = pipe.process(make(0), 0)
            assert r.status == "calibrated", (label, r.reason)
            self.pipes[label] = pipe
        self.cpu = {label: [] for label, _ in self.methods}
        self.markers = {label: {} for label, _ in self.methods}
        self.statuses = {label: {} for label, _ in self.methods}
        self.t_us = {label: 0 for label, _ in self.methods}

    def block(self, label, make, order):
        pipe = self.pipes[label]
        for i in order:
            self.t_us[label] += 33333
            c0 = time.process_time()
            r = pipe.process(make(i), self.t_us[label])
            if r.packet is not None:
                encode_frame(r.packet)
            self.cpu[label].append(time.process_time() - c0)
            self.markers[label].setdefault(i, r.markers)
            self.statuses[label][r.status] = self.statuses[label].get(r.status, 0) + 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--sizes", default="640x480,1280x720,1920x1080")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    sizes = [tuple(int(v) for v in s.split("x")) for s in a.sizes.split(",")]
    print(
        f"bench_capture: rendering and encoding {a.frames} frames at "
        f"{', '.join(f'{w}x{h}' for w, h in sizes)}",
        file=sys.stderr,
        flush=True,
    )
    runs = [Size(s, a.frames) for s in sizes]
    fwd = list(range(1, a.frames))
    for rep in range(a.repeat):
        for run in runs:
            order = fwd if rep % 2 == 0 else fwd[::-1]
            for label, make in run.methods:
                run.block(label, make, order)
    load = os.getloadavg()
    print(
        f"Machine: {os.cpu_count()} CPUs, load average {load[0]:.1f} / {load[1]:.1f} / "
        f"{load[2]:.1f} (1/5/15 min) at the end; decoder: "
        f"{'simplejpeg ' + frames.simplejpeg.__version__ if frames.simplejpeg else 'cv2.imdecode'}; "
        f"{a.frames - 1} frames x {a.repeat}, median process CPU per frame, OpenCV on one thread."
    )
    print()
    print(
        "| size | path | bytes per frame | CPU ms per frame (median) | x baseline | x the array version | "
        "largest marker difference from a whole decode, px | frames decoded in part / whole / again |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for run in runs:
        base = float(np.median(run.cpu[run.methods[0][0]]))
        base_array = float(np.median(run.cpu[ARRAY]))
        for label, _ in run.methods:
            # the same pixels, decoded whole, are the reference: the JPEG's or the YUYV's
            ref = run.markers["YUYV: converted whole" if label.startswith("YUYV") else run.methods[0][0]]
            ms = float(np.median(run.cpu[label])) * 1e3
            diff = max(float(np.nanmax(np.abs(run.markers[label][i] - ref[i]), initial=0.0)) for i in ref)
            name = label.split(":")[0]
            nbytes = (
                f"{np.mean([len(d) for d in run.jpeg[name]]):,.0f}"
                if name in run.jpeg
                else f"{run.size[0] * run.size[1] * 2:,}"
                if name == "YUYV"
                else f"{np.mean([len(d) for d in run.jpeg['MJPG']]):,.0f}"
                if "baseline" in label or label == ARRAY
                else "-"
            )
            rd = run.pipes[label].regions
            counts = f"{rd.partial} / {rd.whole} / {rd.retried}"
            print(
                f"| {run.size[0]}x{run.size[1]} | {label} | {nbytes} | {ms:.2f} | "
                f"{ms / (base * 1e3):.2f} | {ms / (base_array * 1e3):.2f} | {diff:.3f} | {counts} |"
            )
        bad = {lab: st for lab, st in run.statuses.items() if set(st) != {"tracked"}}
        if bad:
            print(f"bench_capture: not every frame tracked at {run.size}: {bad}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
