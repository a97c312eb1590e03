#!/usr/bin/env python3
"""Cut the real eye test fixtures in tests/data/ from a real-face development folder.

    scripts/make_eye_fixtures.py REALFACE_DIR

Four frames of each clip of REALFACE_DIR/eyes (open, shut, looking aside, one eye
shut), cropped to the band from the forehead beads to below the cheekbone beads,
written losslessly (FFV1 AVI, checked by decoding), with the bead ground truth
shifted by the crop and the eyes' truth (openness, iris) of those frames. Only
needed to remake the fixtures; the tests read tests/data alone.
"""

import json
import os
import sys
from pathlib import Path

import cv2
import numpy as np
from make_realface_fixtures import read_frames

R = sys.argv[1].rstrip("/") + "/eyes/" if len(sys.argv) > 1 else sys.exit(__doc__)
OUT = Path(__file__).resolve().parent.parent / "tests" / "data"

CLIPS = {
    "eyes_looks_blue": [0, 45, 36, 66],  # open, looking to the image right, to the left, shut
    "eyes_faces_green": [0, 13, 26, 100],  # open, shut, the right eye shut alone, open
    "eyes_glasses_green": [0, 10, 60, 100],  # behind glasses: open, shut, open, shut
    "eyes_glances_green": [0, 23, 60, 103],  # long lashes: open, shut, glancing right, left
}


def make(src, frames):
    t = json.load(open(R + src + ".truth.json"))
    e = json.load(open(R + src + ".eyes.json"))
    imgs = read_frames(R + src + ".avi", frames)
    H, W = imgs[frames[0]].shape[:2]
    m = np.array([t["frames"][k]["markers"] for k in frames], float)[:, :10].reshape(-1, 2)
    x0, y0 = m.min(0)
    x1, y1 = m.max(0)
    fw = x1 - x0
    bx0 = int(max(0, x0 - 0.12 * fw)) // 8 * 8
    by0 = int(max(0, y0 - 0.1 * fw)) // 8 * 8
    bw = (int(min(W, x1 + 0.12 * fw)) - bx0) // 8 * 8
    bh = (int(min(H, y1 + 0.25 * fw)) - by0) // 8 * 8
    name = src + ".avi"
    path = OUT / name
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30, (bw, bh))
    out = []
    for k in frames:
        w.write(np.ascontiguousarray(imgs[k][by0 : by0 + bh, bx0 : bx0 + bw]))
        mk = np.array(t["frames"][k]["markers"], float) - [bx0, by0]
        fe = e["frames"][k]
        out.append(
            {
                "frame": len(out),
                "source_frame": k,
                "markers": mk.round(3).tolist(),
                "openness": fe["openness"],
                "iris": fe["iris"],
            }
        )
    w.release()
    truth = {
        "source": f"{src}.avi frames {frames}",
        "crop_origin_xy": [bx0, by0],
        "conventions": "markers: bead centres in the crop (the mouth's may lie outside it); "
        "openness and iris: the development set's eye truth (its README)",
        "frames": out,
    }
    json.dump(truth, open(OUT / (src + ".truth.json"), "w"), separators=(",", ":"))
    cap = cv2.VideoCapture(str(path))
    for k in frames:
        ok, img = cap.read()
        assert ok and (img == imgs[k][by0 : by0 + bh, bx0 : bx0 + bw]).all()
    print(name, (bw, bh), os.path.getsize(path))


for clip, frames in CLIPS.items():
    make(clip, frames)
