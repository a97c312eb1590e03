"""A tracker's head pose beside a rigid head pose reference, frame by frame.

The development set's ``NAME.rigidpose.json`` gives per frame ``[yaw, pitch, roll]`` degrees
of the head relative to the clip's first face frame (``{"frames": [...]}``, or the bare
list), null where there is no face; a ``tracker-server track --jsonl`` output gives the
tracker's ``head_pose`` per frame. The pose studies of ``scripts/`` read both through here.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator


def add_pose_arguments(ap: argparse.ArgumentParser) -> None:
    """The two files every pose study reads: the tracker's output, then the reference."""
    ap.add_argument("jsonl", help="a `tracker-server track --jsonl` output")
    ap.add_argument("rigidpose", help="NAME.rigidpose.json, the rigid head pose reference")


def pose_pairs(jsonl_path: str, rigidpose_path: str) -> Iterator[tuple[int, dict, list]]:
    """``(frame, head_pose, reference)`` for every frame of the JSONL output with a head pose
    and a reference angle triple. OSError, ValueError, KeyError or TypeError on a file that
    is not what it should be."""
    ref = json.load(open(rigidpose_path))
    ref = ref["frames"] if isinstance(ref, dict) else ref
    if not isinstance(ref, list):
        raise ValueError(f"{rigidpose_path}: no list of frames")
    for line in open(jsonl_path):
        if not line.strip():
            continue
        r = json.loads(line)
        i, hp = r["frame"], r.get("head_pose")
        if hp and 0 <= i < len(ref) and ref[i] is not None:
            yield i, hp, ref[i]
