#!/usr/bin/env python3
"""Accuracy of the tracker on the synthetic performer, against its exact ground truth.

    scripts/eval_tracker.py [--frames N] [--scenarios calm,turns,hard,colour,brows,hard_brows]
        [--seed S] [--smoothing-study] [--one-euro MIN_CUTOFF,BETA] [--half-gaussian SIGMA]
        [--fixed-colour | --auto-colour]
        [--population N [--population-seed S] [--population-size WxH] [--warm]]
        [--realface DIR [--clips GLOB,...] [--config with|without|both]] [--jpeg Q]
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
reasons counted). With --warm the same faces are also calibrated in a warm
scene (lipstick, red hair and clothes, dim and warm light: population.Look),
once wearing their green or blue beads and once red or orange ones, each
through the Pipeline's whole colour policy, with the colour's config and
without one (the colour learned), the counts also by skin tone.

--realface DIR tracks every clip of a real-face folder (NAME.avi, NAME.toml,
NAME.truth.json, and DIR/score.py to score them; --clips picks some by glob)
with its colour config (--config without: no config, the colour learned, as
`track` does without --config; both: each clip both ways), and reports the
folder's scores plus whether the calibration frame's labels are all right.
Either alone skips the synthetic scenarios unless --scenarios is given.

--jpeg Q adds a row for every population and real-clip row with each frame
first through JPEG at quality Q with 4:2:0 chroma subsampling (what a webcam's
Motion JPEG sends).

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


def jpeg(img, quality):
    """``img`` through JPEG at ``quality`` with 4:2:0 chroma subsampling (a webcam's MJPEG)."""
    import cv2

    params = [
        cv2.IMWRITE_JPEG_QUALITY,
        int(quality),
        cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
        cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420,
    ]
    ok, buf = cv2.imencode(".jpg", img, params)
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def labels_right(markers, truth) -> bool:
    """Every marker nearer its own true bead than half the closest spacing of two beads."""
    gt = np.asarray(truth, float)
    spacing = np.linalg.norm(gt[:, None] - gt[None], axis=2) + np.eye(len(gt)) * 1e9
    err = np.linalg.norm(np.asarray(markers, float) - gt, axis=1)
    return bool((err < 0.5 * spacing.min(1)).all())


def pipeline_calibration(img, config):
    """One frame through a fresh Pipeline's calibration: (markers (14, 2) or None, reason);
    an exception (which would stop a daemon) is a refusal whose reason starts "crashed"."""
    try:
        r = Pipeline(config, session_id=b"populatn").process(img, 0)
    except Exception as e:  # counted, not hidden: see _reason_kind
        return None, f"crashed: {type(e).__name__}: {e}"
    return (r.markers if r.status == "calibrated" else None), r.reason


class Tally:
    """Right, wrong and refused calibrations, with the refusals' kinds, overall and by key."""

    def __init__(self):
        from collections import Counter

        self.all = Counter()
        self.reasons = Counter()
        self.by = {}

    def add(self, outcome, reason="", keys=()):
        from collections import Counter

        self.all[outcome] += 1
        if outcome == "refused":
            self.reasons[_reason_kind(reason)] += 1
        for key in keys:
            self.by.setdefault(key, Counter())[outcome] += 1

    def row(self, name):
        n = sum(self.all.values())
        c = self.all
        why = ", ".join(f"{r} {v}" for r, v in self.reasons.most_common()) or "-"
        return (
            f"| {name} | {n} | {c['right']} ({100 * c['right'] / max(1, n):.1f} %) | {c['wrong']} | "
            f"{c['refused']} | {why} |"
        )


def population_report(n, seed, size_text, warm=False, quality=None):
    """Calibration over ``n`` population faces: labeller alone, and rendered frames; with
    ``warm`` the same faces in a warm scene through the Pipeline, green or blue beads
    against red or orange ones; with ``quality`` every rendered row also through JPEG."""
    from tracker_server.synthetic.population import SKIN_TONES, face
    from tracker_server.vision.calibration import CalibrationFailed, calibrate
    from tracker_server.vision.labelling import label_face, population_model
    from tracker_server.vision.segmentation import ColourBounds

    w, h = (int(v) for v in size_text.lower().split("x"))
    population_model()  # learned once, not timed
    codecs = [("", None)] + ([(f", JPEG q{quality} 4:2:0", quality)] if quality else [])
    rows = {"labeller (true centres + distractors)": Tally()}
    for tag, _ in codecs:
        rows[f"rendered {w}x{h}{tag}"] = Tally()
    variants = []
    if warm:
        for beads in ("green or blue", "red or orange"):
            for cfg in ("config", "no config"):
                for tag, q in codecs:
                    variants.append((beads, cfg, q, f"warm scene, {beads} beads, {cfg}{tag}"))
                    rows[variants[-1][3]] = Tally()
    times, warm_times = [], []
    lab_key = next(iter(rows))
    for i in range(n):
        f = face(i, seed, (w, h))
        pts, truth = f.points()
        lab = label_face(pts)
        if lab.confident:
            rows[lab_key].add("right" if np.array_equal(lab.index, truth) else "wrong")
        else:
            rows[lab_key].add("refused", lab.reason)
        rendered = f.render()
        for tag, q in codecs:
            img = rendered if q is None else jpeg(rendered, q)
            t0 = time.process_time()
            try:
                cal = calibrate(img, ColourBounds(f.hsv_low, f.hsv_high))
                rows[f"rendered {w}x{h}{tag}"].add(
                    "right" if labels_right(cal.neutral, f.markers) else "wrong"
                )
            except CalibrationFailed as e:
                rows[f"rendered {w}x{h}{tag}"].add("refused", str(e))
            except Exception as e:  # a crash is counted as one
                rows[f"rendered {w}x{h}{tag}"].add("refused", f"crashed: {type(e).__name__}")
            if q is None:
                times.append(time.process_time() - t0)
        if not warm:
            continue
        hot = face(i, seed, (w, h), warm=True)
        scenes = {"red or orange": hot, "green or blue": hot.with_colour(f.colour)}
        images = {k: v.render() for k, v in scenes.items()}
        for beads, cfg, q, name in variants:
            sf = scenes[beads]
            img = images[beads] if q is None else jpeg(images[beads], q)
            config = (
                TrackerConfig(hsv_low=sf.hsv_low, hsv_high=sf.hsv_high)
                if cfg == "config"
                else TrackerConfig(auto_colour=True)
            )
            t0 = time.process_time()
            markers, reason = pipeline_calibration(img, config)
            warm_times.append(time.process_time() - t0)
            outcome = (
                "refused" if markers is None else "right" if labels_right(markers, sf.markers) else "wrong"
            )
            keys = [("tone", sf.tone)] + [("scene", k) for k in _scene_features(sf)]
            rows[name].add(outcome, reason, keys)
    print(
        f"population: {n} faces, seed {seed} (proportions, pose +/-20 yaw/pitch +/-30 roll, "
        "off-site beads, expressive neutral, skin tones, distractors, second faces)"
    )
    print("| calibration | faces | right | wrong | refused | refusals |")
    print("|---|---|---|---|---|---|")
    for k, tally in rows.items():
        print(tally.row(k))
    t = np.array(times) * 1e3
    print(
        f"calibration CPU ms per rendered frame: median {np.median(t):.1f}, p95 "
        f"{np.percentile(t, 95):.1f}, max {t.max():.1f}"
    )
    if warm:
        t = np.array(warm_times) * 1e3
        print(
            f"warm scene, Pipeline calibration CPU ms per frame: median {np.median(t):.1f}, p95 "
            f"{np.percentile(t, 95):.1f}, max {t.max():.1f}"
        )
        print()
        print("right / wrong / refused by skin tone (0 palest .. 5 darkest) and by what is in the scene:")
        print()
        keys = [("tone", k) for k in range(len(SKIN_TONES))] + [("scene", s) for s in SCENE_FEATURES]
        warm_rows = [name for *_, name in variants]
        print("| | " + " | ".join(warm_rows) + " |")
        print("|---|" + "---|" * len(warm_rows))
        for key in keys:
            cells = []
            for name in warm_rows:
                c = rows[name].by.get(key)
                cells.append("-" if not c else f"{c['right']} / {c['wrong']} / {c['refused']}")
            label = f"skin tone {key[1]}" if key[0] == "tone" else key[1]
            print(f"| {label} | " + " | ".join(cells) + " |")
    print()


SCENE_FEATURES = (
    "natural lips",
    "tinted lips",
    "lipstick",
    "lipstick of the beads' colour",
    "red hair",
    "curls",
    "fringe",
    "red clothes",
    "dotted shirt",
    "rosy cheeks",
    "dim light",
    "warm light",
    "side light",
)


def _scene_features(f):
    """Which of :data:`SCENE_FEATURES` a warm-scene face has."""
    look = f.look
    out = [f"{look.lips} lips" if look.lips != "lipstick" else "lipstick"]
    if look.lips == "lipstick" and look.lip_matches_beads:
        out.append("lipstick of the beads' colour")
    if look.red_hair:
        out.append("red hair")
    if look.curls:
        out.append("curls")
    if look.fringe > 0:
        out.append("fringe")
    if look.red_shirt:
        out.append("red clothes")
    if look.shirt_dots is not None:
        out.append("dotted shirt")
    if look.blush > 0:
        out.append("rosy cheeks")
    if look.gain < 0.75:
        out.append("dim light")
    if look.tint[0] < 1.0:
        out.append("warm light")
    if look.side > 0:
        out.append("side light")
    return out


def _reason_kind(reason):
    for key, name in (
        ("crashed", "CRASHED"),
        ("cannot be told", "colour indistinct"),
        ("proportions", "shape"),
        ("found", "beads missing"),
        ("ambiguous", "ambiguous"),
        ("not where", "outlier"),
        ("order", "order"),
        ("not on a face", "no face"),
        ("among the beads", "crowded"),
        ("tilted", "roll"),
        ("turned", "turned"),
    ):
        if key in reason:
            return name
    return "other"


def realface_report(folder: Path, clips_glob=None, configs=("with",), quality=None):
    """Track and score every clip of a real-face folder with its own scorer: with the clip's
    colour config and/or without one (the colour learned), and with ``quality`` also
    through JPEG 4:2:0; a summary counts the calibrations right, wrong and refused."""
    import importlib.util
    import json
    import tempfile
    from collections import Counter

    import cv2

    from tracker_server.cli.track import record
    from tracker_server.config import load_config

    spec = importlib.util.spec_from_file_location("realface_score", folder / "score.py")
    scorer = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scorer)
    if clips_glob:
        clips = sorted({c for g in clips_glob.split(",") for c in folder.glob(g.strip())})
    else:
        clips = sorted(folder.glob("*.avi")) + sorted(folder.glob("*/*.avi"))
    variants = [(c, q) for c in configs for q in [None] + ([quality] if quality else [])]
    many = len(variants) > 1
    print(f"real faces: {folder}")
    print(
        "| clip | "
        + ("config | frames | " if many else "frames | ")
        + "first face | first calibrated | labels at calibration | tracked "
        "| marker err mean px | p95 px | swaps | phantom frames | calibration CPU ms |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|" + ("---|" if many else ""))
    never = []
    summary = {v: Counter() for v in variants}
    with tempfile.TemporaryDirectory() as tmp:
        for clip in clips:
            truth_path = clip.with_suffix(".truth.json")
            truth = json.loads(truth_path.read_text())
            frames = truth["frames"]
            first_face = next((i for i, f in enumerate(frames) if any(f["visible"])), None)
            for cfg, q in variants:
                config = (
                    load_config(clip.with_suffix(".toml"))
                    if cfg == "with"
                    else TrackerConfig(auto_colour=True)
                )
                pipe = Pipeline(config, session_id=b"realface")
                out = Path(tmp) / (clip.stem + ".jsonl")
                cap = cv2.VideoCapture(str(clip))
                labels, cal_ms, i, last_reason = "-", float("nan"), 0, ""
                with open(out, "w") as fh:
                    while True:
                        ok, img = cap.read()
                        if not ok:
                            break
                        if q is not None:
                            img = jpeg(img, q)
                        t0 = time.process_time()
                        try:
                            r = pipe.process(img, round(i * 1e6 / 30))
                        except Exception as e:  # a crash ends the clip, and is said
                            last_reason = f"crashed: {type(e).__name__}: {e}"
                            break
                        dt = time.process_time() - t0
                        if r.status == "calibrated":
                            cal_ms = dt * 1e3
                            gt = np.array(frames[i]["markers"], float)
                            sp = np.linalg.norm(gt[:, None] - gt[None], axis=2) + np.eye(14) * 1e9
                            err = np.linalg.norm(r.markers - gt, axis=1)
                            ok_all = bool(all(frames[i]["visible"]) and (err < 0.5 * sp.min(1)).all())
                            labels = (
                                "all right" if ok_all else f"WRONG ({int((err >= 0.5 * sp.min(1)).sum())})"
                            )
                        if r.status == "searching" and pipe.calibration is None:
                            last_reason = r.reason
                        fh.write(json.dumps(record(r), separators=(",", ":")) + "\n")
                        i += 1
                cap.release()
                with np.errstate(invalid="ignore"):
                    s = scorer.score(out, truth_path)
                name = str(clip.relative_to(folder))
                how = ("config" if cfg == "with" else "no config") + (
                    "" if q is None else f", JPEG q{q} 4:2:0"
                )
                if s["first_calibrated_frame"] is None:
                    never.append(f"- {name}" + (f" ({how})" if many else "") + f": {last_reason}")
                    summary[(cfg, q)]["refused"] += 1
                else:
                    summary[(cfg, q)]["right" if labels == "all right" else "wrong"] += 1
                print(
                    f"| {name} | " + (f"{how} | " if many else "") + f"{s['frames']} | {first_face} | "
                    f"{s['first_calibrated_frame']} | {labels} "
                    f"| {100 * s['tracked_frac']:.1f} % | {s['marker_err_mean_px']:.2f} | "
                    f"{s['marker_err_p95_px']:.2f} | {s['label_swaps']} | {s['phantom_frames']} | {cal_ms:.1f} |",
                    flush=True,
                )
    if never:
        print("\nnever calibrated (the last thing the tracker said it was waiting for):")
        print("\n".join(never))
    if many:
        print("\n| config | clips | calibrated right | calibrated wrong | refused |")
        print("|---|---|---|---|---|")
        for (cfg, q), c in summary.items():
            how = ("config" if cfg == "with" else "no config") + ("" if q is None else f", JPEG q{q} 4:2:0")
            print(f"| {how} | {sum(c.values())} | {c['right']} | {c['wrong']} | {c['refused']} |")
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
    ap.add_argument(
        "--warm", action="store_true", help="also the population in a warm scene, warm against green beads"
    )
    ap.add_argument("--realface", metavar="DIR", help="track and score every clip of a real-face folder")
    ap.add_argument("--clips", metavar="GLOB,...", help="only these clips of the real-face folder")
    ap.add_argument(
        "--config",
        default="with",
        choices=("with", "without", "both"),
        help="real clips with their colour config, without (the colour learned), or both",
    )
    ap.add_argument(
        "--jpeg", type=int, default=None, metavar="Q", help="also through JPEG at quality Q, 4:2:0"
    )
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
            population_report(a.population, a.population_seed, a.population_size, a.warm, a.jpeg)
        if a.realface:
            configs = ("with", "without") if a.config == "both" else (a.config,)
            realface_report(Path(a.realface), a.clips, configs, a.jpeg)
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
