"""The overlay's text: the stream, the tracker, frame counts, latency and the keys, in short lines."""

from __future__ import annotations

import textwrap
from typing import Any

from animation_client.playback.timeline import PlaybackSample

__all__ = ["overlay_lines"]

KEYS_LINE = "keys: O overlay  R recalibrate  E edit points  S save  Tab next  Esc quit"


def _fit(text: str, n: int) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def _tracker_lines(text: str, width: int = 66) -> list[str]:
    """The daemon's state and reason on at most two lines (what the performer must do
    is usually in the reason, so it is wrapped rather than cut at the first line)."""
    if not text:
        return []
    lines = textwrap.wrap(f"tracker: {text}", width, subsequent_indent="  ")
    if len(lines) > 2:
        lines = [lines[0], "  " + _fit(" ".join(ln.strip() for ln in lines[1:]), width - 2)]
    return lines


def overlay_lines(
    player: Any, sample: PlaybackSample | None, display_fps: float, jitter_ms: float | None = None
) -> list[str]:
    """The overlay's lines for ``player`` (a Player or a room's stage) at ``sample``.

    ``display_fps`` is the display's measured rate; ``jitter_ms`` the fixed
    jitter buffer if one was asked for (None: adaptive).
    """
    s = player.stats
    pb = player.playback
    buf = (
        f"+{1000 * pb.delay:.0f} ms {'fixed ' if jitter_ms is not None else ''}buffer, "
        f"jitter {1000 * pb.jitter:.1f} ms"
    )
    why = "recorded capture times" if not getattr(player.source, "live", True) else "no calibrated frame yet"
    lat = (
        f"latency from capture: n/a ({why})"
        if s.latency_ms is None
        else f"latency from capture: {s.latency_ms:.0f} ms ({buf})"
    )
    # Four short lines: the overlay sits in the band below the faces' chins.
    state = (
        s.source_state if len(s.source_state) <= 44 else (s.source_state[:20] + "..." + s.source_state[-21:])
    )
    return [
        f"stream: {state}   playback: {sample.state if sample else '-'}",
        *_tracker_lines(s.tracker_state),
        f"frames: {s.frame_rate:.0f}/s   applied {s.received}   dropped {s.dropped}   "
        f"loss {100 * s.loss:.1f}%   buffered {sample.buffered if sample else 0}",
        f"{lat}   display: {display_fps:.0f} fps",
        KEYS_LINE,
    ]
