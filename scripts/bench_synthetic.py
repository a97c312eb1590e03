#!/usr/bin/env python3
"""Median render time per synthetic scenario (the live source needs <= 10 ms at 640x480).

    /work/venv/bin/python scripts/bench_synthetic.py [--frames N] [SCENARIO ...]

Prints wall-clock and process-CPU medians per frame, plus the ratio against a
baseline measured in the same run (copying a 640x480 BGR frame and adding
OpenCV Gaussian noise to it: the least any synthetic source must do), so
figures from loaded machines can be compared.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from tracker_server.synthetic.performer import SCENARIOS, SyntheticPerformer


def _measure(fn, n):
    wall, cpu = [], []
    for i in range(n):
        w0, c0 = time.perf_counter(), time.process_time()
        fn(i)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return 1000 * float(np.median(wall)), 1000 * float(np.median(cpu))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenarios", nargs="*", default=list(SCENARIOS))
    p.add_argument("--frames", type=int, default=60, help="frames timed per scenario")
    args = p.parse_args(argv)
    base_img = np.zeros((480, 640, 3), np.uint8)
    noise = np.zeros_like(base_img)

    def baseline(i):
        cv2.randn(noise, 0, 3)
        cv2.add(base_img.copy(), noise)

    b_wall, b_cpu = _measure(baseline, 200)
    print(f"baseline (640x480 copy + noise): {b_wall:.2f} ms wall, {b_cpu:.2f} ms cpu")
    print(f"{'scenario':8} {'size':>8} {'wall ms':>8} {'cpu ms':>8} {'x base':>7}")
    for name in args.scenarios:
        perf = SyntheticPerformer(name)
        perf.frame(0)  # warm caches (texture, background, noise)
        start = 70  # past the neutral hold: everything moving
        wall, cpu = _measure(lambda i, perf=perf, start=start: perf.frame(start + i), args.frames)
        w, h = perf.size
        print(f"{name:8} {w:>4}x{h:<3} {wall:8.2f} {cpu:8.2f} {wall / b_wall:7.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
