"""Display timing: how fast frames come (:class:`FrameRateMeter`), how long one takes to
draw (:class:`RenderLead`) and when each display frame starts (:class:`DisplayClock`).

All are pure: the caller passes the time (seconds on any monotonic clock), so
the same classes measure the display loop, the stream's arrivals and a test's
scripted clock.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

__all__ = ["DisplayClock", "FrameRateMeter", "RenderLead"]


class FrameRateMeter:
    """Events per second: how many were counted in the last ``window_s`` seconds.

    Parameters
    ----------
    window_s : float
        Length of the counting window, seconds.
    initial : float or None
        The rate reported until the meter has run for one whole window (a
        display's nominal rate, say); None reports the count from the start.
    """

    def __init__(self, window_s: float = 1.0, initial: float | None = None):
        self.window_s = window_s
        self.initial = initial
        self._times: deque[float] = deque()
        self._first: float | None = None

    def add(self, t: float) -> None:
        """Count one event (a frame drawn, a frame arrived) at time ``t``."""
        if self._first is None:
            self._first = t
        self._times.append(t)

    def rate(self, now: float) -> float:
        """Events per second over the window ending at ``now``."""
        times = self._times
        while times and times[0] < now - self.window_s:
            times.popleft()
        if self.initial is not None and (self._first is None or now - self._first < self.window_s):
            return float(self.initial)
        return len(times) / self.window_s


class RenderLead:
    """How long a display frame takes from sampling to being drawn (seconds, smoothed).

    The loops sample the playback at ``now + lead``, the moment the frame will
    be seen, rather than at the moment rendering starts.
    """

    def __init__(self, initial: float = 0.005, gain: float = 0.1, most: float = 0.05):
        self.lead, self.gain, self.most = initial, gain, most

    def rendered(self, seconds: float) -> None:
        """Fold in how long the last frame took (capped at ``most``: a stall is not the norm)."""
        self.lead += (min(seconds, self.most) - self.lead) * self.gain


class DisplayClock:
    """Start times of display frames: the display's period, at the phase that shows frames soonest.

    A stream frame that becomes showable just after a display frame has started
    waits for the next one: on a fixed phase unrelated to the stream that is
    anything up to a whole period (half of one on average, 8 ms at 60 Hz). A loop
    free to choose when its frames start (offscreen rendering, a window without
    vsync) keeps the period but moves the phase to just after the moment the
    stream's frames become showable. It tells the clock those moments
    (:meth:`ready`); the clock keeps the last ``window_s`` seconds of them and
    aims its phase at the one that minimises their mean wait for the next frame
    start, ``slack_s`` after it, so that the frames of a steady stream are
    picked up at once and one that comes late waits, not the others. The phase
    moves only when that saves the frames more than ``slack_s`` on average, and
    then at most ``slew`` of a period per frame, so the cadence stays even.
    A camera rate that is a fraction of the display's (30 fps on 60 Hz) locks
    the same way, every other frame; frames at all phases (heavy jitter, no
    buffer) leave the phase where it is, which costs nothing. The loop tells
    the clock what it can know only from the stream, so its own drawing (which
    may delay the arrivals it sees on a busy machine) must be short of a period
    for the phase to hold: past that, frames start back to back.

    Parameters
    ----------
    period : float
        Display period, seconds.
    start : float
        When the first display frame starts.
    window_s : float
        How long a showable moment counts.
    slack_s : float
        How long after the aimed-at moment a frame starts (timer and hand-off slop).
    slew : float
        Largest phase move per display frame, as a share of the period.
    """

    def __init__(
        self,
        period: float,
        start: float = 0.0,
        window_s: float = 1.0,
        slack_s: float = 0.0005,
        slew: float = 0.1,
    ):
        if not period > 0:
            raise ValueError(f"the display period must be positive, got {period}")
        self.period, self.window_s, self.slack_s, self.slew = period, window_s, slack_s, slew
        self.next = start
        # (bounded, so that a room of many performers costs no more than a few streams)
        self._ready: deque[float] = deque(maxlen=128)

    def ready(self, t: float) -> None:
        """A stream frame can be shown by a display frame that starts at ``t`` or later."""
        self._ready.append(t)

    def aim(self) -> float | None:
        """The phase (seconds in ``[0, period)``) frames should start at, or None with no frames."""
        r = self._ready
        while r and r[0] < r[-1] - self.window_s:
            r.popleft()
        if not r:
            return None
        cand = np.mod(np.asarray(r) + self.slack_s, self.period)
        return float(cand[int(np.argmin(self._waits(cand)))])

    def _waits(self, starts: np.ndarray) -> np.ndarray:
        """Mean wait of the recent frames for the next start, for starts at each phase given."""
        phases = np.mod(np.asarray(self._ready), self.period)
        return np.mod(starts[:, None] - phases[None, :], self.period).mean(axis=1)

    def _gain(self, phase: float, aim: float) -> float:
        """How much less the frames would wait at the aim than at ``phase``, seconds."""
        now, best = self._waits(np.array([phase, aim]))
        return float(now - best)

    def advance(self, now: float) -> float:
        """The start of the next display frame (call once per frame, after drawing it, at ``now``).

        After a frame that overran its period the next starts at once, and the
        clock does not try to catch up the starts it missed in a burst.
        """
        p = self.period
        nxt = max(self.next + p, now)
        aim = self.aim()
        if aim is not None and self._gain(nxt % p, aim) > self.slack_s:
            off = math.remainder(aim - nxt % p, p)  # in [-p/2, p/2]
            nxt += min(max(off, -self.slew * p), self.slew * p)
        self.next = nxt
        return nxt
