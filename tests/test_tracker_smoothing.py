"""Causal smoothers: they only look back, steady input stays put, noise shrinks, steps pass."""

import numpy as np
import pytest

from tracker_server.vision.smoothing import HalfGaussian, NoSmoothing, OneEuro, make_smoother


@pytest.mark.parametrize("name", ["none", "half_gaussian", "one_euro"])
def test_constant_input_is_returned_exactly(name):
    f = make_smoother(name)
    x = np.full((10, 2), 0.25)
    for _ in range(5):
        y = f(x)
    assert np.allclose(y, 0.25)


@pytest.mark.parametrize("f", [HalfGaussian(1.0), OneEuro()])
def test_noise_is_reduced_and_a_step_is_followed_within_a_few_frames(f):
    rng = np.random.default_rng(0)
    out = [f(np.full((1, 2), 0.5) + rng.normal(0, 0.002, (1, 2))) for _ in range(60)]
    assert np.std(np.array(out)[10:]) < 0.8 * 0.002
    steps = [f(np.full((1, 2), 0.6))[0, 0] for _ in range(6)]
    assert steps[3] > 0.59  # a real movement is not smeared over many frames


def test_causal_output_does_not_depend_on_the_future():
    a, b = OneEuro(), OneEuro()
    seq = np.linspace(0, 0.1, 20)[:, None, None] * np.ones((1, 3, 2))
    ya = [a(s) for s in seq]
    yb = [b(s) for s in seq[:10]]
    assert np.allclose(ya[:10], yb)


def test_unknown_markers_restart_their_filter():
    f = OneEuro()
    f(np.zeros((2, 2)))
    y = f(np.array([[np.nan, np.nan], [0.1, 0.1]]))
    assert np.isnan(y[0]).all()
    y = f(np.array([[0.3, 0.3], [0.1, 0.1]]))
    assert np.allclose(y[0], 0.3)  # no memory of the zeros before the gap
    assert isinstance(make_smoother("none"), NoSmoothing)
