"""Sub-pixel bead centres from the bead's own colour: not pulled by a dark brow or lips."""

import cv2
import numpy as np
import pytest

from tracker_server.vision.segmentation import ColourBounds, colour_axis, grow, refine_centres

SKIN = (120, 150, 200)  # BGR
BROW = (40, 45, 60)  # dark hair
GREEN = (40, 200, 40)
RED = (50, 30, 215)
LIPS = (110, 100, 190)
SS = 8  # supersampling: exact anti-aliasing by area averaging


def bead_on_edge(centre, radius=4.0, bead=GREEN, below=BROW, edge_dy=1.0, size=(40, 40), noise=0.0, seed=0):
    """A shaded bead with a highlight on skin whose lower part lies over ``below``
    (a brow or lips), the boundary ``edge_dy`` px below the bead's centre."""
    w, h = size
    big = np.empty((h * SS, w * SS, 3), np.float32)
    big[:] = SKIN
    yy, xx = (np.mgrid[: h * SS, : w * SS] + 0.5) / SS - 0.5  # pixel-centre coordinates
    big[yy > centre[1] + edge_dy] = below
    d = np.hypot(xx - centre[0], yy - centre[1])
    inside = d <= radius
    # Lambert-like shading from the upper left and a small white highlight
    shade = 0.7 + 0.3 * np.clip(
        1 - ((xx - centre[0] + 0.4 * radius) ** 2 + (yy - centre[1] + 0.4 * radius) ** 2) / (2 * radius) ** 2,
        0,
        1,
    )
    col = np.asarray(bead, np.float32) * shade[..., None]
    hl = np.hypot(xx - centre[0] + 0.35 * radius, yy - centre[1] + 0.35 * radius) <= 0.25 * radius
    col[hl] = 250
    big[inside] = col[inside]
    img = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)
    if noise:
        img = img + np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def axis_for(bead, below=BROW):
    """The axis as calibration learns it: from the bead and the pixels around it."""
    img = bead_on_edge((20.0, 19.0), bead=bead, below=below)
    yy, xx = np.mgrid[:40, :40]
    d = np.hypot(xx - 20.0, yy - 19.0)
    return colour_axis(
        np.median(img[d <= 2.4], axis=0), np.median(img[d >= 6], axis=0), img[(d >= 6) & (d <= 10)]
    )[0]


POSITIONS = [(20.0 + dx, 19.0 + dy) for dx in (0.0, 0.3, 0.55, 0.8) for dy in (0.0, 0.25, 0.5, 0.75)]


def test_a_dark_brow_under_the_rim_pulls_a_threshold_centroid_but_not_the_colour_centre():
    bounds = ColourBounds((50, 120, 70), (74, 255, 255))
    ax = axis_for(GREEN, BROW)
    thr, col = [], []
    for c in POSITIONS:
        img = bead_on_edge(c)
        blobs, sb = grow(img, bounds, np.array([[20, 19]]), 17)
        thr.append(blobs.centre[sb[0]] - c)
        col.append(refine_centres(img, blobs.centre[sb], [4.0], ax)[0] - c)
    thr, col = np.array(thr), np.array(col)
    assert thr[:, 1].mean() > 0.1  # the threshold leans towards the brow
    assert np.abs(col.mean(axis=0)).max() < 0.1  # the colour centre does not, in x or y
    assert np.hypot(*col.T).max() < 0.15


@pytest.mark.parametrize("bead,below", [(GREEN, BROW), (RED, LIPS), (RED, BROW)])
def test_colour_centre_is_unbiased_under_noise_and_wherever_it_starts(bead, below):
    ax = axis_for(bead, below)
    rng = np.random.default_rng(1)
    err = []
    for k, c in enumerate(POSITIONS):
        img = bead_on_edge(c, bead=bead, below=below, noise=4.0, seed=k)
        start = np.array(c) + rng.uniform(-0.7, 0.7, 2)
        err.append(refine_centres(img, start[None], [4.0], ax)[0] - c)
    err = np.array(err)
    assert np.abs(err.mean(axis=0)).max() < 0.1
    assert np.hypot(*err.T).max() < 0.35


def test_centres_at_the_border_or_without_bead_colour_keep_their_first_estimate():
    ax = axis_for(GREEN)
    img = bead_on_edge((20.0, 19.0))
    first = np.array([[1.0, 1.0], [20.4, 18.7], [38.5, 20.0]])
    out = refine_centres(img, first, [4.0, 4.0, 4.0], ax)
    assert np.allclose(out[0], first[0]) and np.allclose(out[2], first[2])
    assert np.hypot(*(out[1] - (20.0, 19.0))) < 0.15
    skin = np.full((40, 40, 3), SKIN, np.uint8)
    assert np.allclose(refine_centres(skin, first[1:2], [4.0], ax), first[1:2])
    assert refine_centres(img, np.zeros((0, 2)), [], ax).shape == (0, 2)


def test_colour_axis_ignores_brightness_of_skin_toned_surroundings():
    ax, contrast = colour_axis(GREEN, SKIN)
    assert contrast > 50
    # skin and a dark brow (skin-toned hair) project alike: neither leans the weights
    skin_p, brow_p = np.dot(SKIN, ax), np.dot(np.asarray(SKIN) * 0.3, ax)
    assert abs(skin_p - brow_p) < 0.05 * contrast


def test_colour_axis_from_surroundings_projects_skin_and_lips_alike():
    rng = np.random.default_rng(0)
    around = np.concatenate(
        [np.asarray(SKIN) + rng.normal(0, 2, (200, 3)), np.asarray(LIPS) + rng.normal(0, 2, (100, 3))]
    )
    ax, contrast = colour_axis(RED, SKIN, around)
    assert contrast > 20
    assert abs(np.dot(SKIN, ax) - np.dot(LIPS, ax)) < 0.1 * contrast
