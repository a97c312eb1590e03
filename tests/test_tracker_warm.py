"""Red and orange beads: found beside lips and skin of nearly their colour, labelled right or
refused with the reason, on synthetic faces of every skin tone and on real faces, through
JPEG 4:2:0 as webcams send them, with and without a colour config."""

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from tracker_support import read_video

from tracker_server.config import TrackerConfig, load_config
from tracker_server.pipeline import Pipeline
from tracker_server.synthetic.population import face
from tracker_server.synthetic.render import draw_spheres
from tracker_server.vision import colour_calibration, colour_learning, colour_policy
from tracker_server.vision.calibration import search_image
from tracker_server.vision.segmentation import ColourBounds

DATA = Path(__file__).parent / "data"
SEED = 23
RED = ColourBounds((164, 120, 70), (8, 255, 255))
ORANGE = ColourBounds((2, 120, 70), (26, 255, 255))


def jpeg(img, quality=80):
    """Through JPEG with 4:2:0 chroma subsampling, as a webcam's Motion JPEG."""
    params = [
        cv2.IMWRITE_JPEG_QUALITY,
        quality,
        cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
        cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420,
    ]
    return cv2.imdecode(cv2.imencode(".jpg", img, params)[1], cv2.IMREAD_COLOR)


def labels_right(markers, truth) -> bool:
    gt = np.asarray(truth, float)
    spacing = np.linalg.norm(gt[:, None] - gt[None], axis=2) + np.eye(14) * 1e9
    return bool((np.linalg.norm(np.asarray(markers) - gt, axis=1) < 0.5 * spacing.min(axis=1)).all())


def hsv_bgr(h, s, v):
    return tuple(int(c) for c in cv2.cvtColor(np.uint8([[[h, s, v]]]), cv2.COLOR_HSV2BGR)[0, 0])


def bead_on_lips(lips=(177, 165, 190), noise=1.0, seed=0):
    """A red bead (HSV 178, 225, 215) on a broad patch of red lips (HSV ``lips``) on skin,
    (120, 160) image."""
    img = np.full((120, 160, 3), hsv_bgr(8, 90, 210), np.uint8)
    cv2.ellipse(img, (80, 60), (50, 18), 0, 0, 360, hsv_bgr(*lips), -1, cv2.LINE_AA)
    cv2.circle(img, (80 * 16 + 5, 60 * 16 + 3), 4 * 16, hsv_bgr(178, 225, 215), -1, cv2.LINE_AA, 4)
    rng = np.random.default_rng(seed)
    return np.clip(img + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)


def test_colours_near_skin_are_told_from_green_and_blue():
    assert colour_learning.near_skin(RED) and colour_learning.near_skin(ORANGE)
    assert colour_learning.near_skin(ColourBounds((150, 120, 70), (170, 255, 255)))  # pink
    assert not colour_learning.near_skin(ColourBounds((50, 120, 70), (74, 255, 255)))
    assert not colour_learning.near_skin(ColourBounds((100, 120, 70), (124, 255, 255)))
    assert colour_learning.hue_centre(RED) == 176 and colour_learning.hue_centre(ORANGE) == 14


def test_a_bead_on_lips_of_nearly_its_colour_is_one_candidate_where_a_wide_box_merges_them():
    img = bead_on_lips()
    true = (80 + 5 / 16, 60 + 3 / 16)
    merged = search_image(img, RED)
    assert not len(merged) or np.linalg.norm(merged.centre - true, axis=1).min() > 1.0
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    beads = colour_learning.warm_candidates(hsv, 177)
    assert len(beads) == 1 and np.linalg.norm(beads.centre[0] - true) < 0.5
    assert 35 < beads.area[0] < 70  # the bead (radius 4), not the lips


def test_a_patch_of_lips_is_not_a_bead_and_lips_of_the_beads_colour_hide_it():
    hsv = cv2.cvtColor(bead_on_lips(lips=(178, 225, 215)), cv2.COLOR_BGR2HSV)  # lipstick of its colour
    assert not len(colour_learning.warm_candidates(hsv, 177))
    # as saturated as the bead but darker: the bead still stands out
    assert (
        len(
            colour_learning.warm_candidates(
                cv2.cvtColor(bead_on_lips(lips=(177, 225, 170)), cv2.COLOR_BGR2HSV), 177
            )
        )
        == 1
    )
    # a round piece of the lips' region, cut out at some level, does not stand out from it
    cands = colour_learning.level_candidates(cv2.cvtColor(bead_on_lips(), cv2.COLOR_BGR2HSV), 177)
    ok, _ = colour_learning.stands_out(cv2.cvtColor(bead_on_lips(), cv2.COLOR_BGR2HSV), cands.blobs)
    assert ok.sum() == 1


def test_bead_hues_finds_warm_beads_on_the_darkest_skin():
    f = next(f for f in (face(i, SEED, (640, 480), warm=True) for i in range(200)) if f.tone == 5)
    hsv = cv2.cvtColor(f.render(), cv2.COLOR_BGR2HSV)
    hues = colour_learning.bead_hues(hsv)
    assert any(colour_learning.hue_distance(h, f.bead_hsv[0]) <= 4 for h in hues), (hues, f.bead_hsv)


def test_tightened_colour_raises_the_value_floor_where_dark_shadows_are_as_saturated_as_the_beads():
    # red beads beside dark red shadows of the same hue and saturation (a mouth's corners)
    img = np.full((100, 160, 3), hsv_bgr(8, 90, 210), np.uint8)
    centres = np.array([[30.0, 50.0], [80.0, 50.0], [130.0, 50.0]])
    for x, y in centres:
        cv2.circle(img, (int(x) + 7, int(y)), 4, hsv_bgr(178, 220, 70), -1)  # shadow beside it
        cv2.circle(img, (int(x), int(y)), 4, hsv_bgr(178, 220, 210), -1)
    img = np.clip(img + np.random.default_rng(0).normal(0, 1.0, img.shape), 0, 255).astype(np.uint8)
    tight = colour_calibration.tighten(
        img, centres, np.full(3, 4.0), ColourBounds((166, 90, 40), (10, 255, 255))
    )
    shadow = cv2.cvtColor(np.uint8([[hsv_bgr(178, 220, 70)]]), cv2.COLOR_BGR2HSV)
    bead = cv2.cvtColor(np.uint8([[hsv_bgr(178, 220, 210)]]), cv2.COLOR_BGR2HSV)
    assert tight.mask_hsv(bead).all() and not tight.mask_hsv(shadow).any()
    assert tight.low[2] > 70


@pytest.mark.parametrize("config", ["config", "no config"])
def test_warm_faces_of_every_tone_calibrate_right_or_refuse_with_a_reason(config):
    right = 0
    faces = [face(i, SEED, (640, 480), warm=True) for i in range(12)]
    assert {f.colour for f in faces} == {"red", "orange"}
    for f in faces:
        c = TrackerConfig(hsv_low=f.hsv_low, hsv_high=f.hsv_high) if config == "config" else None
        r = Pipeline(c or TrackerConfig(auto_colour=True), session_id=b"warmtest").process(f.render(), 0)
        if r.status == "calibrated":
            assert labels_right(r.markers, f.markers), f"face {f.index} mislabelled"
            right += 1
        else:
            assert r.reason and r.packet is None
    assert right >= 9, right


def test_warm_faces_through_jpeg_without_config_calibrate_right_or_are_told_to_use_green_or_blue():
    """A webcam's Motion JPEG (4:2:0: the colour at half resolution smears the mouth beads
    into the lips) with the colour learned: a face is calibrated with every label right, or
    refused with a reason that, for missing beads, points to green or blue beads."""
    right, refused = 0, []
    for i in range(12):
        f = face(i, SEED, (640, 480), warm=True)
        r = Pipeline(TrackerConfig(auto_colour=True), session_id=b"warmjpeg").process(jpeg(f.render()), 0)
        if r.status == "calibrated":
            assert labels_right(r.markers, f.markers), f"face {f.index} mislabelled through JPEG"
            right += 1
        else:
            assert r.reason and r.packet is None
            refused.append(r.reason)
    assert right >= 6, (right, refused)
    missing = [why for why in refused if "no bead at your" in why]
    assert missing and all("green or blue" in why for why in missing), missing


def test_lipstick_of_the_beads_colour_is_refused_and_says_to_use_green_or_blue():
    said = []
    for i in range(40):
        f = face(i, SEED, (640, 480), warm=True)
        if f.look.lips != "lipstick":
            continue
        h, s, v = f.bead_hsv
        lip = tuple(float(c) for c in hsv_bgr(h, int(s * 0.97), int(v * 0.95)))
        g = replace(f, look=replace(f.look, lip_bgr=lip, lip_matches_beads=True, lip_reach=1.8))
        r = Pipeline(TrackerConfig(hsv_low=g.hsv_low, hsv_high=g.hsv_high), session_id=b"lipstick").process(
            g.render(), 0
        )
        assert r.status == "searching" and r.packet is None
        said.append("green or blue" in r.reason)
    assert len(said) >= 5 and all(said), said


def test_a_hidden_top_lip_bead_is_not_replaced_by_a_duller_blob_above_the_lips():
    wrong = refused = 0
    for i in range(12):
        f = face(i, SEED, (640, 480), warm=True, distractors=0)
        radius = f.bead_radius.copy()
        radius[12] = 1e-3  # the top-lip bead is not there (hidden in the lips, or fallen off)
        g = replace(f, bead_radius=radius)
        img = g.render()
        up = f.markers[12] - f.markers[[10, 11]].mean(axis=0)
        spot = f.markers[12] + up / np.linalg.norm(up) * 0.12 * f.face_width
        measured = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[tuple(np.round(f.markers[0, ::-1]).astype(int))]
        # a round blob of the beads' hue, clearly duller than they are, on the skin above the lips
        dull = hsv_bgr(int(measured[0]), int(measured[1] * 0.7), int(measured[2] * 0.75))
        draw_spheres(img, spot[None], radius[[13]], np.float32(dull))
        r = Pipeline(TrackerConfig(hsv_low=g.hsv_low, hsv_high=g.hsv_high), session_id=b"toplip").process(
            img, 0
        )
        if r.status == "calibrated":
            wrong += not labels_right(r.markers, f.markers)
        else:
            refused += 1
    assert wrong == 0 and refused == 12


def load(name):
    return read_video(DATA / f"{name}.avi"), json.loads((DATA / f"{name}.truth.json").read_text())["frames"]


@pytest.mark.parametrize("name", ["red_smile", "orange_happy"])
@pytest.mark.parametrize("config", ["config", "no config"])
@pytest.mark.parametrize("codec", ["lossless", "jpeg"])
def test_real_warm_beads_calibrate_with_every_label_right(name, config, codec):
    frames, truth = load(name)
    c = load_config(DATA / f"{name}.toml") if config == "config" else TrackerConfig(auto_colour=True)
    pipe = Pipeline(c, session_id=b"realwarm")
    for i, img in enumerate(frames):
        r = pipe.process(jpeg(img) if codec == "jpeg" else img, i * 33_333)
        if r.status == "calibrated":
            assert labels_right(r.markers, truth[i]["markers"])
            r = pipe.process(jpeg(frames[-1]) if codec == "jpeg" else frames[-1], 10**6)
            assert r.status == "tracked"
            return
    pytest.fail(f"never calibrated: {r.reason}")


def test_a_real_face_whose_lips_hide_red_beads_is_told_to_use_green_or_blue(caplog):
    frames, _ = load("red_single")
    for c in (load_config(DATA / "red_single.toml"), TrackerConfig(auto_colour=True)):
        pipe = Pipeline(c, session_id=b"redsingl")
        for i in range(3):
            r = pipe.process(frames[0], i * 33_333)
            assert r.status == "searching" and r.packet is None
        assert "green or blue" in r.reason
    said = [rec.getMessage() for rec in caplog.records if "green or blue" in rec.getMessage()]
    assert len(said) <= 2  # a colour refusal is logged once for each pipeline, not on every frame


def test_the_colour_policy_keeps_green_as_it_was():
    frames, truth = load("green_smile")
    bounds = ColourBounds((50, 120, 70), (74, 255, 255))
    found = colour_policy.find_calibration(frames[0], bounds)
    assert labels_right(found.calibration.neutral, truth[0]["markers"])
    assert not colour_learning.near_skin(found.bounds) and found.bounds.grow_v == 1.0
