"""Calibration on real faces (tests/data: real footage, painted beads, exact truth)."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from tracker_support import read_frames

from tracker_server.config import load_config
from tracker_server.pipeline import Pipeline
from tracker_server.vision.calibration import CalibrationFailed, calibrate
from tracker_server.vision.segmentation import ColourBounds

DATA = Path(__file__).parent / "data"
CLIPS = ("green_smile", "blue_appears", "multi_face", "surprise")
# Layout order mirrored: left <-> right (the labels a mirror image must get).
MIRROR = [1, 0, 7, 6, 5, 4, 3, 2, 9, 8, 11, 10, 12, 13]


def load(name):
    frames = read_frames(DATA / f"{name}.avi")
    truth = json.loads((DATA / f"{name}.truth.json").read_text())["frames"]
    assert len(frames) == len(truth), name
    return frames, truth, load_config(DATA / f"{name}.toml")


def bounds(config):
    return ColourBounds(tuple(config.hsv_low), tuple(config.hsv_high))


def assert_labels_right(neutral, markers):
    """Every marker is nearer its own true bead than half the closest spacing of two beads."""
    gt = np.asarray(markers, float)
    spacing = np.linalg.norm(gt[:, None] - gt[None], axis=2) + np.eye(14) * 1e9
    err = np.linalg.norm(np.asarray(neutral) - gt, axis=1)
    assert (err < 0.5 * spacing.min(axis=1)).all(), err.round(1)
    assert err.max() < 3.0, err.round(1)


@pytest.mark.parametrize("name", CLIPS)
def test_real_clip_calibrates_on_its_first_face_frame_with_every_label_right(name):
    frames, truth, config = load(name)
    pipe = Pipeline(config, session_id=b"realface")
    first_face = next(i for i, t in enumerate(truth) if t["face"])
    for i, (img, t) in enumerate(zip(frames, truth)):
        r = pipe.process(img, i * 33_333)
        if i < first_face:
            # a cartoon: no calibration and no output
            assert r.status == "searching" and r.packet is None and np.isnan(r.markers).all()
            assert r.reason.startswith("looking for")
        elif i == first_face:
            assert r.status == "calibrated", r.reason
            assert_labels_right(r.markers, t["markers"])
            assert_labels_right(pipe.cal.neutral, t["markers"])


def test_no_output_once_the_face_is_gone():
    frames, truth, config = load("green_smile")
    assert truth[0]["face"] and not truth[1]["face"]
    pipe = Pipeline(config, session_id=b"realface")
    assert pipe.process(frames[0], 0).status == "calibrated"
    for k in range(8):  # the cartoon, for longer than the drop limit: never a tracked frame
        r = pipe.process(frames[1], (k + 1) * 33_333)
        assert r.packet is None and r.status in ("dropped", "searching"), r.status


@pytest.mark.parametrize("name", CLIPS)
def test_a_mirrored_real_face_gets_mirrored_labels(name):
    """Labels follow the image: in a mirror image the bead on the image left is the left
    one, never its twin."""
    frames, truth, config = load(name)
    k = next(i for i, t in enumerate(truth) if t["face"])
    img = np.ascontiguousarray(frames[k][:, ::-1])
    gt = np.array(truth[k]["markers"], float)
    flipped = gt.copy()
    flipped[:, 0] = img.shape[1] - 1 - gt[:, 0]
    cal = calibrate(img, bounds(config))
    assert_labels_right(cal.neutral, flipped[MIRROR])


def test_no_calibration_on_a_cartoon_or_an_empty_room():
    frames, truth, config = load("blue_appears")
    assert not truth[0]["face"]
    with pytest.raises(CalibrationFailed):
        calibrate(frames[0], bounds(config))
    wall = np.full((480, 640, 3), (150, 160, 165), np.uint8)
    wall = np.clip(wall + np.random.default_rng(0).normal(0, 3, wall.shape), 0, 255).astype(np.uint8)
    with pytest.raises(CalibrationFailed, match="found 0 of 14"):
        calibrate(wall, bounds(config))


def test_beads_in_a_face_arrangement_without_a_face_are_refused():
    """The real face's beads painted on a grey poster: a face's layout, but no skin and no
    face under them."""
    frames, truth, config = load("surprise")
    img = frames[0]
    gt = np.array(truth[0]["markers"])
    cal = calibrate(img, bounds(config))  # on the face it calibrates
    assert_labels_right(cal.neutral, gt)
    poster = np.full_like(img, 128)
    r = int(np.ceil(np.sqrt(cal.area.max() / np.pi))) + 2
    for x, y in np.round(gt).astype(int):
        poster[y - r : y + r + 1, x - r : x + r + 1] = img[y - r : y + r + 1, x - r : x + r + 1]
    with pytest.raises(CalibrationFailed, match="not on a face"):
        calibrate(poster, bounds(config))


def test_a_missing_bead_is_named_not_replaced():
    frames, truth, config = load("surprise")
    img = frames[0].copy()
    gt = np.array(truth[0]["markers"])
    x, y = np.round(gt[11]).astype(int)
    patch = img[y - 14 : y - 4, x - 10 : x]  # skin next to the bead
    img[y - 5 : y + 6, x - 5 : x + 6] = cv2.resize(patch, (11, 11))
    with pytest.raises(CalibrationFailed, match="found 13 of 14 markers; no bead at your left mouth corner"):
        calibrate(img, bounds(config))


@pytest.mark.slow
def test_track_says_what_it_waits_for_and_outputs_nothing_before_the_face(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "out.jsonl"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "tracker_server",
            "track",
            str(DATA / "blue_appears.avi"),
            "--config",
            str(DATA / "blue_appears.toml"),
            "--jsonl",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    waiting = [ln for ln in p.stderr.splitlines() if ln.startswith("track: frame 0: looking for")]
    assert len(waiting) == 1, p.stderr
    rows = [json.loads(ln) for ln in out.read_text().splitlines()]
    assert rows[0]["status"] == "searching" and rows[0]["params"] is None
    assert all(m is None for m in rows[0]["markers"])
    assert rows[1]["status"] == "calibrated"


@pytest.mark.parametrize("name", ["green_smile", "surprise"])
@pytest.mark.parametrize("roll", [-30.0, 30.0])
def test_a_real_face_rolled_30_degrees_calibrates_with_every_label_right(name, roll):
    frames, truth, config = load(name)
    img, gt = frames[0], np.array(truth[0]["markers"], float)
    c = gt.mean(axis=0)
    M = cv2.getRotationMatrix2D((float(c[0]), float(c[1])), roll, 1.0)
    rolled = cv2.warpAffine(
        img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    cal = calibrate(rolled, bounds(config))
    assert_labels_right(cal.neutral, np.hstack([gt, np.ones((14, 1))]) @ M.T)
