"""Calibration: whole-image search and labelling by the layout, and its failure messages."""

import numpy as np
import pytest
from tracker_support import draw, face_points

from tracker_server.vision.calibration import TEMPLATE, CalibrationFailed, calibrate, label_layout
from tracker_server.vision.segmentation import ColourBounds

GREEN = ColourBounds((50, 120, 70), (74, 255, 255))
SIZE = (320, 240)


@pytest.mark.parametrize("roll", [-15.0, 0.0, 15.0])
def test_labels_follow_the_layout_under_roll_with_a_distractor(roll):
    p = face_points(SIZE, roll=roll, shift=(-20, 8))
    img = draw(p, SIZE, noise=2, extra=[(300, 30, 4.0, (40, 200, 40))])  # a bead-coloured ball
    cal = calibrate(img, GREEN)
    err = np.linalg.norm(cal.neutral - p, axis=1)
    assert err.max() < 0.5, err  # every marker labelled as itself
    assert cal.metrics.face_width == pytest.approx(abs(p[2, 0] - p[7, 0]), abs=0.5)


def test_missing_mouth_corners_are_named_instead_of_guessed():
    p = face_points(SIZE)
    vis = np.ones(14, bool)
    vis[[10, 11]] = False
    with pytest.raises(CalibrationFailed) as e:
        calibrate(draw(p, SIZE, visible=vis), GREEN)
    assert str(e.value) == "found 12 of 14 markers; none near your mouth corners"


def test_one_missing_marker_and_a_stray_blob_are_both_reported():
    p = face_points(SIZE)
    vis = np.ones(14, bool)
    vis[3] = False
    img = draw(p, SIZE, visible=vis, extra=[(20, 20, 3.0, (40, 200, 40))])
    with pytest.raises(CalibrationFailed) as e:
        calibrate(img, GREEN)
    assert str(e.value) == (
        "found 13 of 14 markers; no bead at your right eyebrow, middle (1 other bead-coloured blob ignored)"
    )


def test_wrong_colour_says_to_check_the_bounds():
    img = draw(face_points(SIZE), SIZE, colour=(40, 40, 200))  # red beads, green bounds
    with pytest.raises(CalibrationFailed, match=r"found 0 of 14 markers; check the bead colour bounds"):
        calibrate(img, GREEN)


def test_labelling_never_mirrors_left_and_right():
    p = face_points(SIZE)
    mirrored = p.copy()
    mirrored[:, 0] = SIZE[0] - p[:, 0]  # a mirror image is not a rotated face
    lab = label_layout(mirrored, TEMPLATE)
    # whatever it matches, it never calls a right-side bead a left-side one
    idx = lab.index
    checked = 0
    for left, right in ((2, 7), (0, 1), (8, 9), (10, 11)):
        if idx[left] >= 0 and idx[right] >= 0:
            assert mirrored[idx[left], 0] < mirrored[idx[right], 0]
            checked += 1
    assert checked == 4  # the labelling did find all four pairs: the check above ran
