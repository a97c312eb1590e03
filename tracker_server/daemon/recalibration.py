"""A recalibration countdown: "hold a relaxed face: 3, 2, 1", then calibrate.

Recalibrating on the very frame the user asks for it would calibrate on a face
that is busy pressing a key. The countdown gives the performer time to settle
into a relaxed, frontal face; the tracker then calibrates on the first frame
after it that passes. Sans-I/O: the caller passes ``now`` (seconds, any
monotonic clock), so the preview, the daemon and the tests share it.
"""

from __future__ import annotations

import math

PROMPT = "hold a relaxed face, looking at the camera"


class Countdown:
    """Counts down ``seconds`` from :meth:`start`; :meth:`poll` says when it is over.

    Parameters
    ----------
    seconds : float
        Length of the countdown (> 0).
    """

    def __init__(self, seconds: float = 3.0):
        if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
            raise ValueError(f"countdown must be a positive number of seconds, got {seconds!r}")
        self.seconds = float(seconds)
        self._end: float | None = None

    @property
    def running(self) -> bool:
        return self._end is not None

    def start(self, now: float) -> None:
        """Start (or restart) the countdown at ``now``."""
        self._end = float(now) + self.seconds

    def cancel(self) -> None:
        self._end = None

    def remaining(self, now: float) -> int | None:
        """Whole seconds left, rounded up (3, 2, 1), or None when not running."""
        if self._end is None:
            return None
        return max(1, math.ceil(self._end - now - 1e-9))

    def text(self, now: float) -> str:
        """What to show the performer, or "" when not running."""
        left = self.remaining(now)
        return "" if left is None else f"{PROMPT}: {left}"

    def poll(self, now: float) -> bool:
        """True exactly once, on the first call at or after the end; then not running."""
        if self._end is not None and now >= self._end:
            self._end = None
            return True
        return False
