#!/usr/bin/env python3
"""Both faces with a real performer's measured eyes: shut in a blink, and looking aside.

    python scripts/make_eye_shots.py CLIP.avi CONFIG.toml [--out docs/faces/eyes_real.png]

The clip is tracked from its first frame as ``tracker-server track`` tracks it
(the same Pipeline); the frame whose eyes read the most shut and the one whose
open eyes look furthest aside are sent through the wire as frame packets
(encoded with the eyes block and decoded again), and the decoded
``FramePacket.eyes`` drive the cartoon's and the morph's lids and irises, the
camera's frame beside them. The faces come from the client's picture helpers
(scripts/make_face_shots.py, animation_client/faces/eyes.py); a checkout whose
client faces do not take measured eyes is told so in one line.

docs/faces/eyes_real.png was made with the development set's eyes_looks_blue clip:

    python scripts/make_eye_shots.py ../shared/realface/eyes/eyes_looks_blue.avi \\
        ../shared/realface/eyes/eyes_looks_blue.toml
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def tracked(clip: Path, config) -> tuple[list, list]:
    """The clip's frames and the tracker's FrameResults of them, in order."""
    from facecast_demo.media import read_frames
    from tracker_server.pipeline import Pipeline

    frames = read_frames(clip)
    if not frames:
        raise SystemExit(f"make_eye_shots: no frames in {clip}: give a video file the tracker can read")
    pipe = Pipeline(config)
    return frames, [pipe.process(img, round(i * 1e6 / 30)) for i, img in enumerate(frames)]


def picks(results) -> tuple[int, int]:
    """The frame whose measured eyes read the most shut, and the one whose open eyes look
    furthest aside (mean gaze yaw of both eyes)."""
    shut, aside = (-1, 2.0), (-1, 0.0)
    for k, r in enumerate(results):
        e = r.packet.eyes if r.packet is not None else None
        if e is None or e.right is None or e.left is None:
            continue
        o = e.right.openness + e.left.openness
        if o < shut[1]:
            shut = (k, o)
        if (
            e.right.gaze is not None
            and e.left.gaze is not None
            and min(e.right.openness, e.left.openness) > 0.5
        ):
            yaw = 0.5 * (e.right.gaze[0] + e.left.gaze[0])
            if abs(yaw) > abs(aside[1]):
                aside = (k, yaw)
    if shut[0] < 0 or aside[0] < 0:
        raise SystemExit(
            "make_eye_shots: the tracker measured no eyes shut and none looking aside in this clip"
        )
    return shut[0], aside[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("clip", type=Path, help="a video of a performer with beads")
    ap.add_argument("config", type=Path, help="its tracker config (the beads' colour)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "faces" / "eyes_real.png")
    a = ap.parse_args(argv)
    try:
        from make_face_shots import Faces, beside, label, rows_of, save, sheet

        from animation_client.faces.eyes import eye_rows
    except ImportError as e:
        print(
            f"make_eye_shots: this checkout's client faces do not take measured eyes ({e})", file=sys.stderr
        )
        return 2
    from protocol.packets import decode, encode
    from tracker_server.config import load_config

    frames, results = tracked(a.clip, load_config(a.config))
    cal = next((r.new_calibration for r in results if r.new_calibration is not None), None)
    if cal is None:
        print(f"make_eye_shots: the tracker did not calibrate on {a.clip}", file=sys.stderr)
        return 2
    os.environ.setdefault("LP_NUM_THREADS", "1")
    import pyglet

    pyglet.options["headless"] = True
    from animation_client.gl.view import open_window

    window = open_window(1024, 512, headless=True)
    faces = Faces(window)
    rows = []
    for k, what in zip(picks(results), ("eyes shut", "looking aside")):
        packet = decode(encode(results[k].packet))  # what a client receives
        e = packet.eyes
        params, pose = rows_of(results[k], cal)
        text = f"{a.clip.stem} frame {k}, {what}: openness {e.right.openness:.2f} / {e.left.openness:.2f}"
        if e.right.gaze is not None and e.left.gaze is not None:
            text += f", gaze yaw {e.right.gaze[0]:+.0f} / {e.left.gaze[0]:+.0f} deg"
        rows.append(label(beside(frames[k], faces.show(params, pose, eye_rows(e), settle=8)), text))
    window.close()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    print(save(a.out, sheet(rows)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
