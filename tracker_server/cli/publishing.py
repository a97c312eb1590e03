"""``serve --publish nats://HOST:4222 --room NAME``: the room flags, checked into a publisher factory.

The publisher itself (tracker_server.daemon.room_publisher) takes typed values:
the broker URL, the room, the performer and the ``nats.connect`` options. What
is wrong with the flags is said here, in terms of the flags, before anything is
opened.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from facecast_common.cli import CREDENTIAL_FLAGS, add_nats_arguments, nats_credentials
from facecast_common.errors import UserError
from protocol import rooms

if TYPE_CHECKING:
    from tracker_server.daemon.room_publisher import RoomPublisher

__all__ = ["RoomFlags", "add_room_arguments", "room_from_flags"]

PublisherFactory = Callable[[bytes, "bytes | None"], "RoomPublisher"]


@dataclass(frozen=True)
class RoomFlags:
    """``--publish``, ``--room``, ``--performer`` and the broker credential files, as given."""

    publish: str | None = None
    room: str | None = None
    performer: str | None = None
    nats_user: str | None = None
    nats_password_file: str | None = None
    nats_token_file: str | None = None
    nats_creds: str | None = None
    nats_nkey: str | None = None

    def credential_files(self) -> dict[str, str | None]:
        """The ``nats_*`` credential options by name."""
        return {
            "nats_user": self.nats_user,
            "nats_password_file": self.nats_password_file,
            "nats_token_file": self.nats_token_file,
            "nats_creds": self.nats_creds,
            "nats_nkey": self.nats_nkey,
        }


def add_room_arguments(p) -> None:
    g = p.add_argument_group("rooms: publish through a NATS broker (docs/scale.md)")
    g.add_argument(
        "--publish",
        metavar="nats://HOST:4222",
        help="also publish every frame and calibration to this NATS broker",
    )
    g.add_argument("--room", metavar="NAME", help="room to publish into (with --publish)")
    g.add_argument(
        "--performer", metavar="NAME", help="this performer's name in the room (default: this machine's name)"
    )
    add_nats_arguments(p)


def room_from_flags(flags: RoomFlags) -> PublisherFactory | None:
    """Check the room options; returns ``make(session_id, psk) -> RoomPublisher`` or None
    (UserError, one line, for anything wrong)."""
    from tracker_server.daemon.room_publisher import RoomPublisher, default_performer

    files = flags.credential_files()
    publish, room, performer = flags.publish, flags.room, flags.performer
    given = [CREDENTIAL_FLAGS[k] for k in CREDENTIAL_FLAGS if files.get(k)]
    if publish is None:
        for opt, val in (("--room", room), ("--performer", performer)):
            if val is not None:
                raise UserError(f"{opt} needs --publish nats://HOST:4222 (the broker to publish to)")
        if given:
            raise UserError(f"{given[0]} needs --publish nats://HOST:4222")
        return None
    try:
        url = rooms.parse_server_url(publish, "--publish")
        if room is None:
            raise rooms.RoomError(
                "--publish needs --room NAME: the room viewers connect to "
                "(animation-client --connect nats://HOST:4222/NAME)"
            )
        room_name = rooms.check_name("room", room)
        performer_name = rooms.check_name("performer", performer or default_performer())
        credentials = nats_credentials(
            url,
            user=flags.nats_user,
            password_file=flags.nats_password_file,
            token_file=flags.nats_token_file,
            creds=flags.nats_creds,
            nkey=flags.nats_nkey,
        )
        options = rooms.connect_options(url, credentials)
    except rooms.RoomError as e:
        raise UserError(str(e)) from None

    def make(session_id: bytes, psk: bytes | None) -> RoomPublisher:
        return RoomPublisher(
            url, room_name, performer_name, session_id=session_id, psk=psk, connect_options=options
        )

    return make
