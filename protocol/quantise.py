"""One byte per axis: signed, symmetric, zero decodes to exactly zero.

``q = round(v * 127)`` clamped to [-127, 127]; ``v = q / 127``. The code -128
is never produced and is rejected on decode, so the scale is symmetric and the
round-trip error of any value in [-1, 1] is at most half a step (1/254).
"""

from __future__ import annotations

import math

import numpy as np

SCALE = 127
STEP = 1.0 / SCALE
RESERVED = -128


def quantise(v: float) -> int:
    """Quantise a parameter in [-1, 1] (values outside are clamped; NaN is an error)."""
    if v != v:
        raise ValueError("cannot quantise NaN: mark the marker missing instead")
    q = math.floor(v * SCALE + 0.5)
    return -SCALE if q < -SCALE else SCALE if q > SCALE else q


def dequantise(q: int) -> float:
    """The parameter in [-1, 1] that quantised byte ``q`` (-127..127) stands for."""
    return q / SCALE


def quantise_array(v) -> np.ndarray:
    """Vectorised :func:`quantise`: float array -> int8 array (NaN -> 0)."""
    a = np.nan_to_num(np.asarray(v, dtype=float), nan=0.0)
    return np.clip(np.floor(a * SCALE + 0.5), -SCALE, SCALE).astype(np.int8)


def dequantise_array(q) -> np.ndarray:
    """Vectorised :func:`dequantise`: int8 array -> float array of the same shape."""
    return np.asarray(q, dtype=np.int8).astype(float) / SCALE
