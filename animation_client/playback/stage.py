"""A room with several performers, side by side: one Player per place, one window.

``--connect nats://HOST:4222/ROOM`` (no performer) plays everyone in the room.
Each performer who appears takes the next free place (in the order they were
found; a roll call at start-up sizes the window), with its own decoder,
receiver, jitter buffer and faces, so one performer's loss or re-calibration
never touches another's. :class:`RoomStage` has the surface of a Player that
the app's loops use (``tick``, ``stats``, ``fatal``, ``ended``), and its
samples carry one expression per place; :class:`PlaceView` hands each face
its own performer's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from animation_client.input.events import Fatal, State, Warning
from animation_client.playback.player import Player, Stats
from animation_client.playback.timeline import Playback, PlaybackSample

MAX_PLACES = 8


@dataclass
class RoomSample:
    """The samples of every place; ``params``/``pose`` are per place (PlaceView picks one)."""

    samples: list[PlaybackSample]

    @property
    def params(self):
        return [s.params for s in self.samples]

    @property
    def pose(self):
        return [s.pose for s in self.samples]

    @property
    def eyes(self):
        return [s.eyes for s in self.samples]

    @property
    def state(self) -> str:
        states = [s.state for s in self.samples]
        for st in ("playing", "holding", "easing", "neutral"):
            if st in states:
                return st
        return "waiting"

    @property
    def buffered(self) -> int:
        return sum(s.buffered for s in self.samples)


class PlaceView:
    """A face view showing the performer of one place."""

    _OWN = ("view", "place", "name")

    def __init__(self, view, place: int):
        object.__setattr__(self, "view", view)
        object.__setattr__(self, "place", place)
        object.__setattr__(self, "name", view.name)

    def __getattr__(self, item):  # canvas, face, edit, editor... of the wrapped view
        return getattr(self.view, item)

    def __setattr__(self, item, value):  # edit mode, a rebuilt face: the wrapped view's
        if item in self._OWN:
            object.__setattr__(self, item, value)
        else:
            setattr(self.view, item, value)

    def update(self, params, now: float, pose=None, eyes=None) -> None:
        if isinstance(params, list):
            params = params[self.place]
            pose = pose[self.place] if isinstance(pose, list) else None
            eyes = eyes[self.place] if isinstance(eyes, list) else None
        self.view.update(params, now, pose, eyes)

    def draw(self, r) -> None:
        self.view.draw(r)


class RoomStage:
    """Players for the performers of one room, in ``places`` places.

    Parameters
    ----------
    room : RoomSource
    make_player : callable(name) -> Player
        A player wired to ``room.feed(name)`` with its own decoder and playback.
    places : int
    names : list of str
        Performers known at start (the roll call): their places are kept for them, in this
        order, until their calibration is accepted (the roll call itself proves nothing).
    """

    live = True

    def __init__(self, room, make_player, places: int, names=(), warn=print, info=None, playback_config=None):
        self.room, self.make_player = room, make_player
        self.warn, self.info = warn, info
        self.players: list[Player | None] = [None] * places
        self.names: list[str | None] = [None] * places
        self._empty = [Playback(playback_config) if playback_config else Playback() for _ in range(places)]
        self.refused: set[str] = set()
        self.stats = Stats()
        self.fatal: str | None = None
        self.ended = False
        self._connected_once = False
        self.ready: list[float] = []  # every place's Player.ready of the last tick
        for i, name in enumerate(list(names)[:places]):
            self.names[i] = name

    def _place(self, name: str) -> None:
        """A performer whose session started: its kept place, or the next free one."""
        if name in self.refused:
            return
        if name in self.names:
            i = self.names.index(name)
            if self.players[i] is not None:
                return
        elif None in self.names:
            i = self.names.index(None)
        else:
            self.refused.add(name)
            self.room.ignored.add(name)  # nobody shows it: do not queue its frames
            self.warn(
                f"performer {name} joined the room but all {len(self.names)} places are "
                f"taken (--performers N makes more)"
            )
            return
        self.names[i] = name
        self.players[i] = self.make_player(name)
        if self.info is not None:
            self.info(f"performer {name} in place {i + 1}")

    def tick(self, now: float, display_at: float | None = None) -> RoomSample:
        """Take every place's input due at ``now``; sample each for ``display_at`` (Player.tick)."""
        for ev in self.room.poll_room():
            if isinstance(ev, State):
                if ev.performer is None:  # the broker's connection, not a performer's news
                    self.stats.source_state = ev.text
                    self._connected_once |= ev.text.startswith("connected")
                if self.info is not None and (self._connected_once or not ev.text.startswith("connecting")):
                    self.info(ev.text)
            elif isinstance(ev, Warning):
                self.warn(ev.text)
            elif isinstance(ev, Fatal):
                self.fatal = ev.text
        q = self.room.new_performers
        while not q.empty():
            self._place(q.get_nowait())
        samples = []
        for i, p in enumerate(self.players):
            if p is None:
                samples.append(self._empty[i].sample(now if display_at is None else display_at))
            else:
                samples.append(p.tick(now, display_at))
                if p.fatal and self.fatal is None:
                    self.fatal = p.fatal
        self._sum_stats()
        self.ready = [r for p in self.players if p is not None for r in p.ready]
        return RoomSample(samples)

    def _sum_stats(self) -> None:
        s = self.stats
        players = [p for p in self.players if p is not None]
        s.frame_rate = sum(p.stats.frame_rate for p in players)
        s.received = sum(p.stats.received for p in players)
        s.dropped = sum(p.stats.dropped for p in players)
        lost = sum(p.decoder.receiver.lost for p in players)
        total = lost + sum(p.decoder.receiver.accepted for p in players)
        s.loss = lost / total if total else 0.0
        lat = [p.stats.latency_ms for p in players if p.stats.latency_ms is not None]
        s.latency_ms = float(np.max(lat)) if lat else None

    def summary_line(self) -> str:
        parts = []
        for name, p in zip(self.names, self.players):
            if p is None:
                continue
            d = p.decoder
            rejected = ", ".join(f"{k} {v}" for k, v in sorted(d.dropped.items())) or "none"
            parts.append(
                f"{name}: applied {d.applied} frames, lost {d.receiver.lost}, "
                f"rejected {sum(d.dropped.values())} ({rejected})"
            )
        return "; ".join(parts) or "no performer appeared in the room"

    def close(self) -> None:
        self.room.close()
