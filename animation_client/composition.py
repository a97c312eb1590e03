"""Putting the client's playback together: an input, decoders, playback buffers, players.

The inputs (``animation_client.input``) only bring events; the playback
(``animation_client.playback``) only plays them. This module is where the two
meet: one :class:`Player` for a stream, a daemon or one room performer, or a
:class:`RoomStage` with a player per place for a whole room.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import IO

from animation_client.input.room import PerformerFeed, RoomSource
from animation_client.input.source import Source
from animation_client.options import ClientOptions
from animation_client.playback.decoder import Decoder, PerformerDump
from animation_client.playback.player import Player
from animation_client.playback.stage import MAX_PLACES, RoomStage
from animation_client.playback.timeline import Playback
from facecast_common.errors import UserError

MAX_WINDOW = 16384  # pixels: the widest OpenGL surface to ask for (Mesa's limit)

Say = Callable[[str], None]


def player_for(
    source: Source, decoder: Decoder, options: ClientOptions, warn: Say, info: Say | None
) -> Player:
    """One player of ``source``'s frames through ``decoder`` into a playback buffer."""
    if isinstance(source, PerformerFeed):  # a room performer: its receiver starts mid-show
        source.bind(decoder)
    return Player(
        source,
        decoder,
        Playback(options.playback.config()),
        warn=warn,
        info=info,
        head_pose=options.faces.head_motion,
    )


def room_stage(
    room: RoomSource,
    options: ClientOptions,
    psk: bytes | None,
    dump: IO[str] | None,
    warn: Say,
    info: Say | None,
) -> RoomStage:
    """A RoomStage for every performer of ``room``, sized by a roll call at start."""
    cfg = options.playback.config()  # jitter delay None: adaptive
    names = room.discover(0.5)
    places = options.room.performers or min(MAX_PLACES, max(1, len(names)))
    faces = 1 if options.faces.face != "both" else 2
    size = options.faces.size
    if not options.display.no_window and places * faces * size > MAX_WINDOW:
        raise UserError(
            f"{places} performers x {faces} faces x {size} px is wider than "
            f"{MAX_WINDOW} px: give a smaller --size, --face cartoon or morph, "
            "or fewer --performers"
        )

    def make_player(name: str) -> Player:
        decoder = Decoder(psk)
        if dump is not None:
            decoder.sinks.append(PerformerDump(dump, name))
        feed = room.feed(name)
        feed.bind(decoder)
        return Player(
            feed,
            decoder,
            Playback(cfg),
            warn=warn,
            info=(lambda text: info(text)) if info else None,
            head_pose=options.faces.head_motion,
        )

    return RoomStage(room, make_player, places, names, warn=warn, info=info, playback_config=cfg)
