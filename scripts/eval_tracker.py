#!/usr/bin/env python3
"""Accuracy of the tracker on the synthetic performer, against its exact ground truth.

    scripts/eval_tracker.py [--frames N] [--scenarios calm,turns,hard,colour] [--smoothing-study]
        [--one-euro MIN_CUTOFF,BETA] [--half-gaussian SIGMA] [--fixed-colour | --auto-colour]
        [--rectification model|homography] [--no-refine] [--true-camera] [--pose-study]

For each scenario the frames go through one Pipeline (the scenario's bead colour
bounds, or --auto-colour) and are compared with SyntheticFrame ground truth:

- tracked: frames with status tracked/calibrated among the trackable ones (all
  four reference beads visible, no hand over the face);
- marker error: mean distance (px) of measured (not predicted) visible markers;
- label swaps: measured markers nearer another marker's true position than their own;
- recovery: frames from the hand leaving until tracking is back;
- params RMS: decoded parameters of measured expression markers against the
  ground truth, next to the floor: the same rectification, normalisation and
  quantisation applied to the true marker positions (a homography given perfect
  markers), and their ratio.

--smoothing-study runs every causal smoother on the same frames and prints
jitter (RMS frame-to-frame change of parameters whose truth is constant), lag
(the frame shift that best aligns output with truth) and the params RMS error.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from protocol.frame import FramePacket, HeadPose  # noqa: E402
from protocol.layout import EXPRESSION, REFERENCE, FaceMetrics, normalise  # noqa: E402
from tracker_server import head_pose, rectification  # noqa: E402
from tracker_server.config import RECTIFICATIONS, SMOOTHERS, TrackerConfig  # noqa: E402
from tracker_server.pipeline import Pipeline  # noqa: E402
from tracker_server.synthetic import SyntheticPerformer  # noqa: E402

EXPR = list(EXPRESSION)
REF = list(REFERENCE)


def floor_params(frame, neutral, maxima):
    """Parameters from the true marker positions (the method's own floor), or None."""
    if not frame.visible[REF].all():
        return None
    try:
        H = rectification.homography(frame.markers, neutral)
    except rectification.DegenerateQuad:
        return None
    rect = rectification.apply(H, frame.markers)
    p = normalise(rect, neutral, maxima)
    return FramePacket.from_params(0, 0, 0, p).params_array()


def relative_pose(pose, cal):
    """Ground-truth pose relative to the calibration frame's (both relative to frame 0)."""
    R = head_pose.rotation(pose.yaw, pose.pitch, pose.roll) @ head_pose.rotation(cal.yaw, cal.pitch, cal.roll).T
    yaw, pitch, roll = head_pose.angles(R)
    return HeadPose(yaw, pitch, roll, pose.x - cal.x, pose.y - cal.y, pose.scale / cal.scale)


class Score:
    def __init__(self):
        self.cal_pose = HeadPose()
        self.trackable = self.tracked = 0
        self.err = []
        self.swaps = 0
        self.sq, self.sq_floor = [], []
        self.out, self.truth = [], []
        self.pose_err = []
        self.pose_out, self.pose_truth = [], []
        self.recovery = []
        self._hand_left = None
        self._was_occluded = False
        self.times = []

    def add(self, f, r, floor, dt):
        self.times.append(dt)
        trackable = bool(f.visible[REF].all() and not f.occluded)
        if self._was_occluded and not f.occluded:
            self._hand_left = f.index
        self._was_occluded = f.occluded
        ok = r.status in ("tracked", "calibrated")
        if self._hand_left is not None and ok:
            self.recovery.append(f.index - self._hand_left)
            self._hand_left = None
        if trackable:
            self.trackable += 1
            self.tracked += ok
        self.out.append(r.params if ok else None)
        self.truth.append(floor if floor is not None else f.params * np.nan)
        if not ok:
            return
        meas = f.visible & ~r.predicted
        if meas.any():
            d = np.linalg.norm(r.markers[meas] - f.markers[meas], axis=1)
            self.err.extend(d.tolist())
            # a swap: a measured marker nearer another true marker than its own
            allm = np.linalg.norm(r.markers[meas][:, None, :] - f.markers[None, :, :], axis=2)
            allm[:, ~f.visible] = np.inf
            self.swaps += int((np.argmin(allm, axis=1) != np.flatnonzero(meas)).sum())
        e = [m for m in EXPR if meas[m]]
        if floor is not None and e and r.params is not None:
            self.sq.extend(((r.params[e] - f.params[e]) ** 2).ravel().tolist())
            self.sq_floor.extend(((floor[e] - f.params[e]) ** 2).ravel().tolist())
        if r.status == "calibrated":
            self.cal_pose = f.head_pose
        if r.head_pose is not None and r.status == "tracked":
            # the tracker's pose is relative to its calibration frame, the truth to frame 0
            hp, gt = r.head_pose, relative_pose(f.head_pose, self.cal_pose)
            self.pose_err.append([hp.yaw - gt.yaw, hp.pitch - gt.pitch, hp.roll - gt.roll])
            self.pose_out.append([hp.yaw, hp.pitch, hp.roll])
            self.pose_truth.append([gt.yaw, gt.pitch, gt.roll])
        else:
            self.pose_out.append([np.nan] * 3)
            self.pose_truth.append([np.nan] * 3)

    def row(self, name):
        rms = float(np.sqrt(np.mean(self.sq))) if self.sq else float("nan")
        rmsf = float(np.sqrt(np.mean(self.sq_floor))) if self.sq_floor else float("nan")
        pe = np.sqrt(np.mean(np.square(self.pose_err), axis=0)) if self.pose_err else [np.nan] * 3
        rec = ",".join(str(x) for x in self.recovery) or "-"
        return (f"| {name} | {100 * self.tracked / max(1, self.trackable):.1f} % "
                f"({self.tracked}/{self.trackable}) | {np.mean(self.err):.3f} | {np.percentile(self.err, 95):.3f} "
                f"| {self.swaps} | {rec} | {rms:.4f} | {rmsf:.4f} | {rms / rmsf:.2f} "
                f"| {pe[0]:.1f}/{pe[1]:.1f}/{pe[2]:.1f} | {1e3 * np.median(self.times):.2f} |")


def pose_figures(out, truth):
    """Head pose RMS error (3,), jitter (3,) (RMS frame-to-frame change of the error, /sqrt 2)
    and the sub-frame delay (frames) that best aligns the output with the truth."""
    O, T = np.array(out, float), np.array(truth, float)
    rms = np.sqrt(np.nanmean((O - T) ** 2, axis=0))
    jitter = np.sqrt(np.nanmean(np.diff(O - T, axis=0) ** 2, axis=0) / 2)
    best = (np.inf, 0.0)
    for lag in np.arange(0.0, 3.01, 0.1):
        k, w = int(lag), lag - int(lag)
        b = (1 - w) * T[1: len(T) - k] + w * T[: len(T) - k - 1]
        e = float(np.sqrt(np.nanmean((O[k + 1:] - b) ** 2)))
        if e < best[0]:
            best = (e, float(lag))
    return rms, jitter, best[1]


def smoothing_figures(out, ref):
    """Jitter, lag (frames) and RMS of a parameter sequence against a reference sequence.

    The reference is the floor (parameters from the true marker positions, unsmoothed), so
    the difference holds only measurement noise and what the smoother does to it:
    jitter is the RMS frame-to-frame change of that difference (/sqrt 2: one frame's
    noise), lag the sub-frame delay that best aligns output and reference.
    """
    ok = [i for i, o in enumerate(out) if o is not None]
    O = np.array([out[i][EXPR] for i in ok])
    T = np.array([ref[i][EXPR] for i in ok])
    idx = np.array(ok)
    cons = np.diff(idx) == 1
    d = O - T
    jitter = float(np.sqrt(np.nanmean(np.diff(d, axis=0)[cons] ** 2) / 2))
    best = (np.inf, 0.0)
    for lag in np.arange(0.0, 3.01, 0.1):  # reference delayed by `lag` frames (linear interpolation)
        k, w = int(lag), lag - int(lag)
        if k + 1 >= len(T):
            break
        # output at frame t against reference at t - lag
        a = O[k + 1:]
        b = (1 - w) * T[1: len(T) - k] + w * T[: len(T) - k - 1]
        e = float(np.sqrt(np.nanmean((a - b) ** 2)))
        if e < best[0]:
            best = (e, float(lag))
    rms = float(np.sqrt(np.nanmean(d ** 2)))
    return jitter, best[1], rms


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=None, help="frames per scenario (default: the scenario's)")
    ap.add_argument("--scenarios", default="calm,turns,hard,colour")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--auto-colour", action="store_true", help="start from the default green bounds "
                    "and learn the bead colour, instead of giving the scenario's bounds")
    ap.add_argument("--fixed-colour", action="store_true", help="use the scenario's bounds as they are "
                    "(no colour calibration)")
    ap.add_argument("--smoothing-study", action="store_true")
    ap.add_argument("--smoothing", default=None, choices=SMOOTHERS)
    ap.add_argument("--one-euro", default=None, metavar="MIN_CUTOFF,BETA",
                    help="One Euro parameters (Hz, per face width per second)")
    ap.add_argument("--half-gaussian", type=float, default=None, metavar="SIGMA", help="frames")
    ap.add_argument("--rectification", default=None, choices=RECTIFICATIONS)
    ap.add_argument("--pose-study", action="store_true", help="head pose with and without its "
                    "temporal filter: RMS error, jitter and lag")
    ap.add_argument("--no-refine", action="store_true", help="keep the average head model (no "
                    "refinement from head motion)")
    ap.add_argument("--true-camera", action="store_true", help="give the synthetic camera's "
                    "intrinsics as a calibrated camera (default: focal length = image width)")
    a = ap.parse_args(argv)
    print("| scenario | tracked | marker err mean px | p95 px | label swaps | frames to recover "
          "| params RMS | floor RMS | ratio | pose RMS yaw/pitch/roll deg | ms/frame |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    study, pose_study = {}, {}
    for name in a.scenarios.split(","):
        perf = SyntheticPerformer(name, seed=a.seed, n_frames=a.frames)
        base = TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high, auto_colour=not a.fixed_colour)
        if a.auto_colour:
            base = TrackerConfig(auto_colour=True)
        if a.smoothing:
            base.smoothing = a.smoothing
        if a.rectification:
            base.rectification = a.rectification
        base.refine_model = not a.no_refine
        if a.true_camera:
            c = perf.model.camera
            base.camera = {"fx": c.f, "fy": c.f, "cx": c.cx, "cy": c.cy}
        if a.one_euro:
            base.one_euro_min_cutoff, base.one_euro_beta = (float(v) for v in a.one_euro.split(","))
        if a.half_gaussian is not None:
            base.half_gaussian_sigma = a.half_gaussian
        names = list(SMOOTHERS) if a.smoothing_study else [base.smoothing]
        pipes = {s: Pipeline(TrackerConfig(**{**base.__dict__, "smoothing": s}), fps=perf.fps)
                 for s in names}
        if a.pose_study:
            names.append("raw pose")
            pipes["raw pose"] = Pipeline(base, fps=perf.fps)
            pipes["raw pose"].pose_smoother = head_pose.PoseSmoother(alpha=1.0, beta=0.0)
        scores = {s: Score() for s in names}
        neutral = perf.neutral
        maxima = FaceMetrics.from_neutral(neutral).maxima()
        for f in perf:
            floor = floor_params(f, neutral, maxima)
            for s in names:
                t0 = time.perf_counter()
                r = pipes[s].process(f.image, f.t_us)
                scores[s].add(f, r, floor, time.perf_counter() - t0)
        print(scores[base.smoothing].row(name), flush=True)
        if a.smoothing_study:
            study[name] = {s: smoothing_figures(scores[s].out, scores[s].truth) for s in names
                           if s in SMOOTHERS}
        if a.pose_study:
            pose_study[name] = {k: pose_figures(scores[k].pose_out, scores[k].pose_truth)
                                for k in ("raw pose", base.smoothing)}
    if pose_study:
        print()
        print("| scenario | head pose | RMS yaw/pitch/roll deg | jitter yaw/pitch/roll deg | lag frames |")
        print("|---|---|---|---|---|")
        for name, figs in pose_study.items():
            for k, (rms, jit, lag) in figs.items():
                label = "unfiltered" if k == "raw pose" else "filtered (default)"
                print(f"| {name} | {label} | {'/'.join(f'{v:.2f}' for v in rms)} "
                      f"| {'/'.join(f'{v:.3f}' for v in jit)} | {lag:.1f} |")
    if study:
        print()
        print("| scenario | smoother | jitter vs floor | lag frames | params RMS vs floor |")
        print("|---|---|---|---|---|")
        for name, figs in study.items():
            for s, (j, lag, rms) in figs.items():
                print(f"| {name} | {s} | {j:.4f} | {lag:.2f} | {rms:.4f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
