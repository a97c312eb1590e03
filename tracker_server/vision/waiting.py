"""What the tracker waits for before it calibrates, said to the user without flooding.

In a live stream the performer is rarely neutral and frontal on the first
frame; calibration is tried on every frame until one passes, and meanwhile the
user is told what is missing ("looking for beads: found 11 of 14 markers, none
near the mouth corners; face the camera with a relaxed face"). The pipeline
puts that text in each frame's ``reason`` (and so in the daemon's STATUS);
:class:`Notice` decides when it is worth printing on stderr: when it says
something new, but not more than once per ``min_interval``, and again after
``repeat`` seconds if nothing changed. Pure: the caller passes the time.
"""

from __future__ import annotations

RELAX_HINT = "face the camera with a relaxed face"


def waiting_message(reason: str) -> str:
    """The user-facing text for a calibration refusal ``reason``."""
    r = reason.strip()
    if r.startswith("found 0 of") or r.startswith("bead colour"):
        return "looking for beads: " + r
    if r.startswith("found "):
        return f"looking for beads: {r}; {RELAX_HINT}"
    if RELAX_HINT in r or "face the camera" in r:
        return "looking for a face: " + r
    return f"looking for a face: {r}; {RELAX_HINT}"


class Notice:
    """Rate limiter for repeated status lines.

    Parameters
    ----------
    min_interval : float
        Seconds between two lines at least.
    repeat : float
        Seconds after which an unchanged line is said again.
    """

    def __init__(self, min_interval: float = 2.0, repeat: float = 10.0):
        self.min_interval = min_interval
        self.repeat = repeat
        self._last_text: str | None = None
        self._last_time: float | None = None

    def update(self, text: str, now: float) -> str | None:
        """The line to print now for ``text`` (``None``: stay quiet)."""
        if self._last_time is not None:
            since = now - self._last_time
            if since < self.min_interval:
                return None
            if text == self._last_text and since < self.repeat:
                return None
        self._last_text, self._last_time = text, now
        return text

    def reset(self) -> None:
        """Forget what was said (e.g. after a calibration)."""
        self._last_text = self._last_time = None
