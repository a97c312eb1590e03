"""scripts/pitch_through_smiles.py: what a smile adds to the pitch, against a rigid reference."""

import json
import subprocess
import sys

import numpy as np
from e2e_support import ROOT, python_env

SCRIPT = str(ROOT / "scripts" / "pitch_through_smiles.py")
NEUTRAL = np.array(
    [[80, 60], [160, 60], [60, 90], [85, 85], [110, 90], [130, 90], [155, 85], [180, 90],
     [70, 150], [170, 150], [95, 200], [145, 200], [120, 195], [120, 215]], float,
)  # fmt: skip


def _clip(tmp_path, added_during_smile: float, hidden_frame: int | None = None):
    """A clip of 60 frames: the head nods (reference pitch), the face shifts and grows, and
    frames 20-39 smile (mouth corners out and up); the tracker's pitch is the reference's
    scaled by 1.2 plus ``added_during_smile`` while smiling."""
    rng = np.random.default_rng(3)
    frames, ref, lines = [], [], []
    for i in range(60):
        nod = 4.0 * np.sin(i / 7.0)
        m = NEUTRAL.copy()
        smiling = 20 <= i < 40
        if smiling:
            m[10] += (-6, -4)
            m[11] += (6, -4)
        c = m[[0, 1, 8, 9]].mean(axis=0)
        m = (m - c) * (1 + 0.002 * i) + c + (0.5 * i, -0.2 * i)  # the head moves in the image
        frames.append({"frame": i, "markers": m.tolist(), "visible": [True] * 14,
                       "occluded_by_hand": i == hidden_frame})  # fmt: skip
        ref.append([0.0, nod, 0.0])
        pitch = 1.2 * nod + (added_during_smile if smiling else 0.0) + rng.normal(0, 0.01)
        lines.append(json.dumps({"frame": i, "head_pose": {"yaw": 0.0, "pitch": pitch, "roll": 0.0}}))
    truth = {"neutral_px": NEUTRAL.tolist(), "frames": frames}
    paths = [tmp_path / n for n in ("out.jsonl", "c.rigidpose.json", "c.truth.json")]
    paths[0].write_text("\n".join(lines) + "\n")
    paths[1].write_text(json.dumps({"frames": ref}))
    paths[2].write_text(json.dumps(truth))
    return [str(p) for p in paths]


def _run(args):
    return subprocess.run(
        [sys.executable, SCRIPT, *args], capture_output=True, text=True, env=python_env(), timeout=60
    )


def test_a_smile_read_as_a_tilt_shows_as_the_pitch_added_through_the_smile(tmp_path):
    r = _run(_clip(tmp_path, -2.5))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["smile_frames"] == 20
    assert abs(out["mean_deg"] + 2.5) < 0.6  # (the fitted scale absorbs a little of it)
    assert out["rms_deg"] > 1.5
    # a tracker that follows the head and ignores the smile adds nothing
    out = json.loads(_run(_clip(tmp_path, 0.0)).stdout)
    assert out["smile_frames"] == 20 and out["scale"] == 1.2
    assert abs(out["mean_deg"]) < 0.05 and out["span_deg"] < 0.1


def test_a_hand_over_the_face_is_left_out(tmp_path):
    out = json.loads(_run(_clip(tmp_path, 0.0, hidden_frame=25)).stdout)
    assert out["smile_frames"] == 19


def test_unreadable_inputs_get_one_line_naming_what_to_give(tmp_path):
    jsonl, pose, truth = _clip(tmp_path, 0.0)
    (tmp_path / "bad.json").write_text("{not json")
    for args in ([jsonl, str(tmp_path / "missing.json"), truth], [jsonl, pose, str(tmp_path / "bad.json")]):
        r = _run(args)
        assert r.returncode == 2 and r.stdout == ""
        assert len(r.stderr.strip().splitlines()) == 1 and "rigidpose.json" in r.stderr
