#!/usr/bin/env python3
"""Does the head pose follow the eyes? The tracker's yaw and pitch against where the irises point.

    scripts/pose_against_gaze.py OUT.jsonl NAME.rigidpose.json NAME.eyes.json

For clips where a performer looks around with the head nearly still, a pose that moves
with the gaze is reading the eyes as a turn. Over the frames that have a tracked head
pose, a rigid reference (NAME.rigidpose.json: [yaw, pitch, roll] degrees per frame, null
without a face) and both irises measured (NAME.eyes.json's ``iris`` of each eye, x to the
image right and y down in half eye widths), it prints per axis (yaw with the irises' mean
x, pitch with their mean y): the correlation of the tracker's angle with the gaze, the
reference's with the gaze, and the least-squares split of the tracker's angle into
``k_ref * reference + k_gaze * gaze + c`` (k_gaze in degrees per half eye width; the
reference's sign may differ from the tracker's, as its k_ref's sign then shows).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from facecast_devtools.pose_reference import add_pose_arguments, pose_pairs


def split(ours, ref, gaze) -> dict:
    """``ours``, ``ref`` (n,) degrees and ``gaze`` (n,) of the same frames: the figures of
    one axis."""
    e, r, g = (np.asarray(v, float) for v in (ours, ref, gaze))

    def corr(a, b):
        return float(np.corrcoef(a, b)[0, 1]) if a.std() > 1e-9 and b.std() > 1e-9 else 0.0

    k = np.linalg.lstsq(np.c_[r, g, np.ones(len(e))], e, rcond=None)[0]
    return {
        "corr_ours_gaze": round(corr(e, g), 2),
        "corr_ref_gaze": round(corr(r, g), 2),
        "k_ref": round(float(k[0]), 2),
        "k_gaze_deg": round(float(k[1]), 2),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_pose_arguments(ap)
    ap.add_argument("eyes", help="NAME.eyes.json, the irises per frame")
    a = ap.parse_args(argv)
    try:
        irises = {f["frame"]: f.get("iris") for f in json.load(open(a.eyes))["frames"]}
        rows = []
        for i, hp, ref in pose_pairs(a.jsonl, a.rigidpose):
            iris = irises.get(i) or {}
            right, left = iris.get("right"), iris.get("left")
            if right is None or left is None:
                continue
            gx, gy = 0.5 * (right[0] + left[0]), 0.5 * (right[1] + left[1])
            rows.append((hp["yaw"], ref[0], gx, hp["pitch"], ref[1], gy))
    except (OSError, ValueError, KeyError, TypeError, IndexError, AttributeError) as e:
        print(f"pose_against_gaze: cannot read the inputs ({e}); give a track --jsonl output, "
              "a rigidpose.json and an eyes.json of the same clip", file=sys.stderr)  # fmt: skip
        return 2
    if len(rows) < 3:
        print(
            "pose_against_gaze: fewer than 3 frames have a pose, a reference and both irises", file=sys.stderr
        )
        return 2
    t = np.array(rows)
    out = {
        "frames": len(t),
        "yaw": split(t[:, 0], t[:, 1], t[:, 2]),
        "pitch": split(t[:, 3], t[:, 4], t[:, 5]),
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
