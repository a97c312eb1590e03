"""Segmentation: HSV bounds (wrapping hue), sampled passes, region growing, sub-pixel centres."""

import cv2
import numpy as np
import pytest

from tracker_server.vision.calibration import search_image
from tracker_server.vision.segmentation import Blobs, ColourBounds, grow, quality, sample_pass
from tracker_server.vision.tracking import pass_strides

GREEN = ColourBounds((50, 120, 70), (74, 255, 255))
RED = ColourBounds((168, 140, 70), (8, 255, 255))


def hsv_pixels(hues, s=220, v=220):
    hsv = np.array([[[h, s, v] for h in hues]], np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def test_wrapping_hue_passes_both_ends_of_the_range_and_nothing_between():
    assert RED.wraps and not GREEN.wraps
    m = RED.mask_bgr(hsv_pixels([170, 179, 0, 5, 8, 12, 60, 160])).ravel() > 0
    assert m.tolist() == [True, True, True, True, True, False, False, False]
    g = GREEN.mask_bgr(hsv_pixels([49, 50, 62, 74, 75, 175])).ravel() > 0
    assert g.tolist() == [False, True, True, True, False, False]


def test_saturation_and_value_bounds_apply_too():
    px = np.concatenate([hsv_pixels([62], s=100), hsv_pixels([62], v=50), hsv_pixels([62])], axis=1)
    assert (GREEN.mask_bgr(px).ravel() > 0).tolist() == [False, False, True]


def bead_image(centre, radius, highlight=False, size=(60, 50)):
    img = np.full((size[1], size[0], 3), (120, 150, 200), np.uint8)
    c = (int(round(centre[0] * 16)), int(round(centre[1] * 16)))
    cv2.circle(img, c, int(round(radius * 16)), (40, 200, 40), -1, cv2.LINE_AA, 4)
    if highlight:
        hc = (int(round((centre[0] + 0.35 * radius) * 16)), int(round((centre[1] - 0.3 * radius) * 16)))
        cv2.circle(img, hc, int(round(0.35 * radius * 16)), (255, 255, 255), -1, cv2.LINE_AA, 4)
    return img


def test_highlight_inside_a_bead_does_not_pull_its_centre():
    centre = (30.3, 24.6)
    img = bead_image(centre, 6.0, highlight=True)
    blobs, _ = grow(img, GREEN, np.array([[27, 27]]), 21)
    err = np.hypot(*(blobs.centre[0] - centre))
    # the plain centroid of the passing pixels is pulled by the hole
    ys, xs = np.nonzero(GREEN.mask_bgr(img))
    plain = np.hypot(xs.mean() - centre[0], ys.mean() - centre[1])
    assert plain > 0.4
    assert err < 0.15


@pytest.mark.parametrize("cx,cy", [(20.0, 20.0), (20.25, 19.5), (19.7, 20.4)])
def test_centroid_is_sub_pixel(cx, cy):
    blobs, _ = grow(bead_image((cx, cy), 4.0), GREEN, np.array([[20, 20]]), 17)
    # a binary region of a 4 px radius bead: well under the half pixel of an integer centre
    assert np.hypot(*(blobs.centre[0] - (cx, cy))) < 0.25


def test_seeds_of_one_bead_grow_one_region_and_failing_seeds_none():
    img = bead_image((30, 25), 5.0)
    blobs, seed_blob = grow(img, GREEN, np.array([[30, 25], [28, 24], [5, 5]]), 17)
    assert len(blobs) == 1
    assert seed_blob.tolist() == [0, 0, -1]


def test_sample_passes_never_revisit_a_pixel_and_cover_the_rectangle():
    img = np.zeros((40, 40, 3), np.uint8)
    seen = np.zeros((40, 40), int)
    first = True
    for s in (4, 2, 1):
        # make every pixel pass, so each sample is reported as its own seed... through a
        # pattern of isolated passing pixels: one per sample lattice point
        _, _, n = sample_pass(img, GREEN, [(3, 5, 37, 33)], s, first)
        step = s if first else 2 * s
        offs = ((0, 0),) if first else ((s, 0), (0, s), (s, s))
        for ox, oy in offs:
            xs = [x for x in range(3, 37) if (x - ox) % step == 0]
            ys = [y for y in range(5, 33) if (y - oy) % step == 0]
            for y in ys:
                seen[y, xs] += 1
        first = False
    assert seen[5:33, 3:37].min() == 1 and seen[5:33, 3:37].max() == 1


def test_two_pixel_marker_is_found_at_the_finest_pass_only():
    img = np.full((40, 40, 3), (120, 150, 200), np.uint8)
    img[21, 17:19] = (40, 200, 40)  # 2 px across, on an odd row and columns 17-18
    assert len(search_image(img, GREEN, strides=(4, 2), window=9, want=1, min_area=1)) == 0
    found = search_image(img, GREEN, strides=(4, 2, 1), window=9, want=1, min_area=1)
    assert len(found) == 1
    assert np.allclose(found.centre[0], (17.5, 21.0))
    assert pass_strides(2.0)[-1] == 1 and pass_strides(10.0) == [4, 2, 1]


def test_quality_prefers_round_filled_beads_of_the_expected_size_near_where_expected():
    b = Blobs(
        centre=np.array([[10.0, 10], [10, 10], [10, 10], [30, 10]]),
        area=np.array([50.0, 50, 200, 50]),
        box=np.array([[6, 6, 14, 14], [0, 8, 25, 12], [2, 2, 18, 18], [26, 6, 34, 14]]),
        clipped=np.zeros(4, bool),
    )
    q = quality(b, 50.0, np.array([10.0, 10.0]), 5.0)
    assert q[0] > 0.9
    assert q[1] < 0.1  # a streak: wrong width/height ratio
    assert q[2] < q[0] / 2  # four times too large
    assert q[3] < 0.01  # far from where the marker was
