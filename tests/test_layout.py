import numpy as np
import pytest

from protocol.layout import DegenerateFace, FaceMetrics, denormalise, normalise
from protocol.vectors import NEUTRAL


def test_normalise_divides_by_maxima_and_clamps():
    m = FaceMetrics.from_neutral(NEUTRAL)
    mx = m.maxima()
    moved = NEUTRAL.copy()
    moved[13, 1] += mx[13, 1] / 2  # bottom lip half-way down
    moved[10, 0] -= mx[10, 0] * 3  # left corner far out: clamps
    moved[4, 1] -= mx[4, 1] * 0.25  # inner brow up
    p = normalise(moved, NEUTRAL, mx)
    assert p[13].tolist() == [0.0, 0.5]
    assert p[10].tolist() == [-1.0, 0.0]
    assert p[4, 1] == pytest.approx(-0.25)
    assert np.isnan(p[[0, 1, 8, 9]]).all()
    back = denormalise(p, NEUTRAL, mx)
    assert back[13, 1] == pytest.approx(moved[13, 1]) and back[0].tolist() == NEUTRAL[0].tolist()


def test_degenerate_neutral_faces_are_reported():
    flat = NEUTRAL.copy()
    flat[4, 0] = flat[5, 0]
    with pytest.raises(DegenerateFace, match="brow_separation is zero"):
        FaceMetrics.from_neutral(flat)
    with pytest.raises(DegenerateFace, match=r"shape \(14, 2\), got \(3, 2\)"):
        FaceMetrics.from_neutral(NEUTRAL[:3])
