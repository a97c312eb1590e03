"""What every input of the client offers the playback: one typed surface.

A stream file or pipe, a FAP file, a tracker daemon, one performer of a room,
the synthetic performer's stream: each is a :class:`Source`. The player polls
it once per display frame and never asks what kind of input it is.
"""

from __future__ import annotations

from typing import Protocol

from animation_client.input.events import End, Fatal, Packet, Session, State, TrackerState, Warning

InputEvent = Packet | Session | State | TrackerState | Warning | Fatal | End


class Source(Protocol):
    """An input source.

    Attributes
    ----------
    live : bool
        Capture times are on the wall clock now (a daemon, a room): latency from capture
        means something. False for recordings.
    name : str or None
        The performer it shows, when it is one performer of a room.
    """

    @property
    def live(self) -> bool: ...

    @property
    def name(self) -> str | None: ...

    def poll(self, now: float) -> list[InputEvent]:
        """The events that arrived by ``now``, without blocking."""
        ...

    def request_status(self) -> None:
        """Asked about once a second: refresh the tracker's state (a no-op where there is none)."""
        ...

    def rejected(self) -> dict[str, int]:
        """Input dropped before it reached the decoder, by reason (for the exit summary)."""
        ...

    def close(self) -> None:
        """Stop; no events after this."""
        ...


class QuietSource:
    """Defaults for a source with no tracker to ask and nothing dropped before decoding."""

    live = True
    name: str | None = None

    def request_status(self) -> None:
        """Nothing to ask."""

    def rejected(self) -> dict[str, int]:
        """Nothing dropped before decoding."""
        return {}

    def close(self) -> None:
        """Nothing to release."""
