#!/usr/bin/env python3
"""The head model on true bead positions: how well the average and the refined head explain them.

    scripts/head_model_on_truth.py NAME.truth.json [--size W,H]

For clips whose bead positions are known exactly (a truth file as the real-face
development set has: ``neutral_px`` and per-frame ``markers``/``visible``),
fits the average head to the neutral positions, tracks the head pose from the
true reference beads of every frame where all beads are visible, and refines
the model as the tracker does. Prints, for the average head alone and refined,
the reference beads' reprojection RMS (px; four beads, six degrees of freedom:
two numbers a frame that a wrong shape cannot explain), the range of the
angles, and the reference depths relative to their mean (mm; positive is
further from the camera). There is no head-pose truth in such files; this only
shows whether the shape learned fits the motion seen.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from protocol.layout import REFERENCE
from tracker_server.vision.head_model import Camera, fit_average
from tracker_server.vision.head_pose import ModelPose
from tracker_server.vision.model_refinement import Refiner

REF = list(REFERENCE)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("truth")
    ap.add_argument("--size", default="960,540", help="image width,height (px) of the clip")
    a = ap.parse_args(argv)
    try:
        doc = json.loads(Path(a.truth).read_text())
        neutral = np.array(doc["neutral_px"], float)
        frames = [np.array(f["markers"], float) for f in doc["frames"] if all(f["visible"])]
        size = tuple(int(v) for v in a.size.split(","))
    except (OSError, ValueError, KeyError, TypeError) as e:
        print(f"head_model_on_truth: cannot read {a.truth}: {e}", file=sys.stderr)
        return 2
    print(f"{a.truth}: {len(frames)} frames with every bead visible")
    for refine in (False, True):
        model = fit_average(neutral, Camera.default(size))
        pose = ModelPose(model)
        ref = Refiner(model) if refine else None
        rms, ang = [], []
        for m in frames:
            R, t, e = pose.estimate(m[REF], iterations=3)
            rms.append(e)
            hp = pose.head_pose(R, t)
            ang.append((hp.yaw, hp.pitch, hp.roll))
            if ref is not None:
                new = ref.add(m, np.zeros(len(m), bool), pose.R, pose.tvec)
                if new is not None:
                    model = new
                    pose.set_model(new)
        ang = np.array(ang)
        d = model.depth[REF] - model.depth[REF].mean()
        print(
            f"  {'refined' if refine else 'average'}: reprojection RMS {np.sqrt(np.mean(np.square(rms))):.3f} px; "
            f"yaw {ang[:, 0].min():.1f}..{ang[:, 0].max():.1f}, pitch {ang[:, 1].min():.1f}..{ang[:, 1].max():.1f}, "
            f"roll {ang[:, 2].min():.1f}..{ang[:, 2].max():.1f} deg; reference depths m0 m1 m8 m9 "
            f"{' '.join(f'{v:+.1f}' for v in d)} mm"
            + (f"; {ref.solves} solves, focal x{ref.focal_scale:.2f}" if ref else "")
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
