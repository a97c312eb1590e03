"""``tracker-server web-link``: the link a browser opens to watch, with what it needs in its fragment.

tracker-server web-link --page http://192.168.1.20:8080/ --psk-file show.key
tracker-server web-link --page http://192.168.1.20:8080/ --broker ws://broker:9222 --room show \
    --nats-user viewer --nats-password-file viewer.pass --psk-file show.key

Everything after ``#`` stays in the browser: browsers never send a link's fragment
to any server, so the key and the broker password reach only the page (docs/web.md).
Anyone holding the link holds them: share it as you would share the key file.
"""

from __future__ import annotations

import base64
import sys
from pathlib import Path
from urllib.parse import quote, urlsplit

from tracker_server.cli import UserError


def add_arguments(p) -> None:
    p.add_argument(
        "--page",
        default="http://127.0.0.1:8080/",
        metavar="URL",
        help="where the page is served: the daemon's --web address as the browser reaches it "
        "(default %(default)s; for a phone, this machine's network address)",
    )
    p.add_argument("--psk-file", type=Path, metavar="KEYFILE", help="the daemon's pre-shared key")
    p.add_argument("--broker", metavar="ws://HOST:PORT", help="a room: the NATS server's WebSocket listener")
    p.add_argument("--room", metavar="NAME", help="with --broker: the room")
    p.add_argument("--performer", metavar="NAME", help="with --broker: one performer (default: everyone)")
    p.add_argument("--nats-user", metavar="USER", help="with --broker: the viewers' broker user")
    p.add_argument("--nats-password-file", metavar="FILE", help="with --nats-user: its password")
    p.add_argument("--nats-token-file", metavar="FILE", help="with --broker: a broker token instead")


def link(args) -> str:
    """The page URL with its fragment (checked: a one-line UserError for anything wrong)."""
    from facecast_common.cli import nats_credentials_of
    from facecast_common.key_files import KeyFileError, load_psk
    from protocol import rooms

    page = urlsplit(args.page)
    if page.scheme not in ("http", "https") or not page.hostname or page.fragment:
        raise UserError(f"--page {args.page!r}: give the page's address, such as http://192.168.1.20:8080/")
    parts: list[tuple[str, str]] = []
    if args.broker is not None:
        b = urlsplit(args.broker)
        if b.scheme not in ("ws", "wss") or not b.hostname or b.path not in ("", "/"):
            raise UserError(
                f"--broker {args.broker!r}: give the NATS server's WebSocket listener, ws://HOST:PORT "
                "(its `websocket { port: ... }` block)"
            )
        if args.room is None:
            raise UserError("--broker needs --room NAME")
        try:
            rooms.check_name("room", args.room)
            if args.performer is not None:
                rooms.check_name("performer", args.performer)
            url = rooms.parse_room_url(f"nats://{b.hostname}/{args.room}")
            opts = rooms.connect_options(url, nats_credentials_of(url, args))
        except rooms.RoomError as e:
            raise UserError(str(e)) from None
        if "nkeys_seed_str" in opts or "user_credentials" in opts:
            raise UserError("the page takes a user and password or a token: not an nkey or creds file")
        parts += [("broker", args.broker.rstrip("/")), ("room", args.room)]
        if args.performer is not None:
            parts.append(("performer", args.performer))
        if "user" in opts:
            parts += [("user", opts["user"]), ("password", opts["password"])]
        elif "token" in opts:
            parts.append(("token", opts["token"]))
    else:
        for opt in ("room", "performer", "nats_user", "nats_password_file", "nats_token_file"):
            if getattr(args, opt) is not None:
                raise UserError(f"--{opt.replace('_', '-')} goes with --broker ws://HOST:PORT")
    if args.psk_file is not None:
        try:
            key = load_psk(args.psk_file)
        except KeyFileError as e:
            raise UserError(str(e)) from None
        parts.append(("key", base64.urlsafe_b64encode(key).decode().rstrip("=")))
    fragment = "&".join(f"{k}={quote(v, safe='')}" for k, v in parts)
    base = args.page.split("#", 1)[0]
    return base + (f"#{fragment}" if fragment else "")


def run(args) -> int:
    print(link(args), file=sys.stdout)
    return 0
