"""Display timing: how fast frames come (:class:`FrameRateMeter`) and how long one takes to
draw (:class:`RenderLead`).

Both are pure: the caller passes the time (seconds on any monotonic clock), so
the same classes measure the display loop, the stream's arrivals and a test's
scripted clock.
"""

from __future__ import annotations

from collections import deque

__all__ = ["FrameRateMeter", "RenderLead"]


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
