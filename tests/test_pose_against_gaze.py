"""scripts/pose_against_gaze.py: a head pose that follows the eyes shows as such."""

import json
import subprocess
import sys

import numpy as np
from e2e_support import ROOT, python_env

SCRIPT = str(ROOT / "scripts" / "pose_against_gaze.py")


def _clip(tmp_path, yaw_per_gaze: float):
    """80 frames: the head turns slowly (reference yaw), the eyes glance left and right;
    the tracker's yaw is the reference's (opposite sign) plus ``yaw_per_gaze`` x iris x.
    Frame 5 has a shut eye, frame 6 no face."""
    rng = np.random.default_rng(5)
    ref, eyes, lines = [], [], []
    for i in range(80):
        turn = 3.0 * np.sin(i / 13.0)
        gx = 0.4 * np.sign(np.sin(i / 4.0)) + rng.normal(0, 0.02)
        ref.append(None if i == 6 else [turn, 0.5 * turn, 0.0])
        iris = {"right": None if i == 5 else [gx, -0.1], "left": [gx, -0.1]}
        eyes.append({"frame": i, "face": True, "iris": iris})
        yaw = -turn + yaw_per_gaze * gx + rng.normal(0, 0.01)
        lines.append(json.dumps({"frame": i, "head_pose": {"yaw": yaw, "pitch": 0.5 * turn, "roll": 0.0}}))
    paths = [tmp_path / n for n in ("out.jsonl", "c.rigidpose.json", "c.eyes.json")]
    paths[0].write_text("\n".join(lines) + "\n")
    paths[1].write_text(json.dumps({"frames": ref}))
    paths[2].write_text(json.dumps({"frames": eyes}))
    return [str(p) for p in paths]


def _run(args):
    return subprocess.run(
        [sys.executable, SCRIPT, *args], capture_output=True, text=True, env=python_env(), timeout=60
    )


def test_a_yaw_that_follows_the_irises_is_split_from_the_heads_turn(tmp_path):
    out = json.loads(_run(_clip(tmp_path, -5.0)).stdout)
    assert out["frames"] == 78  # not the frame with a shut eye, nor the one without a face
    assert abs(out["yaw"]["k_gaze_deg"] + 5.0) < 0.1 and abs(out["yaw"]["k_ref"] + 1.0) < 0.05
    assert out["yaw"]["corr_ours_gaze"] < -0.5 and abs(out["yaw"]["corr_ref_gaze"]) < 0.3
    # a yaw that ignores the eyes
    out = json.loads(_run(_clip(tmp_path, 0.0)).stdout)
    assert abs(out["yaw"]["k_gaze_deg"]) < 0.1 and abs(out["yaw"]["corr_ours_gaze"]) < 0.3


def test_unreadable_inputs_get_one_line_naming_what_to_give(tmp_path):
    jsonl, pose, eyes = _clip(tmp_path, 0.0)
    (tmp_path / "bad.json").write_text('{"frames": 3}')
    for args in ([jsonl, pose, str(tmp_path / "missing.json")], [jsonl, pose, str(tmp_path / "bad.json")]):
        r = _run(args)
        assert r.returncode == 2 and r.stdout == ""
        assert len(r.stderr.strip().splitlines()) == 1 and "eyes.json" in r.stderr
