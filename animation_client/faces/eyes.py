"""The faces' eyes: how shut each lid is and where each iris looks, measured or blinking on its own. Pure.

The stream may carry measured eyes (``FramePacket.eyes``: per eye an openness
in [0, 1] and an eye-in-head gaze in degrees, or nothing). Playback carries
them as three rows (timeline.py's eye rows)::

    (closure of the performer's right eye, of the left)   0 open .. 1 shut, NaN unmeasured
    (gaze yaw, pitch of the right eye)                     degrees, NaN where the iris was not seen
    (gaze yaw, pitch of the left eye)

and :class:`EyeDriver` turns them into an :class:`EyeLook` for each of a face's
two eyes, the panel's left eye being the performer's right (the image left, as
the markers are). Where no eye is measured (an older tracker, a recording, a
frame without the eyes block) the eyes blink by themselves, at random
intervals (:class:`Blinker`: 0.8 s + an exponential of mean 2.7 s, about 17
blinks a minute, a person's resting rate), looking ahead. One measured eye
stands for both when the other was not measured. A measured openness maps to
the lid's closure (:func:`closure_of`): a relaxed open eye (0.6-0.9 in the
tracker's units) is open, below 0.2 it is shut, and a wide-open eye (1) lifts
the lid a little beyond the relaxed position. Gaze: yaw > 0 looks towards image
right and pitch > 0 down, the head pose's signs; a shut eye's iris (no gaze)
stays where it last looked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["EyeDriver", "EyeLook", "Blinker", "closure_of", "eye_rows"]

OPEN_AT, SHUT_AT = 0.72, 0.2  # measured openness: at or above OPEN_AT the lid is up, below SHUT_AT shut
WIDEST = -0.25  # the closure of a wide-open eye (openness 1): the lid lifted past its rest
GAZE_LIMIT = 35.0  # degrees: further than this an iris would leave the eye


@dataclass(frozen=True)
class EyeLook:
    """One eye as a face shows it.

    Attributes
    ----------
    closure : float
        The upper lid: 0 at rest (open), 1 shut, negative lifted (wide open, down to -0.25).
    gaze : (float, float)
        Eye-in-head yaw and pitch, degrees (yaw > 0 towards image right, pitch > 0 down).
    """

    closure: float = 0.0
    gaze: tuple[float, float] = (0.0, 0.0)


def closure_of(openness: float) -> float:
    """The lid's closure for a measured openness in [0, 1] (see the module docstring)."""
    o = min(max(float(openness), 0.0), 1.0)
    if o >= OPEN_AT:
        return WIDEST * (o - OPEN_AT) / (1.0 - OPEN_AT)
    return min(1.0, (OPEN_AT - o) / (OPEN_AT - SHUT_AT))


def eye_rows(eyes) -> np.ndarray:
    """Playback's eye rows (3, 2) for a frame's eyes (``protocol.frame.Eyes``-like or None).

    Closure from :func:`closure_of`; NaN where an eye was not measured or its iris not seen.
    """
    rows = np.full((3, 2), np.nan)
    if eyes is None:
        return rows
    for k, eye in enumerate((getattr(eyes, "right", None), getattr(eyes, "left", None))):
        if eye is None:
            continue
        rows[0, k] = closure_of(eye.openness)
        if eye.gaze is not None:
            rows[1 + k] = [float(eye.gaze[0]), float(eye.gaze[1])]
    return rows


class Blinker:
    """Random blinks: intervals ``min + Exponential(mean - min)`` seconds, from an injected RNG.

    ``closure(now)`` is 0 with the eye open and 1 fully shut; time is passed in.
    A blink closes in ``close_s``, stays shut ``shut_s`` and opens in ``open_s``
    (the lid comes down faster than it goes up, as a person's does).
    """

    def __init__(
        self,
        rng: np.random.Generator,
        mean_interval: float = 3.5,
        min_interval: float = 0.8,
        close_s: float = 0.07,
        shut_s: float = 0.05,
        open_s: float = 0.14,
    ):
        self.rng = rng
        self.mean_interval, self.min_interval = mean_interval, min_interval
        self.close_s, self.shut_s, self.open_s = close_s, shut_s, open_s
        self._next: float | None = None
        self.blinks = 0

    def _after(self, t: float) -> float:
        """When the next blink starts, drawn for one that may start from ``t`` on."""
        return t + self.min_interval + float(self.rng.exponential(self.mean_interval - self.min_interval))

    def closure(self, now: float) -> float:
        start = self._after(now) if self._next is None else self._next
        total = self.close_s + self.shut_s + self.open_s
        while now - start >= total:  # (a long gap between calls: the blinks it held are past)
            self.blinks += 1
            start = self._after(start + total)
        self._next = start
        dt = now - start
        if dt < 0:
            return 0.0
        if dt < self.close_s:
            return _ease(dt / self.close_s)
        if dt < self.close_s + self.shut_s:
            return 1.0
        return 1.0 - _ease((dt - self.close_s - self.shut_s) / self.open_s)


def _ease(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return 0.5 - 0.5 * math.cos(math.pi * x)


class EyeDriver:
    """The two eyes of one face, from playback's eye rows or, without measured eyes, blinking.

    ``update(rows, now)`` once per display frame gives ``(panel_left, panel_right)``
    looks (the performer's right eye, then the left).
    """

    def __init__(self, rng: np.random.Generator | None = None):
        self.blinker = Blinker(rng if rng is not None else np.random.default_rng())
        self._gaze = [(0.0, 0.0), (0.0, 0.0)]
        self.measured = False  # whether the last update showed measured eyes

    def update(self, rows, now: float) -> tuple[EyeLook, EyeLook]:
        if rows is None:
            return self._blink(now)
        r = np.asarray(rows, float)
        closures = [r[0, 0], r[0, 1]]
        if np.isnan(closures).all():
            return self._blink(now)
        self.measured = True
        if np.isnan(closures[0]):
            closures[0] = closures[1]
        if np.isnan(closures[1]):
            closures[1] = closures[0]
        looks = []
        for k in range(2):
            g = r[1 + k]
            if np.isnan(g).any():  # iris not seen: the other eye's, else where it last was
                other = r[2 - k]
                g = other if not np.isnan(other).any() else np.array(self._gaze[k])
            gaze = (
                float(np.clip(g[0], -GAZE_LIMIT, GAZE_LIMIT)),
                float(np.clip(g[1], -GAZE_LIMIT, GAZE_LIMIT)),
            )
            self._gaze[k] = gaze
            looks.append(EyeLook(float(np.clip(closures[k], WIDEST, 1.0)), gaze))
        return looks[0], looks[1]

    def _blink(self, now: float) -> tuple[EyeLook, EyeLook]:
        self.measured = False
        c = self.blinker.closure(now)
        return EyeLook(c, self._gaze[0]), EyeLook(c, self._gaze[1])
