"""Scripted expressions: plausible parameter trajectories with exact values.

A performance is a seeded sequence of segments (neutral, talking, smiling,
frowning, brow raises, puckering, combinations) with eased transitions. Each
instant has a few expression *channels* in [0, 1]; a fixed linear map turns
channels into the 20 marker parameters of design.md, so the synthetic stream
and the synthetic performer share one ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.layout import N_MARKERS, REFERENCE

CHANNELS = ("jaw", "smile", "frown", "brow_l", "brow_r", "pucker", "shift")

# Parameter offsets per unit channel, rows in layout order, (h, v); image axes
# (h right, v down). Left-side markers move right when moving towards the face centre.
_OFFSETS: dict[str, dict[int, tuple[float, float]]] = {
    "jaw": {13: (0.0, 0.95), 12: (0.0, -0.12), 10: (0.12, 0.25), 11: (-0.12, 0.25)},
    "smile": {10: (-0.55, -0.45), 11: (0.55, -0.45), 12: (0.0, -0.12), 13: (0.0, 0.08)},
    "frown": {
        10: (0.12, 0.45),
        11: (-0.12, 0.45),
        4: (0.35, 0.55),
        5: (-0.35, 0.55),
        3: (0.15, 0.35),
        6: (-0.15, 0.35),
        2: (0.05, 0.1),
        7: (-0.05, 0.1),
    },
    "brow_l": {2: (-0.05, -0.7), 3: (0.0, -0.85), 4: (0.05, -0.75)},
    "brow_r": {7: (0.05, -0.7), 6: (0.0, -0.85), 5: (-0.05, -0.75)},
    "pucker": {10: (0.6, 0.05), 11: (-0.6, 0.05), 12: (0.0, 0.12), 13: (0.0, -0.15)},
    "shift": {
        10: (0.4, 0.0),
        11: (0.4, 0.0),
        12: (0.35, 0.0),
        13: (0.3, 0.0),
    },  # signed: mouth pulled sideways
}


def _basis_rows(offsets: dict[int, tuple[float, float]]) -> np.ndarray:
    rows = np.zeros((N_MARKERS, 2))
    for row, offset in offsets.items():
        rows[row] = offset
    return rows


_BASIS = {name: _basis_rows(_OFFSETS[name]) for name in CHANNELS}

SEGMENTS = (
    "talk",
    "smile",
    "frown",
    "brows",
    "brow_l",
    "brow_r",
    "pucker",
    "smile_talk",
    "surprise",
    "shift",
    "neutral",
)


def channels_to_params(ch: dict[str, float]) -> np.ndarray:
    """Marker parameters, shape (14, 2), for channel values; NaN for reference markers."""
    out = np.zeros((N_MARKERS, 2))
    for name, value in ch.items():
        if value:
            out += value * _BASIS[name]
    np.clip(out, -1.0, 1.0, out=out)
    out[list(REFERENCE)] = np.nan
    return out


def _ease(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return 0.5 - 0.5 * math.cos(math.pi * x)


@dataclass(frozen=True)
class Segment:
    kind: str
    start: float
    duration: float
    strength: float
    rate: float  # syllables per second while talking
    phase: float


class ExpressionScript:
    """A seeded performance.

    Parameters
    ----------
    seed : int
        Same seed, same performance.
    neutral_hold : float
        Seconds of neutral face at the start (where calibration happens).
    duration : float
        Seconds scripted; after that the face stays neutral.
    kinds : sequence of str, optional
        Segment kinds to draw from (default :data:`SEGMENTS`).
    """

    def __init__(
        self,
        seed: int = 0,
        neutral_hold: float = 2.0,
        duration: float = 180.0,
        kinds=SEGMENTS,
        intensity: float = 1.0,
    ):
        rng = np.random.default_rng(seed)
        self.neutral_hold, self.duration = neutral_hold, duration
        self.segments: list[Segment] = []
        t = neutral_hold
        while t < duration:
            kind = str(rng.choice(list(kinds)))
            d = float(rng.uniform(1.5, 4.0))
            self.segments.append(
                Segment(
                    kind,
                    t,
                    d,
                    float(rng.uniform(0.6, 1.0)) * intensity,
                    float(rng.uniform(3.0, 5.5)),
                    float(rng.uniform(0, 6.28)),
                )
            )
            t += d
        self._starts = np.array([s.start for s in self.segments] or [math.inf])

    def channels(self, t: float) -> dict[str, float]:
        ch = dict.fromkeys(CHANNELS, 0.0)
        if t < self.neutral_hold or t >= self.duration or not self.segments:
            return ch
        i = int(np.searchsorted(self._starts, t, side="right")) - 1
        seg = self.segments[i]
        u = (t - seg.start) / seg.duration
        env = _ease(u / 0.2) * _ease((1.0 - u) / 0.2) * seg.strength
        talk = max(0.0, math.sin(2 * math.pi * seg.rate * (t - seg.start) + seg.phase))
        talk = 0.25 + 0.75 * talk**1.5
        k = seg.kind
        if k in ("talk", "smile_talk"):
            ch["jaw"] = env * 0.8 * talk
            ch["pucker"] = env * 0.3 * max(0.0, math.sin(2 * math.pi * 0.9 * (t - seg.start)))
        if k in ("smile", "smile_talk"):
            ch["smile"] = env
        if k == "frown":
            ch["frown"] = env
        if k in ("brows", "surprise"):
            ch["brow_l"] = ch["brow_r"] = env
        if k == "surprise":
            ch["jaw"] = env * 0.7
        if k == "brow_l":
            ch["brow_l"] = env
        if k == "brow_r":
            ch["brow_r"] = env
        if k == "pucker":
            ch["pucker"] = env
        if k == "shift":
            ch["shift"] = env * (1 if seg.phase < 3.14 else -1)
        return ch

    def params(self, t: float) -> np.ndarray:
        """Ground-truth parameters at time ``t`` seconds, shape (14, 2), NaN for reference rows."""
        return channels_to_params(self.channels(t))
