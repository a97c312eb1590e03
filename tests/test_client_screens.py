"""Screenshots of headless runs: what a viewer sees follows the stream.

One scripted stream (neutral, jaw open, neutral, brows up, then a long
neutral stretch) is played offscreen with a stepped clock, so frame k shows
the stream at k/60 s (minus the one-frame jitter buffer).
"""

import numpy as np
import pytest
from client_support import (
    brows,
    colour_mask,
    gradient_mask,
    jaw,
    load_png,
    neutral_params,
    run_client,
    write_stream,
)

from animation_client.faces import cartoon
from animation_client.faces.texture import BROW as TEX_BROW

EVERY = 3
NEUTRAL_F, JAW_F, AFTER_F, BROW_F = 30, 96, 156, 216  # 0.5 s, 1.6 s, 2.6 s, 3.6 s


def script(path, tail=16.0):
    write_stream(
        path,
        [
            (1.0, neutral_params()),
            (1.0, jaw(0.9)),
            (1.0, neutral_params()),
            (1.0, brows(0.9)),
            (tail, neutral_params()),
        ],
    )


def headless(tmp, name, frames, *extra):
    shots = tmp / name
    r = run_client(
        "--stream",
        tmp / "script.fcs",
        "--headless",
        "--fast",
        "--frames",
        frames,
        "--screenshot-dir",
        shots,
        "--screenshot-every",
        EVERY,
        "--seed",
        7,
        *extra,
        timeout=170,
    )
    assert r.returncode == 0, r.stderr
    return lambda k: load_png(shots / f"frame_{k:05d}.png")


@pytest.fixture(scope="module")
def tmp(tmp_path_factory):
    d = tmp_path_factory.mktemp("screens")
    script(d / "script.fcs")
    return d


@pytest.fixture(scope="module")
def narrow(tmp):
    return headless(tmp, "narrow", 1200, "--face", "cartoon", "--cartoon-shape", "narrow", "--size", 160)


@pytest.fixture(scope="module")
def wide(tmp):
    return headless(tmp, "wide", 240, "--face", "cartoon", "--cartoon-shape", "wide", "--size", 160)


@pytest.fixture(scope="module")
def morph(tmp):
    return headless(tmp, "morph", 240, "--face", "morph", "--size", 256)


def count(img, rgb, tol=0):
    return int(colour_mask(img, rgb, tol).sum())


def mouth(img):
    """The cartoon's open mouth: its cavity, from the deep back to the interior's colour."""
    return int(gradient_mask(img, cartoon.MOUTH_DEEP, cartoon.MOUTH_INTERIOR, 4).sum())


def skin(img):
    return gradient_mask(img, cartoon.SKIN_SHADE, cartoon.SKIN_LIT, 4)


def mean_y(img, rgb, tol=0):
    ys, _ = np.nonzero(colour_mask(img, rgb, tol))
    assert len(ys) > 5
    return ys.mean()


@pytest.mark.parametrize("face", ["narrow", "wide"])
def test_cartoon_mouth_opens_when_the_jaw_opens(face, request):
    shot = request.getfixturevalue(face)
    assert mouth(shot(NEUTRAL_F)) == 0
    assert mouth(shot(JAW_F)) > 40
    assert mouth(shot(AFTER_F)) == 0

    # The chin goes down with it: the lowest row of the face's skin moves.
    def chin(img):
        rows = skin(img)[:, img.shape[1] // 2 - 3 : img.shape[1] // 2 + 4].any(axis=1)
        return np.nonzero(rows)[0].max()

    assert chin(shot(JAW_F)) > chin(shot(NEUTRAL_F)) + 2


@pytest.mark.parametrize("face", ["narrow", "wide"])
def test_cartoon_brows_rise_with_the_brow_parameters(face, request):
    shot = request.getfixturevalue(face)
    assert mean_y(shot(BROW_F), cartoon.BROW) < mean_y(shot(NEUTRAL_F), cartoon.BROW) - 2
    assert abs(mean_y(shot(AFTER_F), cartoon.BROW) - mean_y(shot(NEUTRAL_F), cartoon.BROW)) < 0.5


def test_narrow_and_wide_conformations_differ_but_follow_one_stream(narrow, wide):
    def width(img):
        return np.ptp(np.nonzero(skin(img).any(axis=0))[0])

    assert width(wide(NEUTRAL_F)) > 1.4 * width(narrow(NEUTRAL_F))
    # Same frames, same expression changes on both (checked above); and the
    # wide mouth opens wider, in proportion to its own maxima.
    assert mouth(wide(JAW_F)) > mouth(narrow(JAW_F))


def test_a_blink_happens_in_a_long_run(narrow):
    frames = range(0, 1200, EVERY)

    def whites(img):  # the eyes' whites, above the collar
        return int(gradient_mask(img[: img.shape[0] // 2], cartoon.EYE_SHADE, cartoon.EYE_WHITE, 3).sum())

    counts = np.array([whites(narrow(k)) for k in frames])
    open_ = np.median(counts)
    assert open_ > 20
    shut = np.flatnonzero(counts < 0.3 * open_)
    assert len(shut) >= 2, "hardly a blink in 20 s"  # about 17 a minute, each about 0.25 s
    assert len(shut) < 0.12 * len(counts), "eyes shut far too often"


def test_morph_mouth_interior_shows_when_the_jaw_opens(morph):
    def inside(img):
        h, w = img.shape[:2]
        m = img[int(0.55 * h) : int(0.85 * h), int(0.3 * w) : int(0.7 * w)]
        cavity = gradient_mask(m, cartoon.MOUTH_DEEP, cartoon.MOUTH_INTERIOR, 6).sum()
        teeth = gradient_mask(m, cartoon.TEETH_SHADE, cartoon.TEETH, 6).sum()
        tongue = gradient_mask(m, cartoon.TONGUE, cartoon.TONGUE_LIT, 6).sum()
        return int(cavity + tongue), int(teeth)

    cavity0, teeth0 = inside(morph(NEUTRAL_F))
    cavity1, teeth1 = inside(morph(JAW_F))
    # Closed, the lips' meeting line is a thin dark slit and no teeth show;
    # open, the cavity and the teeth drawn behind the mesh show through.
    assert teeth0 == 0 and teeth1 > 20
    assert cavity1 + teeth1 > 2.5 * cavity0
    assert inside(morph(AFTER_F)) == (cavity0, teeth0)


def test_morph_brows_rise(morph):
    def brow_y(img):
        h, w = img.shape[:2]
        window = img[int(0.2 * h) : int(0.45 * h), int(0.28 * w) : int(0.72 * w)]  # below the hair
        ys, _ = np.nonzero(colour_mask(window, TEX_BROW, 12))
        return np.median(ys)  # the brows, not the odd anti-aliased hair edge pixel

    # 0.9 of the brow maximum (forehead height / 3) is about 6 px at this size.
    assert brow_y(morph(BROW_F)) < brow_y(morph(NEUTRAL_F)) - 3


def test_stopped_stream_shows_the_hold_indicator_then_eases_to_neutral(tmp_path):
    from animation_client.gl.view import EASE_COLOUR, HOLD_COLOUR

    write_stream(tmp_path / "script.fcs", [(0.5, jaw(0.9))])
    shot = headless(
        tmp_path, "hold", 231, "--face", "cartoon", "--size", 128, "--hold-s", "1.0", "--ease-s", "1.0"
    )
    # Playing (0.3 s), held (1.0 s: frames stopped 0.25 s before), easing (2.1 s), neutral (3.6 s).
    playing, held, easing, rest = shot(18), shot(60), shot(126), shot(216)
    assert count(playing, HOLD_COLOUR) == 0 and mouth(playing) > 0
    assert count(held, HOLD_COLOUR) > 10 and mouth(held) > 0
    assert count(easing, EASE_COLOUR) > 10
    assert count(rest, EASE_COLOUR) > 10 and mouth(rest) == 0
