"""What an input source reports to the loop (stream reader or network client)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Packet:
    """A packet's bytes (calibration or frame).

    ``received_ns`` is ``time.monotonic_ns()`` when the bytes came off the socket, so
    the playback sees when a frame really arrived, not when the display loop polled.
    """

    data: bytes
    received_ns: int | None = None
    datagram: bool = False  # arrived over UDP (where only frames may come from)


@dataclass(frozen=True, slots=True)
class Session:
    """A session started (welcome received): frames from now on belong to it."""

    session_id: bytes
    frame_key: bytes | None = None  # with a key: this connection's frame key
    first_index: int | None = None  # the daemon's frame counter at WELCOME


@dataclass(frozen=True, slots=True)
class State:
    """Connection state for the overlay: connecting, connected, reconnecting in N s, ...

    ``performer``: a room's performer the state is about, said on the room's line
    while that performer has no place yet (None: the source's own connection)."""

    text: str
    performer: str | None = None


@dataclass(frozen=True, slots=True)
class TrackerState:
    """What the daemon's tracker is doing (from its STATUS): state and why, for the overlay."""

    state: str  # none | calibrated | tracked | dropped | searching
    reason: str = ""  # what it waits for, a recalibration countdown, why a frame dropped


@dataclass(frozen=True, slots=True)
class Warning:
    text: str


@dataclass(frozen=True, slots=True)
class Fatal:
    """The source cannot go on (and retrying would not help): the client exits with status 2."""

    text: str


@dataclass(frozen=True, slots=True)
class End:
    """The source has nothing more to give (end of a stream file)."""

    text: str
