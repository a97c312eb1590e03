#!/usr/bin/env python3
"""The eyes' figures: blinks, winks, openness and gaze, on real clips and on the synthetic performer.

    scripts/eval_eyes.py [--realface DIR] [--synthetic SCENARIOS] [--frames N] [--seed S]
        [--array] [--jsonl-dir DIR]

--realface DIR tracks every clip of DIR/eyes (NAME.avi, NAME.toml, NAME.eyes.json) as
``tracker-server track --jsonl`` does (the same Pipeline and the same JSONL records)
and scores each with the folder's own DIR/score_eyes.py: blink recall and
precision, winks on the wrong eye, two-eye blinks read as one eye's, per-eye
openness MAE, gaze error in half eye widths against a constant [0, 0], the
correlation of the two eyes' mean x, and the share of face frames with both eyes
measured; and how often the gaze's move since calibration reads the truth's
direction (left, centre or right; up or down). --jsonl-dir keeps the JSONL files.

--synthetic SCENARIOS (comma-separated; default: blinks,blinks_hard,glasses) tracks the
synthetic performer, whose eyes blink, wink and look around with exact truth
(tracker_server/synthetic/eyes.py), and scores it with the same definitions
(tracker_server/synthetic/eye_score.py), plus the gaze error in degrees.

--array uses the array version (no compiled kernels).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tracker_server.cli.track import record
from tracker_server.config import TrackerConfig, load_config
from tracker_server.pipeline import Pipeline

SIDES = ("right", "left")


def load_scorer(path: Path):
    spec = importlib.util.spec_from_file_location("score_eyes", path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"eval_eyes: cannot load the scorer {path}")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _truth_side(v: float) -> int | None:
    """Left (-1), centre (0) or right (1) for an iris move of the truth: beyond 0.15 either
    way, or within 0.05 (between them: not counted)."""
    return -1 if v < -0.15 else 1 if v > 0.15 else 0 if abs(v) < 0.05 else None


def directions(rows, truth_frames) -> tuple[str, str]:
    """How often the gaze reads the truth's direction, from the iris's move since the first
    frame both see it (the calibration's): across, left, centre or right (the truth's
    classes by :func:`_truth_side`, the measurement's split at +-0.1), and up or down (the
    truth's moves beyond 0.08, the measurement's sign). 'agreed/counted' each."""
    base: dict[str, tuple] = {}
    hits = {"x": [0, 0], "y": [0, 0]}
    for r, f in zip(rows, truth_frames):
        e = r.get("eyes") or {}
        for side in SIDES:
            mine = (e.get(side) or {}).get("iris")
            theirs = (f.get("iris") or {}).get(side) if f.get("face") else None
            if mine is None or theirs is None:
                continue
            if side not in base:
                base[side] = (mine, theirs)
                continue
            m0, t0 = base[side]
            dx, tx = mine[0] - m0[0], theirs[0] - t0[0]
            want = _truth_side(tx)
            if want is not None:
                hits["x"][1] += 1
                hits["x"][0] += int((-1 if dx < -0.1 else 1 if dx > 0.1 else 0) == want)
            dy, ty = mine[1] - m0[1], theirs[1] - t0[1]
            if abs(ty) > 0.08:
                hits["y"][1] += 1
                hits["y"][0] += int(dy * ty > 0)
    out = [f"{a}/{n} ({100 * a / n:.0f} %)" if n else "-" for a, n in (hits["x"], hits["y"])]
    return out[0], out[1]


def summary(name: str, s: dict, extra: str = "") -> str:
    b, w, g, mae = s["blink"], s["wink"], s["gaze"], s["openness_mae"]

    def f(v, fmt=".3f"):
        return "-" if v is None else format(v, fmt)

    return (
        f"| {name} | {b['matched']}/{b['truth_events']} ({f(b['recall'], '.0%')}) | "
        f"{b['detected_events'] - b['ignored_on_partial']} ({f(b['precision'], '.0%')}) | "
        f"{w['correct_eye']}/{w['truth_one_eye_events']}, wrong eye {w['wrong_eye']} | {s['false_winks']} | "
        f"{f(mae['right'])} / {f(mae['left'])} | {f(g['err_mean']['both'])} ({f(g['zero_err_mean'])}) | "
        f"{f(g.get('x_corr'), '.2f')} | {100 * s['measured_frac']:.1f} % |{extra}"
    )


HEADER = (
    "| clip | blinks found | detections (precision) | one-eye closures on their eye | two-eye blinks read "
    "as one eye | openness MAE right / left | gaze error, half widths (a constant [0, 0]) | x corr "
    "| eyes measured | left/centre/right agree | up/down agree |"
)


def track_clip(clip: Path, config: TrackerConfig, out: Path, compiled: bool | None) -> float:
    """Track ``clip`` into the JSONL ``out``; the median ms a frame."""
    import cv2

    cap = cv2.VideoCapture(str(clip))
    fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
    pipe = Pipeline(config, session_id=b"evaleyes", fps=fps, compiled=compiled)
    times = []
    with open(out, "w") as fh:
        i = 0
        while True:
            ok, img = cap.read()
            if not ok:
                break
            t0 = time.process_time()
            r = pipe.process(img, round(i * 1e6 / fps))
            times.append(time.process_time() - t0)
            fh.write(json.dumps(record(r), separators=(",", ":")) + "\n")
            i += 1
    cap.release()
    if pipe.eyes is None and pipe.calibration is not None:
        print(f"  {clip.name}: eyes not measured: {pipe.eyes_reason}", file=sys.stderr)
    return 1e3 * float(np.median(times)) if times else float("nan")


def realface(folder: Path, compiled: bool | None, keep: Path | None) -> None:
    scorer = load_scorer(folder / "score_eyes.py")
    clips = sorted((folder / "eyes").glob("*.avi"))
    print(f"real clips: {folder / 'eyes'} (scored by {folder / 'score_eyes.py'})\n")
    print(HEADER)
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        where = keep or Path(tmp)
        for clip in clips:
            out = where / f"{clip.stem}.jsonl"
            track_clip(clip, load_config(clip.with_suffix(".toml")), out, compiled)
            with np.errstate(invalid="ignore"):
                s = scorer.score(out, clip.with_suffix(".eyes.json"))
            rows = [json.loads(line) for line in out.read_text().splitlines()]
            across, vertical = directions(
                rows, json.loads(clip.with_suffix(".eyes.json").read_text())["frames"]
            )
            print(summary(clip.stem, s, f" {across} | {vertical} |"), flush=True)
    print()


def synthetic(
    names: list[str], frames: int | None, seed: int, compiled: bool | None, keep: Path | None
) -> None:
    from tracker_server.synthetic import eye_score
    from tracker_server.synthetic.performer import SyntheticPerformer

    print("synthetic performer (truth: tracker_server/synthetic/eyes.py; scored by synthetic/eye_score.py)\n")
    print(HEADER + " gaze error deg, yaw / pitch RMS |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in names:
        perf = SyntheticPerformer(name, seed=seed, n_frames=frames)
        pipe = Pipeline(
            TrackerConfig().with_colour(perf.hsv_low, perf.hsv_high),
            session_id=b"evaleyes",
            fps=perf.fps,
            compiled=compiled,
        )
        rows, deg = [], []
        for f in perf:
            rec = record(pipe.process(f.image, f.t_us))
            rows.append(rec)
            e = rec["eyes"]
            for k, side in enumerate(SIDES):
                if e and e[side] and e[side]["gaze"] and f.eyes is not None and f.eyes[k].iris is not None:
                    deg.append(np.subtract(e[side]["gaze"], f.eyes[k].gaze))
        truth = perf.eyes_truth()
        if keep is not None:
            (keep / f"{name}.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
            (keep / f"{name}.eyes.json").write_text(json.dumps(truth))
        s = eye_score.score(rows, truth)
        d = np.array(deg) if deg else np.full((1, 2), np.nan)
        rms = np.sqrt(np.nanmean(d**2, axis=0))
        across, vertical = directions(rows, truth["frames"])
        print(summary(name, s, f" {across} | {vertical} | {rms[0]:.1f} / {rms[1]:.1f} |"), flush=True)
    print()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--realface", metavar="DIR", help="the real-face folder (with eyes/ and score_eyes.py)")
    ap.add_argument("--synthetic", default=None, metavar="SCENARIOS")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--array", action="store_true", help="the array version, no compiled kernels")
    ap.add_argument("--jsonl-dir", metavar="DIR", help="keep the JSONL outputs there")
    a = ap.parse_args(argv)
    compiled = False if a.array else None
    keep = Path(a.jsonl_dir) if a.jsonl_dir else None
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
    if a.realface:
        realface(Path(a.realface), compiled, keep)
    if a.synthetic is not None or not a.realface:
        names = (a.synthetic or "blinks,blinks_hard,glasses").split(",")
        synthetic(names, a.frames, a.seed, compiled, keep)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
