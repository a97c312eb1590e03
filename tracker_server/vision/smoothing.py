"""Causal smoothing of the centroid "trembling".

The seed paper smoothed with a (non-causal) Gaussian filter; live use allows at
most one frame of delay, so the candidates here only look at the past:

- ``none``: the raw positions;
- ``half_gaussian``: a Gaussian window over the current and past frames
  (its lag is the window's mean age, about 0.8 sigma frames);
- ``one_euro``: the One Euro filter (Casiez et al. 2012), a low-pass whose cutoff
  rises with speed, so it is smooth when still and quick when moving.

Filters work on arrays of shape (n, 2) in units of the face width (so their
parameters do not depend on resolution). A marker whose input is NaN, or that
is ``reset``, restarts from its next value.
"""

from __future__ import annotations

import math

import numpy as np


class NoSmoothing:
    def __call__(self, x, keep=None):
        return np.array(x, float)

    def reset(self, which=None):
        pass


class HalfGaussian:
    """Weighted mean of the last ``3 sigma + 1`` frames with weights exp(-k^2 / 2 sigma^2)."""

    def __init__(self, sigma=1.0):
        self.sigma = float(sigma)
        k = np.arange(int(math.ceil(3 * self.sigma)) + 1)
        self.weights = np.exp(-0.5 * (k / max(self.sigma, 1e-9)) ** 2)
        self.history: list[np.ndarray] = []

    def reset(self, which=None):
        if which is None:
            self.history = []
        else:
            for h in self.history:
                h[which] = np.nan

    def __call__(self, x, keep=None):
        x = np.array(x, float)
        self.history.insert(0, x)
        del self.history[len(self.weights) :]
        stack = np.stack(self.history)  # (k, n, 2)
        w = self.weights[: len(stack), None, None] * np.isfinite(stack)
        num = np.nansum(stack * w, axis=0)
        den = w.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = num / den
        return np.where(np.isfinite(x), out, np.nan)


class OneEuro:
    """One Euro filter, vectorised over markers.

    Parameters
    ----------
    rate : float
        Frames per second.
    min_cutoff : float
        Cutoff (Hz) when still: lower is smoother.
    beta : float
        Cutoff increase per unit speed (face widths per second): higher is quicker.
    d_cutoff : float
        Cutoff (Hz) of the speed estimate.
    """

    def __init__(self, rate=30.0, min_cutoff=3.0, beta=30.0, d_cutoff=1.0):
        self.rate, self.min_cutoff, self.beta, self.d_cutoff = rate, min_cutoff, beta, d_cutoff
        self.x: np.ndarray | None = None  # (n, 2) last output, NaN where restarting
        self.dx: np.ndarray | None = None  # (n, 2) smoothed speed

    def _alpha(self, cutoff):
        tau = 1.0 / (2 * math.pi * cutoff)
        return 1.0 / (1.0 + tau * self.rate)

    def reset(self, which=None):
        if which is None or self.x is None or self.dx is None:
            self.x = self.dx = None
        else:
            self.x[which] = np.nan
            self.dx[which] = 0.0

    def __call__(self, x, keep=None):
        x = np.array(x, float)
        if self.x is None or self.dx is None:
            self.x, self.dx = x.copy(), np.zeros_like(x)
            return x
        fresh = ~np.isfinite(self.x)
        prev = np.where(fresh, x, self.x)
        dx = (x - prev) * self.rate
        ad = self._alpha(self.d_cutoff)
        edx = ad * dx + (1 - ad) * self.dx
        speed = np.hypot(edx[:, 0], edx[:, 1])[:, None]
        cutoff = self.min_cutoff + self.beta * speed
        tau = 1.0 / (2 * math.pi * cutoff)
        a = 1.0 / (1.0 + tau * self.rate)
        out = a * x + (1 - a) * prev
        ok = np.isfinite(x)
        if ok.all():  # the usual frame: nothing restarts
            self.x, self.dx = out, edx
            return out.copy()
        self.x = np.where(ok, out, np.nan)
        self.dx = np.where(ok, edx, 0.0)
        return np.where(ok, out, np.nan)


Smoother = NoSmoothing | HalfGaussian | OneEuro


def make_smoother(
    name: str, rate: float = 30.0, *, min_cutoff: float = 3.0, beta: float = 30.0, sigma: float = 1.0
) -> Smoother:
    """The smoother called ``name`` (``none``, ``half_gaussian`` or ``one_euro``) at ``rate``
    frames per second; ValueError for another name."""
    if name == "none":
        return NoSmoothing()
    if name == "half_gaussian":
        return HalfGaussian(sigma)
    if name == "one_euro":
        return OneEuro(rate, min_cutoff, beta)
    raise ValueError(f"unknown smoothing {name!r}")
