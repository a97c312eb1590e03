"""Room tests' helpers: a daemon publishing into a room, and viewers playing it in-process."""

from __future__ import annotations

import asyncio
import time

from daemon_support import make_daemon

from animation_client.input.room import RoomSource
from animation_client.playback.decoder import Decoder
from animation_client.playback.player import Player
from animation_client.playback.stage import RoomStage
from animation_client.playback.timeline import Playback
from protocol import rooms
from tracker_server.daemon.room_publisher import RoomPublisher


async def publishing_daemon(
    server_url: str, room="show", performer="alice", psk=None, options=None, first_index=0, **kw
):
    """A test daemon (60 fps stand-in tracker) that also publishes into ``room``.

    ``first_index``: the daemon's frame index starts there (a show that has run a while).
    """
    d = make_daemon(psk=psk, **kw)
    d.next_index = first_index
    d.room = RoomPublisher(
        rooms.parse_server_url(server_url),
        room,
        performer,
        session_id=d.session_id,
        psk=psk,
        connect_options=options,
        reconnect_wait=0.1,
    )
    await asyncio.to_thread(d.room.start)
    await d.start()
    return d


async def stop_daemon(d) -> None:
    await d.close()
    await asyncio.to_thread(d.room.close)


class Viewer:
    """The client's path without a window: RoomSource -> feed -> Player(Decoder, Playback).

    ``applied[name]`` lists the AcceptedFrame-like AppliedFrames in the order played.
    """

    def __init__(self, url: str, psk=None, options=None, places=4):
        self.url = rooms.parse_room_url(url)
        self.src = RoomSource(self.url, psk, options, reconnect_wait=0.1)
        self.applied: dict[str, list] = {}
        self.info: list[str] = []
        self.warnings: list[str] = []
        if self.url.performer is not None:
            feed = self.src.feed(self.url.performer, with_room_events=True)
            self.player = self._player(self.url.performer, feed, psk)
        else:
            self.player = RoomStage(
                self.src,
                lambda name: self._player(name, self.src.feed(name), psk),
                places,
                warn=self.warnings.append,
                info=self.info.append,
            )

    def _player(self, name, feed, psk):
        decoder = Decoder(psk)
        feed.bind(decoder)
        frames = self.applied.setdefault(name, [])
        decoder.sinks.append(lambda f, cal: frames.append(f))
        return Player(feed, decoder, Playback(), warn=self.warnings.append, info=self.info.append)

    def tick(self):
        return self.player.tick(time.monotonic())

    def decoders(self) -> dict:
        p = self.player
        if isinstance(p, RoomStage):
            return {n: pl.decoder for n, pl in zip(p.names, p.players) if pl is not None}
        return {self.url.performer: p.decoder}

    async def run_until(self, cond, timeout=5.0, what="condition"):
        deadline = time.monotonic() + timeout
        while not cond():
            self.tick()
            if self.player.fatal:
                raise AssertionError(f"viewer fatal: {self.player.fatal}")
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"timed out waiting for {what}; info={self.info[-5:]} warnings={self.warnings[-5:]}"
                )
            await asyncio.sleep(0.01)

    async def frames(self, name, n, timeout=5.0):
        await self.run_until(lambda: len(self.applied.get(name, [])) >= n, timeout, f"{n} frames of {name}")

    def close(self):
        self.src.close()


def in_order(frames) -> bool:
    idx = [f.index for f in frames]
    return all(b > a for a, b in zip(idx, idx[1:]))
