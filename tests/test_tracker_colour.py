"""Bead colours near skin: the colour is learned tightly, skin-coloured regions rejected, and a
colour that cannot be told from skin or lips is refused with one clear message."""

import cv2
import numpy as np
import pytest
from tracker_support import face_points

from tracker_server.config import TrackerConfig
from tracker_server.pipeline import Pipeline
from tracker_server.vision import colour_calibration
from tracker_server.vision.calibration import search_image
from tracker_server.vision.segmentation import ColourBounds

SIZE = (320, 240)
N0 = face_points(SIZE)
LOOSE_RED = ColourBounds((164, 100, 70), (10, 255, 255))  # what a user might write for red beads
RED_BEAD = (40, 30, 220)  # BGR, S ~ 220
RED_LIPS = (95, 85, 200)  # S ~ 150: passes the loose bounds, not a tight one
WARM_SKIN = (140, 160, 210)  # S ~ 85: fails the loose bounds
FLUSHED = RED_BEAD  # blotches of skin as saturated and red as the beads


def red_face(skin=WARM_SKIN, lips=RED_LIPS, noise=1.5, seed=0, extra=(), flushed=False):
    """A warm face with red beads and red lips around the mouth beads; ``flushed``: thin
    streaks of bead-red skin around the forehead and cheek beads (no bead's shape, but
    its colour)."""
    w, h = SIZE
    img = np.full((h, w, 3), (90, 90, 90), np.uint8)
    p = N0
    c = p.mean(axis=0)
    ax = (int(0.55 * np.ptp(p[:, 0]) + 10), int(0.75 * np.ptp(p[:, 1]) + 10))
    cv2.ellipse(img, (int(c[0]), int(c[1])), ax, 0, 0, 360, skin, -1, cv2.LINE_AA)
    mouth = p[[10, 11, 12, 13]]
    mc = mouth.mean(axis=0)
    # lips from corner to corner and from the top-lip bead to the bottom-lip bead
    cv2.ellipse(
        img,
        (int(mc[0]), int(mc[1])),
        (int(0.5 * np.ptp(mouth[:, 0]) + 2), int(0.5 * np.ptp(mouth[2:, 1]) + 1)),
        0,
        0,
        360,
        lips,
        -1,
        cv2.LINE_AA,
    )
    for i, (x, y) in enumerate(p):
        r = 2.6 * (1.3 if i in (0, 1, 8, 9) else 1.0)
        cv2.circle(
            img, (int(round(x * 16)), int(round(y * 16))), int(round(r * 16)), RED_BEAD, -1, cv2.LINE_AA, 4
        )
    if flushed:  # flushed cheeks and forehead
        for x, y in p[[0, 1, 8, 9]]:
            for dx, dy in ((-12, -7), (12, 7)):
                cv2.ellipse(img, (int(x + dx), int(y + dy)), (6, 1), 0, 0, 360, FLUSHED, -1)
    for x, y, rx, ry in extra:
        cv2.ellipse(img, (int(x), int(y)), (rx, ry), 0, 0, 360, RED_BEAD, -1, cv2.LINE_AA)
    rng = np.random.default_rng(seed)
    return np.clip(img + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)


def test_loose_red_bounds_merge_the_mouth_beads_with_the_lips():
    cands = search_image(red_face(), LOOSE_RED)
    d = np.linalg.norm(N0[10:12, None] - cands.centre[None], axis=2).min(axis=1)
    assert (d > 2).all()  # the mouth corners are lost in the lips under the loose bounds


def test_tight_colour_from_the_labelled_beads_excludes_skin_and_lips():
    img = red_face()
    tight = colour_calibration.tighten(img, N0, np.full(14, 2.6), LOOSE_RED)
    assert tight.low[1] > LOOSE_RED.low[1]  # saturation raised above the lips'

    def hsv(bgr):
        return cv2.cvtColor(np.uint8([[bgr]]), cv2.COLOR_BGR2HSV)

    assert tight.mask_hsv(hsv(RED_BEAD)).all()
    assert not tight.mask_hsv(hsv(RED_LIPS)).any() and not tight.mask_hsv(hsv(WARM_SKIN)).any()
    cands = search_image(img, tight)
    d = np.linalg.norm(N0[:, None] - cands.centre[None], axis=2).min(axis=1)
    assert d.max() < 0.6  # every bead found, the mouth ones too


def test_pipeline_calibrates_red_beads_next_to_red_lips_and_reports_the_learned_colour():
    pl = Pipeline(TrackerConfig(hsv_low=LOOSE_RED.low, hsv_high=LOOSE_RED.high))
    r = pl.process(red_face(), 0)
    assert r.status == "calibrated", r.reason
    assert np.abs(r.markers - N0).max() < 0.5
    assert pl.learned_bounds is not None and pl.learned_bounds.low[1] > LOOSE_RED.low[1]
    r = pl.process(red_face(seed=1), 33333)
    assert r.status == "tracked" and not r.predicted.any()


def test_a_colour_that_cannot_be_told_from_skin_is_refused_with_one_message(caplog):
    img = red_face(lips=WARM_SKIN, flushed=True)
    with pytest.raises(colour_calibration.IndistinctColour, match="use green or blue beads"):
        colour_calibration.tighten(img, N0, np.full(14, 2.6), LOOSE_RED)
    pl = Pipeline(TrackerConfig(hsv_low=LOOSE_RED.low, hsv_high=LOOSE_RED.high))
    for i in range(3):
        r = pl.process(img, i * 33333)
        assert r.status == "searching" and r.packet is None  # no calibration, no output
    assert "cannot be told from the skin or lips" in r.reason and "green or blue" in r.reason
    said = [rec.getMessage() for rec in caplog.records if "green or blue" in rec.getMessage()]
    assert len(said) == 1  # said once, not every frame


def test_bead_coloured_regions_of_the_wrong_size_or_shape_are_not_candidates():
    # a large red patch (a cheek in the bead colour) and a red streak (an elongated lip edge)
    img = red_face(extra=[(40, 200, 14, 10), (280, 60, 9, 2)])
    cands = search_image(img, colour_calibration.tighten(img, N0, np.full(14, 2.6), LOOSE_RED))
    assert len(cands) == 14
    assert np.linalg.norm(N0[:, None] - cands.centre[None], axis=2).min(axis=1).max() < 0.6
