#!/usr/bin/env python3
"""Cut the real-face test fixtures in tests/data/ from a real-face development folder.

    scripts/make_realface_fixtures.py REALFACE_DIR

A few frames of each clip, cropped around the face (the multi-face photograph
whole), written losslessly (FFV1 AVI, checked by decoding), with the bead
ground truth shifted by the crop and the clip's colour config copied. Only
needed to remake the fixtures; the tests read tests/data alone.
"""

import json
import os
import sys
from pathlib import Path

import cv2
import numpy as np

R = ""
OUT = str(Path(__file__).resolve().parent.parent / "tests" / "data") + "/"


def read_frames(path, frames) -> dict:
    """``{index: image}`` of the frames of the video ``path`` whose indices are in ``frames``."""
    cap = cv2.VideoCapture(str(path))
    imgs = {}
    i = 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        if i in frames:
            imgs[i] = img
        i += 1
    return imgs


def make(src, name, frames, box=None, crop=True, margin=(0.3, 0.35, 0.3, 0.3)):
    """``margin``: the crop beyond the beads, in face widths: left, top, right, bottom."""
    t = json.load(open(R + src + ".truth.json"))
    imgs = read_frames(R + src + ".avi", frames)
    H, W = imgs[frames[0]].shape[:2]
    if crop:
        allm = np.array(
            [t["frames"][k]["markers"] for k in frames if any(t["frames"][k]["visible"])]
        ).reshape(-1, 2)
        allm = allm[(allm > 0).all(1)]
        x0, y0 = allm.min(0)
        x1, y1 = allm.max(0)
        fw = x1 - x0
        ml, mt, mr, mb = margin
        bx0 = int(max(0, x0 - ml * fw)) // 8 * 8
        by0 = int(max(0, y0 - mt * fw)) // 8 * 8
        bx1 = int(min(W, x1 + mr * fw))
        by1 = int(min(H, y1 + mb * fw))
        bw = (bx1 - bx0) // 8 * 8
        bh = (by1 - by0) // 8 * 8
    else:
        bx0 = by0 = 0
        bw, bh = W, H
    path = OUT + name + ".avi"
    w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"FFV1"), 30, (bw, bh))
    out_frames = []
    for k in frames:
        w.write(np.ascontiguousarray(imgs[k][by0 : by0 + bh, bx0 : bx0 + bw]))
        f = t["frames"][k]
        m = np.array(f["markers"], float)
        vis = np.array(f["visible"])
        m[vis] -= [bx0, by0]
        out_frames.append(
            {
                "frame": len(out_frames),
                "source_frame": k,
                "markers": m.round(3).tolist(),
                "visible": f["visible"],
                "face": bool(any(f["visible"])),
            }
        )
    w.release()
    truth = {"source": f"{src}.avi frames {frames}", "crop_origin_xy": [bx0, by0], "frames": out_frames}
    json.dump(truth, open(OUT + name + ".truth.json", "w"), separators=(",", ":"))
    cfg = open(R + src + ".toml").read()
    open(OUT + name + ".toml", "w").write(cfg)
    if os.path.exists(R + src + ".rigidpose.json"):
        # the rigid head-pose reference of the same frames (relative to the clip's first
        # face frame, as the source gives it)
        ref = json.load(open(R + src + ".rigidpose.json"))
        ref["source"] = f"{src}.rigidpose.json frames {frames}"
        ref["frames"] = [ref["frames"][k] for k in frames]
        json.dump(ref, open(OUT + name + ".rigidpose.json", "w"), separators=(",", ":"))
    # verify lossless
    cap = cv2.VideoCapture(path)
    for k in frames:
        ok, img = cap.read()
        assert ok and (img == imgs[k][by0 : by0 + bh, bx0 : bx0 + bw]).all()
    print(name, (bw, bh), os.path.getsize(path))


if __name__ == "__main__":
    R = sys.argv[1].rstrip("/") + "/" if len(sys.argv) > 1 else sys.exit(__doc__)
    make("man_smile_green", "green_smile", [0, 100])
    make("man_appears_blue", "blue_appears", [95, 96])
    make("stills/dev_multi_face_0", "multi_face", [0], crop=False)
    make("stills/dev_0-f1-su-ph_0", "surprise", [0])
    make("man_smile_red", "red_smile", [0, 1])
    make("stills_warm/devwarm_0-f15-hao-ph_0", "orange_happy", [0, 1])
    make("stills_warm/devwarm_single_face_0", "red_single", [0])
    make("man_smile_green", "smile_clip", list(range(0, 96, 8)))
    # The calibration frame and the broadest smile, with room for the hair, neck and shoulders
    # (the own-face morph and the faces' pictures in docs/client.md).
    make("man_smile_green", "broad_smile", [0, 43], margin=(0.55, 0.75, 0.55, 1.0))
    make("eyes/eyes_glasses_green", "glasses_turn", list(range(0, 41, 2)))
