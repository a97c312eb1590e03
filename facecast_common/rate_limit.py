"""A warning said at most once per interval, with a count of those held back.

An output to an app that is not running, or a camera that keeps failing, would
otherwise write the same line thirty times a second; the first one is said at
once, the rest are counted into the next.
"""

from __future__ import annotations

import logging
import math
import time

WARN_INTERVAL = 10.0  # seconds between two lines of the same warning


class RateLimitedWarning:
    """``warn(text)`` logs one line at most every ``interval`` s, saying how many were held back."""

    def __init__(
        self, logger: logging.Logger, prefix: str, interval: float = WARN_INTERVAL, clock=time.monotonic
    ):
        self.logger, self.prefix, self.interval, self.clock = logger, prefix, interval, clock
        self._last = -math.inf
        self.suppressed = 0
        self.count = 0

    def __call__(self, text: str) -> None:
        self.count += 1
        now = self.clock()
        if now - self._last < self.interval:
            self.suppressed += 1
            return
        more = f" ({self.suppressed} more like it since the last report)" if self.suppressed else ""
        self.logger.warning("%s: %s%s", self.prefix, text, more)
        self._last, self.suppressed = now, 0

    def reset(self) -> None:
        """The problem went away: the next one is reported at once."""
        self._last, self.suppressed = -math.inf, 0
