"""The overlay's text: the stream, the tracker, frame counts, latency and the keys; and the state caption.

Pure: lines of text from a :class:`~animation_client.playback.player.Player` (or a
room's :class:`~animation_client.playback.stage.RoomStage`) and the sample shown.
Nothing is cut short: :func:`fit_lines` wraps each line at word boundaries to the
characters the panel holds (the window measures its font's advance), long
addresses and the daemon's reasons included, so every line is read in full.
"""

from __future__ import annotations

import re
import textwrap
from typing import Any

from animation_client.playback.timeline import PlaybackSample

__all__ = ["KEYS_LINE", "fit_lines", "overlay_lines", "state_caption"]

KEYS_LINE = "keys: O overlay  R recalibrate  E edit points  S save  Tab next  Esc quit"
ROOM_KEYS_LINE = "keys: O overlay  Esc quit"


def fit_lines(lines: list[str], width: int, indent: str = "  ") -> list[str]:
    """Each line wrapped at word boundaries to at most ``width`` characters (never cut).

    Continuation lines are indented by ``indent``; a single word longer than the
    width (a long address) is broken where it must be, as the only way to show it all.
    """
    width = max(8, int(width))
    out: list[str] = []
    for line in lines:
        if len(line) <= width:
            out.append(line)
            continue
        # A figure and its unit stay together ("31 ms", never "31" at one line's end and
        # "ms" starting the next): a no-break space, which textwrap does not split at.
        kept = _WITH_UNIT.sub("\\1\u00a0\\2", line)
        wrapped = textwrap.wrap(
            kept, width, subsequent_indent=indent, break_on_hyphens=False, drop_whitespace=True
        )
        out += [w.replace("\u00a0", " ") for w in wrapped] or [""]
    return out


_WITH_UNIT = re.compile(r"(\d) (ms|fps|s|kB/s|px)\b")


def _tracker_line(text: str) -> list[str]:
    """The daemon's state and reason (what the performer must do is in the reason)."""
    return [f"tracker: {text}"] if text else []


def _latency(player: Any, jitter_ms: float | None) -> str:
    s, pb = player.stats, player.playback
    if s.latency_ms is None:
        why = (
            "recorded capture times"
            if not getattr(player.source, "live", True)
            else "no calibrated frame yet"
        )
        return f"latency from capture: n/a ({why})"
    buf = (
        f"+{1000 * pb.delay:.0f} ms {'fixed ' if jitter_ms is not None else ''}buffer, "
        f"jitter {1000 * pb.jitter:.1f} ms"
    )
    return f"latency from capture: {s.latency_ms:.0f} ms ({buf})"


def overlay_lines(player: Any, sample: Any, display_fps: float, jitter_ms: float | None = None) -> list[str]:
    """The overlay's lines for ``player`` (a Player or a room's stage) at ``sample``.

    ``display_fps`` is the display's measured rate; ``jitter_ms`` the fixed
    jitter buffer if one was asked for (None: adaptive). A room gives a line for
    the broker and one or two for each performer, by name.
    """
    if hasattr(player, "players"):  # a room of several performers
        return _room_lines(player, sample, display_fps, jitter_ms)
    s = player.stats
    return [
        f"stream: {s.source_state}   playback: {sample.state if sample else '-'}",
        *_tracker_line(s.tracker_state),
        f"frames: {s.frame_rate:.0f}/s   applied {s.received}   dropped {s.dropped}   "
        f"loss {100 * s.loss:.1f}%   buffered {sample.buffered if sample else 0}",
        f"{_latency(player, jitter_ms)}   display: {display_fps:.0f} fps",
        KEYS_LINE,
    ]


def _room_lines(stage: Any, sample: Any, display_fps: float, jitter_ms: float | None) -> list[str]:
    lines = [f"room: {stage.stats.source_state}   display: {display_fps:.0f} fps"]
    samples = getattr(sample, "samples", None) or [None] * len(stage.players)
    for i, (name, p) in enumerate(zip(stage.names, stage.players)):
        who = name or f"place {i + 1}"
        if p is None:
            lines.append(f"{who}: {'waiting for this performer' if name else 'empty place'}")
            continue
        s = p.stats
        state = samples[i].state if i < len(samples) and samples[i] is not None else "-"
        lines.append(
            f"{who}: {state}   frames {s.frame_rate:.0f}/s   applied {s.received}   "
            f"dropped {s.dropped}   loss {100 * s.loss:.1f}%   {_latency(p, jitter_ms)}"
        )
        # The performer's session (its source's state) and what its tracker is doing.
        detail = [t for t in (s.source_state, s.tracker_state and f"tracker: {s.tracker_state}") if t]
        if detail:
            lines.append("  " + "   ".join(detail))
    lines.append(ROOM_KEYS_LINE)
    return lines


def state_caption(sample: PlaybackSample | None, stats: Any) -> str | None:
    """The caption over a face when it is not showing a live stream, or None while it is.

    While the daemon is connected but still looking for the performer's beads there
    is no stream yet because the tracker is searching: the caption says so, with the
    daemon's reason, instead of "no stream".
    """
    if sample is None:
        return None
    st = sample.state
    tracker = getattr(stats, "tracker_state", "") or ""
    searching = tracker.split(" ", 1)[0] in ("searching", "dropped")
    if st == "holding":
        return f"stream stopped: holding   tracker: {tracker}" if searching else "stream stopped: holding"
    if st == "easing":
        return (
            f"stream stopped: easing to neutral   tracker: {tracker}"
            if searching
            else "stream stopped: easing to neutral"
        )
    if st in ("neutral", "waiting"):
        if tracker and (searching or st == "waiting"):
            return f"tracker: {tracker}"
        return "no stream: neutral" if st == "neutral" else "waiting for the stream"
    return None
