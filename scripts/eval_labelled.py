#!/usr/bin/env python3
"""Tracking accuracy on real clips with the calibration's labels given by hand.

    scripts/eval_labelled.py CLIP.avi [CLIP.avi ...] --score SCORE.py [--out DIR]
        [--centres colour|threshold] [--no-config]

Each clip needs CLIP.truth.json beside it (``neutral_px``: the 14 true bead
centres on the first frame with a face) and, unless --no-config, CLIP.toml (its
bead colour). The tracker runs as ``tracker-server track`` does, except that
calibration does not label the beads itself: on the first frame with a face,
each marker takes the bead candidate nearest its true neutral position (within
a third of the distance to the nearest other marker, else the frame fails). So
the figures measure search, centres, labelling from frame to frame, colour
learning and rejection, not the calibration's own labelling. The JSONL output
is scored with the given score.py (the development set's scorer), one row per clip.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from tracker_server.cli.track import record
from tracker_server.config import CENTRES, TrackerConfig, load_config
from tracker_server.pipeline import Pipeline
from tracker_server.vision.calibration import Calibration, CalibrationFailed, search_image


class LabelledPipeline(Pipeline):
    """A Pipeline whose calibration labels are the candidates nearest given positions."""

    def __init__(self, config, neutral_px, first_frame, **kw):
        super().__init__(config, **kw)
        self.truth = np.asarray(neutral_px, float)
        self.first_frame = first_frame

    def process(self, image_bgr, t_us):
        if self.cal is None and self.index < self.first_frame:
            self.index += 1  # no face yet: nothing to calibrate on
            return self._result(self.index - 1, "searching", reason="no face in view")
        return super().process(image_bgr, t_us)

    def _label(self, img, bounds, blobs=None):
        cands = search_image(img, bounds) if blobs is None else blobs
        t = self.truth
        spacing = np.linalg.norm(t[:, None] - t[None], axis=2) + np.eye(len(t)) * 1e9
        if len(cands) == 0:
            raise CalibrationFailed("no bead candidates")
        d = np.linalg.norm(t[:, None] - cands.centre[None], axis=2)
        idx = d.argmin(axis=1)
        ok = d[np.arange(len(t)), idx] <= spacing.min(axis=1) / 3
        if not ok.all() or len(set(idx.tolist())) < len(t):
            err = CalibrationFailed(f"no candidate near markers {np.flatnonzero(~ok).tolist()}")
            err.partial = (cands.centre[idx[ok]], cands.size()[idx[ok]].astype(float))
            raise err
        return Calibration.of_blobs(cands.take(idx))


def run_clip(video: Path, out: Path, centres: str, use_config: bool) -> Path:
    truth = json.loads(video.with_suffix(".truth.json").read_text())
    toml = video.with_suffix(".toml")
    config = load_config(toml) if use_config and toml.exists() else TrackerConfig(auto_colour=True)
    config.centres = centres
    first = next(i for i, f in enumerate(truth["frames"]) if any(f["visible"]))
    cap = cv2.VideoCapture(str(video))
    fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
    pipe = LabelledPipeline(config, truth["neutral_px"], first, fps=fps)
    jsonl = out / (video.stem + ".jsonl")
    with open(jsonl, "w") as f:
        n = 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            r = pipe.process(frame, round(n * 1e6 / fps))
            f.write(json.dumps(record(r), separators=(",", ":")) + "\n")
            n += 1
    cap.release()
    return jsonl


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("clips", nargs="+", type=Path)
    ap.add_argument("--score", required=True, type=Path, help="the scorer (score.py OUT.jsonl TRUTH.json)")
    ap.add_argument("--out", type=Path, default=None, help="keep the JSONL files here")
    ap.add_argument("--centres", default="colour", choices=CENTRES)
    ap.add_argument("--no-config", action="store_true", help="ignore CLIP.toml: default colour, learned")
    a = ap.parse_args(argv)
    tmp = None
    out = a.out
    if out is None:
        tmp = tempfile.TemporaryDirectory()
        out = Path(tmp.name)
    out.mkdir(parents=True, exist_ok=True)
    keys = ("tracked_frac", "marker_err_mean_px", "marker_err_p95_px", "label_swaps", "phantom_frames")
    print("| clip | tracked | marker err mean px | p95 px | label swaps | phantom frames |")
    print("|---|---|---|---|---|---|")
    errs = []
    for clip in a.clips:
        jsonl = run_clip(clip, out, a.centres, not a.no_config)
        res = subprocess.run(
            [sys.executable, str(a.score), str(jsonl), str(clip.with_suffix(".truth.json"))],
            capture_output=True,
            text=True,
        )
        if res.returncode != 0:
            print(f"| {clip.stem} | scorer failed: {res.stderr.strip().splitlines()[-1:]} |")
            continue
        s = json.loads(res.stdout)
        if s["tracked_frac"] > 0:
            errs.append(s["marker_err_mean_px"])
        print(
            f"| {clip.stem} | {100 * s[keys[0]]:.1f} % | {s[keys[1]]:.3f} | {s[keys[2]]:.3f} | {s[keys[3]]} "
            f"| {s[keys[4]]} |",
            flush=True,
        )
    if errs:
        print(
            f"\nmean of the tracked clips' mean marker errors: {np.mean(errs):.3f} px "
            f"({len(errs)} of {len(a.clips)} clips tracked)"
        )
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
