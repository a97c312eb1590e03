"""How long to hold frames before showing them: transit statistics of a timestamped stream.

Pure: every call gets the local arrival time (seconds, any monotonic origin)
and the frame's *transit*, ``arrival - capture``, which mixes the clock offset
between the two machines with the real network and processing delay. Only
differences of transits mean anything, and that is all this module uses.

Two estimates, both updated per arrival:

* :class:`InterarrivalJitter` is RFC 3550's (section 6.4.1, appendix A.8):
  ``J += (|D| - J) / 16`` with ``D`` the change in transit between consecutive
  arrivals. It is the figure RTP receivers report, a smoothed mean deviation,
  and it is what the overlay shows.
* :class:`PlayoutDelay` decides the buffer. A mean deviation says nothing
  about the tail that makes frames late, so it keeps the transits of the last
  ``window_s`` seconds in order: the smallest is the *base* (the least delayed
  frame: clock offset plus the fixed part of the path), and the delay is the
  ``quantile`` of the excess over it plus a small margin. It grows on the very
  arrival that shows more jitter and shrinks back once the jittery arrivals
  have left the window. Late frames beyond the quantile are the playback's to
  bridge (it extrapolates). On loopback and a quiet LAN the excess is a
  millisecond or two, so the buffer is close to zero.

A fixed delay (``fixed_s``, the client's ``--jitter-ms``) replaces the quantile;
the base still follows the stream.
"""

from __future__ import annotations

from bisect import bisect_left, insort
from collections import deque


class InterarrivalJitter:
    """RFC 3550 interarrival jitter, seconds (``J`` in appendix A.8, in seconds not RTP units)."""

    gain = 1.0 / 16.0

    def __init__(self):
        self.value = 0.0
        self._last: float | None = None

    def update(self, transit: float) -> float:
        if self._last is not None:
            self.value += (abs(transit - self._last) - self.value) * self.gain
        self._last = transit
        return self.value

    def reset(self) -> None:
        self.value, self._last = 0.0, None


class PlayoutDelay:
    """Base transit and playout delay from the transits of the last ``window_s`` seconds.

    Parameters
    ----------
    window_s : float
        How long an arrival counts. Longer is steadier, shorter forgets a burst sooner.
    quantile : float
        Share of frames that should arrive before they are needed.
    margin_s : float
        Added to the quantile (scheduling slop on the receiving side).
    max_delay_s : float
        Upper bound of the adaptive delay (a broken path must not freeze the face for seconds).
    fixed_s : float or None
        A fixed delay instead of the adaptive one.
    """

    def __init__(
        self,
        window_s: float = 2.0,
        quantile: float = 0.95,
        margin_s: float = 0.001,
        max_delay_s: float = 0.25,
        fixed_s: float | None = None,
    ):
        if not 0.0 < quantile <= 1.0:
            raise ValueError(f"quantile must be in (0, 1], got {quantile}")
        self.window_s, self.quantile, self.margin_s = window_s, quantile, margin_s
        self.max_delay_s, self.fixed_s = max_delay_s, fixed_s
        self.jitter = InterarrivalJitter()
        self._recent: deque[tuple[float, float]] = deque()  # (arrival, transit), arrival order
        self._sorted: list[float] = []  # the same transits, ascending

    def update(self, transit: float, now: float) -> None:
        """One arrival at local time ``now`` with transit ``now - capture``, seconds."""
        self.jitter.update(transit)
        self._recent.append((now, transit))
        insort(self._sorted, transit)
        horizon = now - self.window_s
        recent, srt = self._recent, self._sorted
        while len(recent) > 1 and recent[0][0] < horizon:
            _, old = recent.popleft()
            del srt[bisect_left(srt, old)]

    def reset(self) -> None:
        self.jitter.reset()
        self._recent.clear()
        self._sorted.clear()

    @property
    def samples(self) -> int:
        return len(self._sorted)

    @property
    def base(self) -> float | None:
        """Smallest transit in the window, seconds (None before the first arrival)."""
        return self._sorted[0] if self._sorted else None

    @property
    def spread(self) -> float:
        """The ``quantile`` of the transits above the base, seconds."""
        s = self._sorted
        if not s:
            return 0.0
        k = min(len(s) - 1, int(self.quantile * (len(s) - 1) + 0.5))
        return s[k] - s[0]

    @property
    def delay(self) -> float:
        """Playout delay after the base, seconds."""
        if self.fixed_s is not None:
            return self.fixed_s
        return min(self.max_delay_s, self.spread + self.margin_s)
