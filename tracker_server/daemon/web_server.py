"""``serve --web ADDR``: the viewer page and a WebSocket stream on one HTTP port.

One :class:`WebConnection` per TCP connection, an asyncio protocol over the
sans-I/O WebSocket layer of ``websockets`` (``websockets.server.ServerProtocol``):

- ``GET /`` (and the page's own files, listed once at start from the built
  ``web/dist``) answers the file and closes; anything else is 404. The answer
  carries a content security policy that lets the page load only its own
  files and talk only to WebSockets.
- ``GET /stream`` with a WebSocket upgrade starts a facecast session on that
  WebSocket: one packet per binary message, no length prefix, otherwise the
  session of the TCP/UDP clients run by the same
  :class:`~protocol.connection.ServerSession` (handshake, key proof, the
  connection's own frame key, message-rate limit, deadlines, client limits).
  SUBSCRIBE's port names nothing here: the frames come on the WebSocket.

Only a page from this daemon may open the stream: a browser's ``Origin`` must
name the host the request was sent to, and that host must be an IP address,
``localhost`` or this machine's own name (a page elsewhere cannot read a
loopback daemon's stream, nor reach it through a rebound DNS name). Clients
that send no ``Origin`` (not browsers) are served as any TCP client.

Frames are signed on the tracker thread with each viewer's key, handed to the
loop in one call per frame and written at once. A viewer that does not read
them is never queued for: while more than :data:`FRAME_BACKLOG` bytes wait for
it, its frames are dropped (counted), and one that stays behind for
:data:`BEHIND_S` is disconnected (``slow_reader``), as are TCP clients whose
buffer fills.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import socket
from pathlib import Path
from typing import TYPE_CHECKING

from websockets.datastructures import Headers
from websockets.frames import Frame, Opcode
from websockets.http11 import Request, Response
from websockets.server import ServerProtocol

import protocol
from protocol.session import LENGTH, MAX_MESSAGE_SIZE
from tracker_server.daemon.session_server import ClientConnection

if TYPE_CHECKING:
    from tracker_server.daemon.session_server import Hub

log = logging.getLogger("tracker_server.web")
# websockets' own lines ("HTTP response sent") would be one per page file: warnings only.
_ws_log = logging.getLogger("tracker_server.web.websocket")
_ws_log.setLevel(logging.WARNING)

STREAM_PATH = "/stream"
FRAME_BACKLOG = 8 * 1024  # bytes waiting for a viewer past which its frames are dropped
BEHIND_S = 5.0  # that far behind this long: disconnected as a slow reader
MAX_FILE = 4 * 1024 * 1024
CONTENT_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".txt": "text/plain; charset=utf-8",
}
SECURITY_HEADERS = (
    ("Content-Security-Policy", "default-src 'self'; connect-src 'self' ws: wss:; frame-ancestors 'none'"),
    ("X-Content-Type-Options", "nosniff"),
    ("Referrer-Policy", "no-referrer"),
    ("Cache-Control", "no-cache"),
)


class WebPageMissing(Exception):
    """The page was never built: one line naming what to run."""


def default_web_dir() -> Path:
    """Where scripts/setup.sh builds the page: ``web/dist`` beside the packages."""
    return Path(__file__).resolve().parents[2] / "web" / "dist"


class WebFiles:
    """The page's files, read once at start: path -> (content type, bytes)."""

    def __init__(self, root: Path | None = None):
        root = Path(root) if root is not None else default_web_dir()
        index = root / "index.html"
        if not index.is_file():
            raise WebPageMissing(
                f"--web: the viewer page is not built ({index} is missing); run scripts/setup.sh "
                "(it builds web/ with npm), or give its folder with --web-dir"
            )
        self.files: dict[str, tuple[str, bytes]] = {}
        for f in sorted(root.iterdir()):
            kind = CONTENT_TYPES.get(f.suffix)
            if kind is None or not f.is_file() or f.stat().st_size > MAX_FILE:
                continue
            self.files["/" + f.name] = (kind, f.read_bytes())
        self.files["/"] = self.files["/index.html"]

    def response(self, request: Request) -> Response:
        path = request.path.split("?", 1)[0]
        found = self.files.get(path)
        if found is None and path == "/favicon.ico":
            return _plain(204, "No Content", "")
        if found is None:
            return _plain(404, "Not Found", f"no such page: {path[:80]}\n")
        kind, body = found
        headers = Headers([("Content-Type", kind), *SECURITY_HEADERS])
        headers["Content-Length"] = str(len(body))
        headers["Connection"] = "close"
        return Response(200, "OK", headers, body)


def _plain(code: int, phrase: str, text: str) -> Response:
    body = text.encode()
    headers = Headers([("Content-Type", "text/plain; charset=utf-8"), *SECURITY_HEADERS])
    headers["Content-Length"] = str(len(body))
    headers["Connection"] = "close"
    return Response(code, phrase, headers, body)


def _own_names() -> frozenset[str]:
    name = socket.gethostname().lower()
    return frozenset({"localhost", name, name + ".local"})


OWN_NAMES = _own_names()


def _host_of(authority: str) -> str:
    """``HOST`` of ``HOST[:PORT]`` or ``[V6]:PORT``, lower-cased."""
    a = authority.strip().lower()
    if a.startswith("["):
        return a[1 : a.find("]")] if "]" in a else a
    return a.rsplit(":", 1)[0] if a.count(":") == 1 else a


def host_allowed(host: str) -> bool:
    """An IP address, ``localhost`` or this machine's name: not a name someone else's DNS can rebind."""
    h = _host_of(host)
    try:
        ipaddress.ip_address(h)
        return True
    except ValueError:
        return h in OWN_NAMES


def origin_refusal(request: Request) -> str | None:
    """Why the stream is refused to this request, or None when it may have it."""
    hosts = request.headers.get_all("Host")
    origins = request.headers.get_all("Origin")
    if len(hosts) != 1 or len(origins) > 1:
        return "one Host header (and at most one Origin) please"
    host = hosts[0]
    if not host_allowed(host):
        return f"the stream is served to this daemon's own addresses only, not to host {host[:80]!r}"
    if not origins:
        return None  # not a browser: served as any TCP client
    origin = origins[0]
    scheme, _, rest = origin.partition("://")
    if scheme not in ("http", "https") or rest.lower() != host.lower():
        return f"a page from {origin[:80]!r} may not open this daemon's stream (only its own page may)"
    return None


class WebConnection(ClientConnection):
    """One HTTP connection: a page file, or a facecast session over a WebSocket."""

    web = True

    def __init__(self, hub: Hub, files: WebFiles):
        super().__init__(hub)
        self.files = files
        self.ws = ServerProtocol(max_size=MAX_MESSAGE_SIZE, logger=_ws_log)
        self.upgraded = False
        self.behind_since: float | None = None
        self.frames_dropped = 0

    # ------------------------------------------------------------------ asyncio callbacks

    def connection_made(self, transport):
        self._take(transport)
        # The request must come as promptly as a handshake; admission waits for the upgrade.
        self._arm("handshake", self.limits.handshake_timeout)

    def data_received(self, data):
        if self.closing:
            return
        now = self._loop.time()
        if not self._read_allowed(now):
            self.hub.count("flooding")
            self._end("too many writes per second", abort=True)
            return
        self.ws.receive_data(data)
        for event in self.ws.events_received():
            if self.closing:
                break
            if isinstance(event, Request):
                try:
                    self._on_request(event)
                except Exception as e:  # a request no browser sends: refused, never a crash
                    self.hub.count("web_bad_request")
                    self.log(logging.INFO, "web %s:%d: bad request (%s)", *self.peer, type(e).__name__)
                    if self.ws.state is self.ws.state.CONNECTING:
                        self.ws.send_response(
                            _plain(400, "Bad Request", "a request this daemon cannot serve\n")
                        )
                    self._flush()
                    self._end("web_bad_request")
            elif not isinstance(event, Frame):
                continue  # (a server is never sent a response)
            elif event.opcode is Opcode.BINARY:
                self._on_message(bytes(event.data), event.fin, now)
            elif event.opcode is Opcode.TEXT or event.opcode is Opcode.CONT:
                self._refuse_message("the stream carries binary messages only (one packet each)")
        self._flush()
        if self.ws.close_expected() and not self.closing:
            self._begin_close("closed_by_peer")

    def eof_received(self):
        self.ws.receive_eof()
        self._flush()
        return super().eof_received()

    def connection_lost(self, exc):
        if not self.upgraded:
            self.closing = True  # a page request: never a client of the hub
            for t in self._timers.values():
                t.cancel()
            self._timers.clear()
            return
        super().connection_lost(exc)

    # ------------------------------------------------------------------ HTTP

    def _on_request(self, request: Request) -> None:
        path = request.path.split("?", 1)[0]
        if path != STREAM_PATH:
            self.ws.send_response(self.files.response(request))
            self._flush()
            self._end("page served")
            return
        why = origin_refusal(request)
        if why is not None:
            self.hub.count("web_origin")
            self.log(logging.INFO, "web %s:%d refused: %s", *self.peer, why)
            self.ws.send_response(_plain(403, "Forbidden", why + "\n"))
            self._flush()
            self._end("web_origin")
            return
        response = self.ws.accept(request)
        self.ws.send_response(response)
        self._flush()
        if response.status_code != 101:
            self.hub.count("web_bad_upgrade")
            self._end("web_bad_upgrade")
            return
        self.upgraded = True
        if not self.hub.admit(self):  # over the client limits: refused in an ERROR, then closed
            return
        self._arm("handshake", self.limits.handshake_timeout)  # the facecast handshake's own

    def _end(self, reason: str, abort: bool = False) -> None:
        self.closing = True
        self.close_reason = reason
        for name in list(self._timers):
            self._disarm(name)
        if self.transport is not None:
            if abort:
                self.transport.abort()
            else:
                self.transport.close()
                self._timers["grace"] = self._loop.call_later(self.limits.close_grace, self.transport.abort)

    # ------------------------------------------------------------------ facecast messages

    def _on_message(self, data: bytes, fin: bool, now: float) -> None:
        if not fin:
            self._refuse_message("a fragmented message: send each packet as one message")
            return
        # The same session, limits and counters as a TCP client's: the length prefix the
        # TCP framing would have carried is put back, so ServerSession's reader checks it.
        self._apply(self.session.feed(LENGTH.pack(len(data)) + data, now))

    def _refuse_message(self, why: str) -> None:
        self._apply(self.session.fail(protocol.ErrorCode.BAD_MESSAGE, why, "bad_message"))

    def send_framed(self, data: bytes) -> None:
        """One length-prefixed message as one WebSocket message, unless the viewer is too far behind."""
        if not self.upgraded or self.transport is None or self.transport.is_closing():
            return
        if self.transport.get_write_buffer_size() > self.limits.write_buffer_limit:
            self.hub.count("slow_reader")
            self.log(logging.INFO, "web viewer %s:%d dropped: not reading", *self.peer)
            self._begin_close("slow_reader", abort=True)
            return
        self.ws.send_binary(data[LENGTH.size :])
        self._flush()

    def send_frame(self, data: bytes, now: float) -> bool:
        """A frame, now, or dropped (never queued) while the viewer is behind; True if written."""
        t = self.transport
        if self.closing or t is None or t.is_closing():
            return False
        if t.get_write_buffer_size() > FRAME_BACKLOG:
            self.frames_dropped += 1
            if self.behind_since is None:
                self.behind_since = now
            elif now - self.behind_since > BEHIND_S:
                self.hub.count("slow_reader")
                self.log(logging.INFO, "web viewer %s:%d dropped: %.0f s behind", *self.peer, BEHIND_S)
                self._begin_close("slow_reader", abort=True)
            return False
        self.behind_since = None
        self.ws.send_binary(data)
        for chunk in self.ws.data_to_send():
            if chunk:
                t.write(chunk)
        return True

    def _begin_close(self, reason: str, abort: bool = False) -> None:
        if self.upgraded and not abort and not self.closing and self.transport is not None:
            try:
                self.ws.send_close(1000 if reason in ("bye", "shutdown") else 1008, reason[:100])
                self._flush()
            except Exception:  # the WebSocket may be closing already
                pass
        super()._begin_close(reason, abort)

    def _flush(self) -> None:
        t = self.transport
        if t is None or t.is_closing():
            return
        for chunk in self.ws.data_to_send():
            if chunk:
                t.write(chunk)
            elif t.can_write_eof():
                t.write_eof()


async def start_web(loop: asyncio.AbstractEventLoop, hub: Hub, sock: socket.socket, files: WebFiles):
    """Serve page and stream requests on the listening socket ``sock``; returns the asyncio server."""
    return await loop.create_server(lambda: WebConnection(hub, files), sock=sock, backlog=128)


__all__ = [
    "BEHIND_S",
    "FRAME_BACKLOG",
    "STREAM_PATH",
    "WebConnection",
    "WebFiles",
    "WebPageMissing",
    "host_allowed",
    "origin_refusal",
    "start_web",
]
