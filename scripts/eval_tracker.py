#!/usr/bin/env python3
"""Accuracy of the tracker on the synthetic performer, against its exact ground truth.

    scripts/eval_tracker.py [--frames N] [--scenarios calm,turns,hard,colour,brows,hard_brows]
        [--seed S] [--smoothing-study] [--one-euro MIN_CUTOFF,BETA] [--half-gaussian SIGMA]
        [--fixed-colour | --auto-colour]
        [--population N [--population-seed S] [--population-size WxH]] [--realface DIR]
        [--rectification model|homography] [--no-refine] [--true-camera] [--pose-study]

For each scenario the frames go through one Pipeline (the scenario's bead colour
bounds, or --auto-colour) and are compared with SyntheticFrame ground truth:

- tracked: frames with status tracked/calibrated among the trackable ones (all
  four reference beads visible, no hand over the face);
- marker error: mean distance (px) of measured (not predicted) visible markers;
- label swaps: measured markers nearer another marker's true position than their own;
- recovery: frames from the hand leaving until tracking is back;
- bias: per marker, the mean signed error (x, y) in px of its measured positions
  (a centre estimator pulled by what lies behind the bead shows here, e.g. brow
  beads pulled down towards the brow);
- params RMS: decoded parameters of measured expression markers against the
  ground truth, next to the floor: the same rectification, normalisation and
  quantisation applied to the true marker positions (a homography given perfect
  markers), and their ratio.

--population N calibrates N faces of the synthetic population
(tracker_server/synthetic/population.py) twice: the labeller alone on the true
bead centres (with centroid noise) and the bead-coloured distractors, and the
whole calibration on the rendered frame; a labelling is right when every marker
is its own bead, wrong otherwise, and anything else is a refusal (with the
reasons counted). --realface DIR tracks every clip of a real-face folder
(NAME.avi, NAME.toml, NAME.truth.json, and DIR/score.py to score them) with
its colour config, and reports the folder's scores plus whether the calibration
frame's labels are all right. Either alone skips the synthetic scenarios unless
--scenarios is given.

The held-out scenarios (brows, hard_brows: beads on the upper edge of darker
brows) run with seed S + 101, a seed the tracker was never tuned on.

--smoothing-study runs every causal smoother on the same frames and prints
jitter (RMS frame-to-frame change of parameters whose truth is constant), lag
(the frame shift that best aligns output with truth) and the params RMS error.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from protocol.frame import FramePacket, HeadPose
from protocol.layout import EXPRESSION, REFERENCE, FaceMetrics, normalise
from tracker_server.config import RECTIFICATIONS, SMOOTHERS, TrackerConfig
from tracker_server.pipeline import Pipeline
from tracker_server.synthetic.performer import SyntheticPerformer
from tracker_server.vision import head_pose, rectification

EXPR = list(EXPRESSION)
REF = list(REFERENCE)
HELD_OUT = {"brows", "hard_brows"}
HELD_OUT_SEED = 101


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
    R = (
        head_pose.rotation(pose.yaw, pose.pitch, pose.roll)
        @ head_pose.rotation(cal.yaw, cal.pitch, cal.roll).T
    )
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
        self.bias_sum = np.zeros((14, 2))
        self.bias_n = np.zeros(14)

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
            signed = r.markers[meas] - f.markers[meas]
            d = np.linalg.norm(signed, axis=1)
            self.bias_sum[meas] += signed
            self.bias_n[meas] += 1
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
        return (
            f"| {name} | {100 * self.tracked / max(1, self.trackable):.1f} % "
            f"({self.tracked}/{self.trackable}) | {np.mean(self.err):.3f} | {np.percentile(self.err, 95):.3f} "
            f"| {self.swaps} | {rec} | {rms:.4f} | {rmsf:.4f} | {rms / rmsf if rmsf > 0 else float('nan'):.2f} "
            f"| {pe[0]:.1f}/{pe[1]:.1f}/{pe[2]:.1f} | {1e3 * np.median(self.times):.2f} |"
        )

    def bias(self):
        """(14, 2) mean signed error (x, y) px per marker, NaN where never measured."""
        with np.errstate(invalid="ignore"):
            return self.bias_sum / self.bias_n[:, None]


def pose_figures(out, truth):
    """Head pose RMS error (3,), jitter (3,) (RMS frame-to-frame change of the error, /sqrt 2)
    and the sub-frame delay (frames) that best aligns the output with the truth."""
    Y, T = np.array(out, float), np.array(truth, float)
    rms = np.sqrt(np.nanmean((Y - T) ** 2, axis=0))
    jitter = np.sqrt(np.nanmean(np.diff(Y - T, axis=0) ** 2, axis=0) / 2)
    best = (np.inf, 0.0)
    for lag in np.arange(0.0, 3.01, 0.1):
        k, w = int(lag), lag - int(lag)
        b = (1 - w) * T[1 : len(T) - k] + w * T[: len(T) - k - 1]
        e = float(np.sqrt(np.nanmean((Y[k + 1 :] - b) ** 2)))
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
    Y = np.array([out[i][EXPR] for i in ok])
    T = np.array([ref[i][EXPR] for i in ok])
    idx = np.array(ok)
    cons = np.diff(idx) == 1
    d = Y - T
    jitter = float(np.sqrt(np.nanmean(np.diff(d, axis=0)[cons] ** 2) / 2))
    best = (np.inf, 0.0)
    for lag in np.arange(0.0, 3.01, 0.1):  # reference delayed by `lag` frames (linear interpolation)
        k, w = int(lag), lag - int(lag)
        if k + 1 >= len(T):
            break
        # output at frame t against reference at t - lag
        a = Y[k + 1 :]
        b = (1 - w) * T[1 : len(T) - k] + w * T[: len(T) - k - 1]
        e = float(np.sqrt(np.nanmean((a - b) ** 2)))
        if e < best[0]:
            best = (e, float(lag))
    rms = float(np.sqrt(np.nanmean(d**2)))
    return jitter, best[1], rms


def population_report(n, seed, size_text):
    """Calibration over ``n`` population faces: labeller alone, and rendered frames."""
    from collections import Counter

    from tracker_server.synthetic.population import face
    from tracker_server.vision.calibration import CalibrationFailed, calibrate
    from tracker_server.vision.labelling import label_face, population_model
    from tracker_server.vision.segmentation import ColourBounds

    w, h = (int(v) for v in size_text.lower().split("x"))
    population_model()  # learned once, not timed
    rows = {"labeller (true centres + distractors)": Counter(), f"rendered {w}x{h}": Counter()}
    reasons = {k: Counter() for k in rows}
    times = []
    lab_key, img_key = list(rows)
    for i in range(n):
        f = face(i, seed, (w, h))
        pts, truth = f.points()
        lab = label_face(pts)
        if lab.confident:
            rows[lab_key]["right" if np.array_equal(lab.index, truth) else "wrong"] += 1
        else:
            rows[lab_key]["refused"] += 1
            reasons[lab_key][_reason_kind(lab.reason)] += 1
        img = f.render()
        t0 = time.process_time()
        try:
            cal = calibrate(img, ColourBounds(f.hsv_low, f.hsv_high))
            err = np.linalg.norm(cal.neutral - f.markers, axis=1)
            spacing = np.linalg.norm(f.markers[:, None] - f.markers[None], axis=2) + np.eye(14) * 1e9
            rows[img_key]["right" if (err < 0.5 * spacing.min(1)).all() else "wrong"] += 1
        except CalibrationFailed as e:
            rows[img_key]["refused"] += 1
            reasons[img_key][_reason_kind(str(e))] += 1
        times.append(time.process_time() - t0)
    print(
        f"population: {n} faces, seed {seed} (proportions, pose +/-20 yaw/pitch +/-30 roll, "
        "off-site beads, expressive neutral, skin tones, distractors, second faces)"
    )
    print("| calibration | faces | right | wrong | refused | refusals |")
    print("|---|---|---|---|---|---|")
    for k, c in rows.items():
        why = ", ".join(f"{r} {v}" for r, v in reasons[k].most_common()) or "-"
        print(
            f"| {k} | {n} | {c['right']} ({100 * c['right'] / n:.1f} %) | {c['wrong']} | "
            f"{c['refused']} | {why} |"
        )
    t = np.array(times) * 1e3
    print(
        f"calibration CPU ms per rendered frame: median {np.median(t):.1f}, p95 "
        f"{np.percentile(t, 95):.1f}, max {t.max():.1f}"
    )
    print()


def _reason_kind(reason):
    for key, name in (
        ("found", "beads missing"),
        ("ambiguous", "ambiguous"),
        ("not where", "outlier"),
        ("order", "order"),
        ("not on a face", "no face"),
        ("among the beads", "crowded"),
        ("proportions", "shape"),
        ("tilted", "roll"),
        ("turned", "turned"),
    ):
        if key in reason:
            return name
    return "other"


def realface_report(folder: Path):
    """Track and score every clip of a real-face folder with its own scorer."""
    import importlib.util
    import json
    import tempfile

    import cv2

    from tracker_server.cli.track import record
    from tracker_server.config import load_config

    spec = importlib.util.spec_from_file_location("realface_score", folder / "score.py")
    scorer = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scorer)
    clips = sorted(folder.glob("*.avi")) + sorted(folder.glob("*/*.avi"))
    print(f"real faces: {folder}")
    print(
        "| clip | frames | first face | first calibrated | labels at calibration | tracked "
        "| marker err mean px | p95 px | swaps | phantom frames | calibration CPU ms |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    never = []
    with tempfile.TemporaryDirectory() as tmp:
        for clip in clips:
            truth_path = clip.with_suffix(".truth.json")
            truth = json.loads(truth_path.read_text())
            frames = truth["frames"]
            first_face = next((i for i, f in enumerate(frames) if any(f["visible"])), None)
            pipe = Pipeline(load_config(clip.with_suffix(".toml")), session_id=b"realface")
            out = Path(tmp) / (clip.stem + ".jsonl")
            cap = cv2.VideoCapture(str(clip))
            labels, cal_ms, i, last_reason = "-", float("nan"), 0, ""
            with open(out, "w") as fh:
                while True:
                    ok, img = cap.read()
                    if not ok:
                        break
                    t0 = time.process_time()
                    r = pipe.process(img, round(i * 1e6 / 30))
                    dt = time.process_time() - t0
                    if r.status == "calibrated":
                        cal_ms = dt * 1e3
                        gt = np.array(frames[i]["markers"], float)
                        sp = np.linalg.norm(gt[:, None] - gt[None], axis=2) + np.eye(14) * 1e9
                        err = np.linalg.norm(r.markers - gt, axis=1)
                        ok_all = bool(all(frames[i]["visible"]) and (err < 0.5 * sp.min(1)).all())
                        labels = "all right" if ok_all else f"WRONG ({int((err >= 0.5 * sp.min(1)).sum())})"
                    if r.status == "searching" and pipe.calibration is None:
                        last_reason = r.reason
                    fh.write(json.dumps(record(r), separators=(",", ":")) + "\n")
                    i += 1
            cap.release()
            with np.errstate(invalid="ignore"):
                s = scorer.score(out, truth_path)
            name = str(clip.relative_to(folder))
            if s["first_calibrated_frame"] is None:
                never.append(f"- {name}: {last_reason}")
            print(
                f"| {name} | {s['frames']} | {first_face} | {s['first_calibrated_frame']} | {labels} "
                f"| {100 * s['tracked_frac']:.1f} % | {s['marker_err_mean_px']:.2f} | "
                f"{s['marker_err_p95_px']:.2f} | {s['label_swaps']} | {s['phantom_frames']} | {cal_ms:.1f} |",
                flush=True,
            )
    if never:
        print("\nnever calibrated (the last thing the tracker said it was waiting for):")
        print("\n".join(never))
    print()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=None, help="frames per scenario (default: the scenario's)")
    ap.add_argument("--scenarios", default="calm,turns,hard,colour,brows,hard_brows")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--auto-colour",
        action="store_true",
        help="start from the default green bounds "
        "and learn the bead colour, instead of giving the scenario's bounds",
    )
    ap.add_argument(
        "--fixed-colour",
        action="store_true",
        help="use the scenario's bounds as they are (no colour calibration)",
    )
    ap.add_argument("--smoothing-study", action="store_true")
    ap.add_argument("--smoothing", default=None, choices=SMOOTHERS)
    ap.add_argument(
        "--one-euro",
        default=None,
        metavar="MIN_CUTOFF,BETA",
        help="One Euro parameters (Hz, per face width per second)",
    )
    ap.add_argument("--half-gaussian", type=float, default=None, metavar="SIGMA", help="frames")
    ap.add_argument("--population", type=int, default=0, metavar="N", help="calibrate N population faces")
    ap.add_argument("--population-seed", type=int, default=1)
    ap.add_argument("--population-size", default="640x480", metavar="WxH")
    ap.add_argument("--realface", metavar="DIR", help="track and score every clip of a real-face folder")
    ap.add_argument("--rectification", default=None, choices=RECTIFICATIONS)
    ap.add_argument(
        "--pose-study",
        action="store_true",
        help="head pose with and without its temporal filter: RMS error, jitter and lag",
    )
    ap.add_argument(
        "--no-refine",
        action="store_true",
        help="keep the average head model (no refinement from head motion)",
    )
    ap.add_argument(
        "--true-camera",
        action="store_true",
        help="give the synthetic camera's "
        "intrinsics as a calibrated camera (default: focal length = image width)",
    )
    a = ap.parse_args(argv)
    explicit = any(x == "--scenarios" or x.startswith("--scenarios=") for x in (argv or sys.argv[1:]))
    if a.population or a.realface:
        if a.population:
            population_report(a.population, a.population_seed, a.population_size)
        if a.realface:
            realface_report(Path(a.realface))
        if not explicit:
            return 0
    print(
        "| scenario | tracked | marker err mean px | p95 px | label swaps | frames to recover "
        "| params RMS | floor RMS | ratio | pose RMS yaw/pitch/roll deg | ms/frame |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    study, pose_study = {}, {}
    biases = {}
    for name in a.scenarios.split(","):
        seed = a.seed + HELD_OUT_SEED if name in HELD_OUT else a.seed
        perf = SyntheticPerformer(name, seed=seed, n_frames=a.frames)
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
        pipes = {s: Pipeline(TrackerConfig(**{**base.__dict__, "smoothing": s}), fps=perf.fps) for s in names}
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
        biases[name] = scores[base.smoothing].bias()
        if a.smoothing_study:
            study[name] = {
                s: smoothing_figures(scores[s].out, scores[s].truth) for s in names if s in SMOOTHERS
            }
        if a.pose_study:
            pose_study[name] = {
                k: pose_figures(scores[k].pose_out, scores[k].pose_truth)
                for k in ("raw pose", base.smoothing)
            }
    print()
    print("Bias: mean signed error x/y px per marker (brow beads m2-m7)")
    print()
    print("| scenario | " + " | ".join(f"m{k}" for k in range(14)) + " | brows max abs x / y |")
    print("|---|" + "---|" * 15)
    for name, b in biases.items():
        brow = np.abs(b[2:8])
        print(
            f"| {name} | "
            + " | ".join(f"{x:+.2f}/{y:+.2f}" for x, y in b)
            + f" | {np.nanmax(brow[:, 0]):.3f} / {np.nanmax(brow[:, 1]):.3f} |"
        )
    if pose_study:
        print()
        print("| scenario | head pose | RMS yaw/pitch/roll deg | jitter yaw/pitch/roll deg | lag frames |")
        print("|---|---|---|---|---|")
        for name, figs in pose_study.items():
            for k, (rms, jit, lag) in figs.items():
                label = "unfiltered" if k == "raw pose" else "filtered (default)"
                print(
                    f"| {name} | {label} | {'/'.join(f'{v:.2f}' for v in rms)} "
                    f"| {'/'.join(f'{v:.3f}' for v in jit)} | {lag:.1f} |"
                )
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
