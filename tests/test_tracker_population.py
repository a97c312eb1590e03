"""Calibration over a population of synthetic faces: many people, never a wrong labelling."""

import cv2
import numpy as np
import pytest

from protocol.layout import N_MARKERS
from tracker_server.synthetic.population import face, population
from tracker_server.vision import anthropometry, labelling
from tracker_server.vision.calibration import CalibrationFailed, calibrate
from tracker_server.vision.segmentation import ColourBounds
from tracker_server.vision.waiting import Notice, waiting_message

SEED = 11


def test_population_is_deterministic_and_varied():
    a, b = face(7, SEED), face(7, SEED)
    assert np.array_equal(a.markers, b.markers) and np.array_equal(a.render(), b.render())
    assert not np.allclose(face(7, SEED + 1).markers, a.markers)
    faces = population(60, SEED)
    fw = np.array([abs(f.markers[7, 0] - f.markers[2, 0]) for f in faces])
    pose = np.array([f.pose for f in faces])
    assert fw.std() / fw.mean() > 0.1  # sizes and proportions differ
    assert (np.abs(pose[:, :2]).max(0) > 15).all() and np.abs(pose[:, 2]).max() > 25
    assert len({f.skin for f in faces}) > 20 and len({f.colour for f in faces}) == 2
    assert sum(len(f.distractors) > 0 for f in faces) > 20


def test_warm_scene_is_the_same_face_with_warm_beads_and_its_confounders():
    plain, hot = face(5, SEED, (320, 240)), face(5, SEED, (320, 240), warm=True)
    assert np.array_equal(plain.markers, hot.markers) and plain.skin == hot.skin
    assert hot.warm and hot.colour in ("red", "orange") and not plain.warm
    assert np.array_equal(face(5, SEED, (320, 240), warm=True).render(), hot.render())
    green = hot.with_colour("green")
    assert green.look == hot.look and green.hsv_low == (50, 120, 70)
    img, img_g = hot.render(), green.render()
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[tuple(np.round(hot.markers[[0, 12]][:, ::-1]).astype(int).T)]
    hue = hsv[:, 0].astype(int)
    assert ((hue >= 165) | (hue <= 20)).all() and (hsv[:, 1] > 120).all()  # the beads are warm
    assert not np.array_equal(img, img_g)
    faces = population(200, SEED, warm=True)
    looks = [f.look for f in faces]
    assert {f.tone for f in faces} == set(range(6)) and {f.colour for f in faces} == {"red", "orange"}
    assert sum(k.lips == "lipstick" for k in looks) > 30 and sum(k.lip_matches_beads for k in looks) > 3
    assert sum(k.red_hair for k in looks) > 30 and sum(k.red_shirt for k in looks) > 40
    assert sum(k.gain < 0.75 for k in looks) > 25 and sum(k.curls for k in looks) > 30


def test_anthropometric_sites_keep_a_faces_order():
    s = anthropometry.sample(np.random.default_rng(0), 2000).sites
    x, y = s[..., 0], s[..., 1]
    assert (x[:, 2] < x[:, 3]).all() and (x[:, 4] < x[:, 5]).all() and (x[:, 6] < x[:, 7]).all()
    assert (y[:, [0, 1]].max(1) < y[:, 2:8].min(1)).all()  # foreheads above the brows
    assert (y[:, 12] < y[:, 13]).all()


@pytest.mark.slow
def test_labeller_on_600_faces_calibrates_99_percent_and_mislabels_none():
    right = refused = 0
    for f in population(600, SEED):
        pts, truth = f.points()
        lab = labelling.label_face(pts)
        if lab.confident:
            assert np.array_equal(lab.index, truth), f"face {f.index} mislabelled"
            right += 1
        else:
            assert lab.reason
            refused += 1
    assert right >= 0.99 * 600, (right, refused)


def test_rendered_faces_calibrate_right_or_refuse():
    n, right = 40, 0
    for f in population(n, SEED + 1):
        try:
            cal = calibrate(f.render(), ColourBounds(f.hsv_low, f.hsv_high))
        except CalibrationFailed as e:
            assert str(e)
            continue
        err = np.linalg.norm(cal.neutral - f.markers, axis=1)
        assert err.max() < 0.05 * f.face_width, f"face {f.index} mislabelled: {err.round(1)}"
        right += 1
    assert right >= 0.9 * n


def test_blobs_on_one_line_are_refused_not_a_crash():
    # a row of dots (a striped shirt), and one blob found many times: the fits are singular
    rng = np.random.default_rng(5)
    for k in range(20):
        n = int(rng.integers(14, 30))
        pts = np.column_stack([rng.uniform(0, 300, n), np.full(n, 100.0)])
        if k % 2:
            pts[: n // 2] = pts[0]
        lab = labelling.label_face(pts, np.full(n, 4.0))
        assert not lab.confident and lab.reason


@pytest.mark.slow
def test_random_points_are_never_a_face():
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(14, 30))
        pts = rng.uniform(0, 1, (n, 2)) * rng.uniform(80, 600)
        assert not labelling.label_face(pts).confident


def test_a_bead_coloured_blob_beside_a_bead_is_ambiguous_not_guessed():
    f = face(3, SEED, distractors=0)
    pts = f.markers.copy()
    lab = labelling.label_face(pts)
    assert lab.confident and np.array_equal(lab.index, np.arange(N_MARKERS))
    twin = pts[10] + [0.03 * f.face_width, 0.0]  # a second blob at the mouth corner
    lab = labelling.label_face(np.vstack([pts, twin]))
    assert not lab.confident and lab.reason.startswith("ambiguous")


@pytest.mark.slow
def test_a_missing_bead_with_a_blob_away_from_its_site_is_refused():
    """A bead missing and a bead-coloured blob 0.3 face widths from its site: the blob is not
    taken for the bead (nearer than about 0.2 W a blob can look like it; see docs/tracker.md)."""
    taken = 0
    for f in population(60, SEED + 2):
        for k in (3, 10, 12):
            keep = np.delete(np.arange(N_MARKERS), k)
            stray = f.markers[k] + np.array([0.24, -0.18]) * f.face_width  # 0.3 W off its site
            lab = labelling.label_face(np.vstack([f.markers[keep], stray]))
            taken += lab.confident
            if not lab.confident:
                assert lab.reason
    assert taken <= 0.02 * 180, taken


def test_a_mirror_image_never_swaps_left_and_right():
    mirror = [1, 0, 7, 6, 5, 4, 3, 2, 9, 8, 11, 10, 12, 13]
    for f in population(80, SEED + 3):
        p = f.markers.copy()
        p[:, 0] = -p[:, 0]
        lab = labelling.label_face(p)
        if lab.confident:  # a mirror image is a face: the image-left bead is the left one
            assert np.array_equal(lab.index, mirror)


def test_waiting_messages_say_what_is_missing_and_what_to_do():
    assert waiting_message("found 11 of 14 markers; none near your mouth corners") == (
        "looking for beads: found 11 of 14 markers; none near your mouth corners; "
        "face the camera with a relaxed face"
    )
    m = waiting_message(
        "the beads are not on a face (skin under 1 of 5 sample points and no face found); face the camera"
    )
    assert m.startswith("looking for a face: ") and m.count("face the camera") == 1


def test_notice_is_rate_limited_and_repeats_only_after_a_while():
    n = Notice(min_interval=2.0, repeat=10.0)
    assert n.update("a", 0.0) == "a"
    assert n.update("b", 1.0) is None  # too soon, even though new
    assert n.update("b", 2.5) == "b"
    assert n.update("b", 5.0) is None  # unchanged
    assert n.update("b", 12.6) == "b"  # said again after a while
    n.reset()
    assert n.update("b", 12.7) == "b"
