"""A VTube Studio plugin: facecast drives a Live2D model's default input parameters over VTS's public API.

VTube Studio (VTS) runs a WebSocket server (``ws://localhost:8001`` by
default; "Allow Plugin API access" must be on in its settings). Every message
is a JSON text frame::

    {"apiName": "VTubeStudioPublicAPI", "apiVersion": "1.0", "requestID": "...",
     "messageType": "...Request", "data": {...}}

The plugin's flow (VTS public API README, "Authentication" and "Feeding in
data for default or custom parameters"):

1. ``AuthenticationTokenRequest`` (pluginName, pluginDeveloper): VTS shows the
   user a pop-up; "Allow" answers ``AuthenticationTokenResponse`` with
   ``authenticationToken``, "Deny" answers ``APIError`` errorID 50. The token
   is kept in a file only its owner can read (:func:`save_token`), so the user
   approves facecast once.
2. ``AuthenticationRequest`` (the same names and the token) on every
   connection: ``AuthenticationResponse`` ``authenticated`` true, or false
   when the token was revoked (facecast forgets it and asks again, once).
3. ``InjectParameterDataRequest`` per frame: ``faceFound`` and
   ``parameterValues`` ``[{"id", "value"}]``, values in [-1e6, 1e6]. VTS
   releases a parameter not sent for a second, so a stalled tracker hands the
   model back to VTS's own tracking.

Which VTS parameter gets which facecast quantity is a table
(:data:`interop.vts_table.DEFAULT_TABLE`, docs/interop.md), tunable per parameter in the
mapping TOML file's ``[vts.parameters.ID]`` tables.

:class:`VtsSession` is the protocol without I/O (messages in, messages and
events out); :class:`VtsOutput` is the thin asyncio + ``websockets`` adapter
that runs it in its own thread, reconnects by itself and never blocks the
tracker: frames are handed over through a one-frame slot, and at most
:data:`MAX_IN_FLIGHT` injections wait for an answer before frames are
skipped (counted).
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import asyncio

import numpy as np

from facecast_common.rate_limit import RateLimitedWarning
from protocol.layout import EXPRESSION

from .blendshapes import SHAPES, Mapping, performer_angles, weights
from .measured import HeadHold, measured_params
from .vts_table import (
    DEFAULT_TABLE,
    VALUE_LIMIT,
    VTS_DEFAULT_PARAMETERS,
    VtsParam,
    sources,
    vts_table_from_dict,
)

log = logging.getLogger("interop.vts")

API_NAME = "VTubeStudioPublicAPI"
API_VERSION = "1.0"
DEFAULT_PORT = 8001
PLUGIN_NAME = "facecast"  # 3..32 characters (API)
PLUGIN_DEVELOPER = "facecast project"
MAX_IN_FLIGHT = 4  # injections awaiting an answer before frames are skipped
# What a VTube Studio server may send, bounded: the answers this plugin reads are a few
# hundred bytes, one per request. A server beyond these is not VTS behaving (a bug, or a
# hostile program on the port): its connection is closed and retried later, with back-off,
# so it can neither end the output nor take the daemon's CPU from the tracker.
MAX_MESSAGE = 64 * 1024  # bytes per message (websockets refuses larger ones unread)
MAX_DEPTH = 32  # JSON nesting (the API's messages nest three deep)
MAX_MESSAGES_PER_S = 300  # answers to at most 240 injections a second, and events
MAX_BYTES_PER_S = 256 * 1024  # VTS answers 240 injections a second in about 50 KB

# APIError errorIDs used here (VTS Files/ErrorID.cs).
ERR_API_ACCESS_DEACTIVATED = 1
ERR_REQUIRES_AUTHENTICATION = 8
ERR_TOKEN_REQUEST_DENIED = 50
ERR_TOKEN_REQUEST_ONGOING = 51


SOURCES = sources(SHAPES)


def parameter_values(params, head_pose, mapping: Mapping, image_size=None, eyes=None) -> list[dict]:
    """``parameterValues`` for one frame: ``[{"id": ID, "value": v}]``; a NaN source is left out.

    Parameters
    ----------
    params : array_like, shape (14, 2)
    head_pose : protocol.HeadPose or None
    image_size : (width, height) or None
        Of the calibration, to express the head's image shift in half-image units.
    eyes : protocol.Eyes or None
        The measured eyes: the eye parameters are sent only from a measured eye.
    """
    table = mapping.vts if mapping.vts is not None else DEFAULT_TABLE
    w = weights(params, mapping, eyes)
    if head_pose is not None and mapping.head:
        a = performer_angles(head_pose, mapping.mirror)
        g = mapping.head_gain
        a = (g[0] * a[0], g[1] * a[1], g[2] * a[2])
        wdt, hgt = image_size or (640, 480)
        left = -1.0 if mapping.mirror else 1.0  # unmirrored: image right is the performer's left
        pos = (left * head_pose.x / (wdt / 2), -head_pose.y / (hgt / 2), head_pose.scale - 1.0)
    else:
        a = pos = (math.nan,) * 3
    out = []
    for prm in table:
        if not prm.enabled:
            continue
        raw = SOURCES[prm.source][1](w, a, pos)
        if raw == raw:
            out.append({"id": prm.id, "value": round(prm.value(raw), 5)})
    return out


# --------------------------------------------------------------------------- messages


def request(message_type: str, data: dict | None = None, request_id: str | None = None) -> dict:
    """One API request envelope."""
    msg: dict[str, Any] = {
        "apiName": API_NAME,
        "apiVersion": API_VERSION,
        "requestID": request_id or message_type[:64],
        "messageType": message_type,
    }
    if data is not None:
        msg["data"] = data
    return msg


def token_request(icon_b64: str | None = None) -> dict:
    data = {"pluginName": PLUGIN_NAME, "pluginDeveloper": PLUGIN_DEVELOPER}
    if icon_b64:
        data["pluginIcon"] = icon_b64
    return request("AuthenticationTokenRequest", data, "facecast-token")


def authentication_request(token: str) -> dict:
    return request(
        "AuthenticationRequest",
        {"pluginName": PLUGIN_NAME, "pluginDeveloper": PLUGIN_DEVELOPER, "authenticationToken": token},
        "facecast-auth",
    )


def inject_request(values: list[dict], face_found: bool, n: int) -> dict:
    return request(
        "InjectParameterDataRequest",
        {"faceFound": bool(face_found), "mode": "set", "parameterValues": values},
        f"facecast-{n}",
    )


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')


def check_depth(text: str, limit: int = MAX_DEPTH) -> None:
    """ValueError when ``text`` nests JSON deeper than ``limit``, checked before the parser
    recurses (brackets inside strings do not count)."""
    if text.count("[") + text.count("{") <= limit:
        return
    depth = 0
    for m in re.finditer(r"[\[{\]}]", _JSON_STRING.sub("", text)):
        depth += 1 if m.group() in "[{" else -1
        if depth > limit:
            raise ValueError(f"JSON nested deeper than {limit}")


class InboundBudget:
    """Messages and bytes a server may send per second (sans-I/O: ``now`` in seconds).

    ``take(size, now)`` is False once either budget of the current one-second window is
    spent: the caller closes the connection."""

    def __init__(self, messages: int = MAX_MESSAGES_PER_S, nbytes: int = MAX_BYTES_PER_S):
        self.messages, self.nbytes = messages, nbytes
        self._start = -math.inf
        self._n = self._b = 0

    def take(self, size: int, now: float) -> bool:
        if now - self._start >= 1.0:
            self._start, self._n, self._b = now, 0, 0
        self._n += 1
        self._b += size
        return self._n <= self.messages and self._b <= self.nbytes


class VtsSession:
    """The plugin protocol without I/O.

    ``opened()`` and ``received(text)`` return messages to send (dicts);
    events for the adapter accumulate in ``events`` as ``(kind, detail)``:
    ``("token", TOKEN)`` to store, ``("forget_token", "")``, ``("ready", "")``,
    ``("waiting_for_user", "")``, ``("denied", message)`` (stop: the user said
    no), ``("error", message)`` (a failed injection or request; keep going),
    ``("close", reason)`` (drop the connection and reconnect later).
    """

    def __init__(self, token: str | None = None):
        self.token = token
        self.state = "closed"
        self.in_flight = 0
        self.sent = 0
        self.answered = 0
        self.skipped = 0
        self.events: list[tuple[str, str]] = []
        self._asked_token = False

    def opened(self) -> list[dict]:
        self.in_flight = 0
        self._asked_token = False
        if self.token:
            self.state = "authenticating"
            return [authentication_request(self.token)]
        return self._ask_token()

    def _ask_token(self) -> list[dict]:
        self.state = "requesting token"
        self._asked_token = True
        self.events.append(("waiting_for_user", ""))
        return [token_request()]

    def received(self, text) -> list[dict]:
        try:
            if not isinstance(text, str):
                raise TypeError  # the API speaks text frames only
            if len(text) > MAX_MESSAGE:
                raise ValueError
            check_depth(text)
            msg = json.loads(text)
            kind = msg["messageType"]
            data = msg.get("data") or {}
            if not isinstance(kind, str) or not isinstance(data, dict):
                raise TypeError
        except (ValueError, TypeError, KeyError, RecursionError):
            self.events.append(("error", f"unreadable message from VTube Studio: {str(text)[:80]!r}"))
            return []
        if kind == "InjectParameterDataResponse":
            self.in_flight = max(self.in_flight - 1, 0)
            self.answered += 1
            return []
        if kind == "AuthenticationTokenResponse":
            token = data.get("authenticationToken")
            if not isinstance(token, str) or not token or len(token) > 1024:
                self.events.append(("close", "VTube Studio sent no usable token"))
                return []
            self.token = token
            self.events.append(("token", token))
            self.state = "authenticating"
            return [authentication_request(token)]
        if kind == "AuthenticationResponse":
            if data.get("authenticated") is True:
                self.state = "ready"
                self.events.append(("ready", ""))
                return []
            self.token = None
            self.events.append(("forget_token", ""))
            if self._asked_token:  # a token just granted does not work: do not pester the user
                self.events.append(
                    (
                        "close",
                        "VTube Studio refused the token it had just granted: "
                        + str(data.get("reason", ""))[:120],
                    )
                )
                return []
            return self._ask_token()
        if kind == "APIError":
            return self._error(data, msg.get("requestID", ""))
        return []  # answers and events this plugin does not use

    def _error(self, data: dict, request_id) -> list[dict]:
        eid = data.get("errorID")
        text = str(data.get("message", ""))[:160]
        if isinstance(request_id, str) and request_id.startswith("facecast-") and request_id[9:].isdigit():
            self.in_flight = max(self.in_flight - 1, 0)
        if eid == ERR_TOKEN_REQUEST_DENIED:
            self.state = "denied"
            self.events.append(("denied", text or "the user denied access"))
        elif eid == ERR_TOKEN_REQUEST_ONGOING:
            pass  # the pop-up is already showing: keep waiting for the user
        elif eid == ERR_REQUIRES_AUTHENTICATION:
            self.state = "closed"
            self.events.append(("close", "VTube Studio asks to authenticate again"))
        elif eid == ERR_API_ACCESS_DEACTIVATED:
            self.events.append(
                (
                    "close",
                    "the plugin API is off in VTube Studio: turn on "
                    "'Allow Plugin API access' in its settings",
                )
            )
        else:
            self.events.append(("error", f"VTube Studio error {eid}: {text}"))
        return []

    def inject(self, values: list[dict], face_found: bool) -> dict | None:
        """The injection for a frame, or None (not authenticated yet, or too many unanswered)."""
        if self.state != "ready" or not values:
            return None
        if self.in_flight >= MAX_IN_FLIGHT:
            self.skipped += 1
            return None
        self.in_flight += 1
        self.sent += 1
        return inject_request(values, face_found, self.sent % 1_000_000)


# --------------------------------------------------------------------------- token file


def config_dir(platform: str | None = None, env=None) -> Path:
    """Where facecast keeps per-user state: %APPDATA%\\facecast, ~/Library/Application Support/facecast, ~/.config/facecast."""
    platform = platform or sys.platform
    env = os.environ if env is None else env
    if platform.startswith("win"):
        base = env.get("APPDATA") or str(Path.home() / "AppData" / "Roaming")
        return Path(base) / "facecast"
    if platform == "darwin":
        return Path.home() / "Library" / "Application Support" / "facecast"
    return Path(env.get("XDG_CONFIG_HOME") or Path.home() / ".config") / "facecast"


def default_token_path() -> Path:
    return config_dir() / "vts-token.json"


def load_token(path: Path, key: str) -> str | None:
    """The token stored for ``key`` (``host:port``), or None; an unreadable file is ignored with a warning."""
    try:
        doc = json.loads(Path(path).read_text("utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError, UnicodeDecodeError) as e:
        log.warning(
            "VTube Studio token file %s is unreadable (%s); asking VTube Studio for a new one", path, e
        )
        return None
    tok = doc.get(key) if isinstance(doc, dict) else None
    return tok if isinstance(tok, str) and tok else None


def save_token(path: Path, key: str, token: str | None) -> None:
    """Store (or, with None, remove) ``key``'s token; the file is readable by its owner only.

    Written through :func:`facecast_common.safe_output.write_atomic` (a private
    temporary file beside it, created exclusively, moved over the old one), so a
    crash never leaves half a file and no other local user can plant the name.
    On Windows the folder (%APPDATA%) is already private to the user.
    """
    from facecast_common.safe_output import write_atomic

    path = Path(path)
    if path.exists() and not path.is_file():
        raise OSError(f"{path} is not a regular file; give --vts-token a file path")
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)  # ~/.config/facecast: the user's only
    try:
        doc = json.loads(path.read_text("utf-8"))
        if not isinstance(doc, dict):
            doc = {}
    except (OSError, ValueError, UnicodeDecodeError):
        doc = {}
    if token is None:
        doc.pop(key, None)
    else:
        doc[key] = token
    try:
        write_atomic(path, json.dumps(doc), private=True)
    except ValueError as e:  # a link or a file of another user: refused, not written
        raise OSError(str(e)) from None


# --------------------------------------------------------------------------- the adapter


@dataclass
class VtsStats:
    frames_offered: int = 0
    injected: int = 0
    answered: int = 0
    skipped: int = 0
    connects: int = 0
    errors: int = 0
    flooded: int = 0  # connections closed for sending more than the inbound budget
    state: str = "starting"
    last_error: str = ""
    events: list = field(default_factory=list)


class VtsOutput:
    """Runs a :class:`VtsSession` against ``ws://host:port`` in its own thread.

    ``offer(frame)`` (any thread, never blocks) hands over the newest frame
    (an :class:`interop.outputs.OutputFrame`); the thread injects it when the
    plugin is authenticated. Connection failures are retried with back-off
    (``retry`` seconds, doubling to ``retry_max``), warnings rate-limited.
    """

    name = "vts"

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        mapping: Mapping | None = None,
        *,
        token_path: Path | None = None,
        retry: float = 1.0,
        retry_max: float = 10.0,
        min_interval: float = 1 / 240,
        open_timeout: float = 5.0,
        warn=None,
    ):
        from .blendshapes import DEFAULT_MAPPING

        try:
            import websockets  # noqa: F401
        except ImportError:
            raise ValueError(
                "--vts needs the websockets package: pip install websockets "
                "(or reinstall facecast: pip install .)"
            ) from None
        self.host, self.port = host, port
        self.url = f"ws://{'[' + host + ']' if ':' in host else host}:{port}"
        self.key = f"{host}:{port}"
        self.mapping = mapping or DEFAULT_MAPPING
        self.token_path = Path(token_path) if token_path else default_token_path()
        self.retry, self.retry_max = retry, retry_max
        self.min_interval = min_interval
        self.open_timeout = open_timeout
        self.warn = warn or RateLimitedWarning(log, f"VTube Studio {self.url}")
        self.stats = VtsStats()
        self.session = VtsSession(load_token(self.token_path, self.key))
        self._head = HeadHold()  # an unsure pose holds the model's head still
        self._frame = None
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake: asyncio.Event | None = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vts-output", daemon=True)

    def describe(self) -> str:
        return f"VTube Studio {self.url}"

    def start(self) -> None:
        self._thread.start()
        self._ready.wait(5.0)

    def offer(self, frame) -> None:
        self.stats.frames_offered += 1
        with self._lock:
            self._frame = frame
        loop, wake = self._loop, self._wake
        if loop is not None and wake is not None:
            try:
                loop.call_soon_threadsafe(wake.set)
            except RuntimeError:  # loop closed: shutting down
                pass

    def close(self, timeout: float = 3.0) -> None:
        self._stop.set()
        loop, wake = self._loop, self._wake
        if loop is not None and wake is not None:
            try:
                loop.call_soon_threadsafe(wake.set)
            except RuntimeError:
                pass
        if self._thread.is_alive():
            self._thread.join(timeout)

    def status(self) -> dict:
        s, st = self.stats, self.session
        return {
            "state": st.state if s.state == "connected" else s.state,
            "injected": st.sent,
            "answered": st.answered,
            "skipped": st.skipped,
            "connects": s.connects,
            "errors": s.errors,
            "flooded": s.flooded,
        }

    # -- thread

    def _run(self) -> None:
        import asyncio

        _lower_thread_priority()
        try:
            asyncio.run(self._main())
        except Exception as e:  # never take the daemon down
            log.error("VTube Studio output stopped: %s: %s", type(e).__name__, e)

    async def _main(self) -> None:
        import asyncio

        self._loop = asyncio.get_running_loop()
        self._wake = asyncio.Event()
        self._ready.set()
        delay = self.retry
        while not self._stop.is_set():
            try:
                outcome = await self._connect_once()
            except Exception as e:  # a bug of ours or the library's: retried, never the end
                self.stats.errors += 1
                self.warn(f"output error ({type(e).__name__}: {_why(e)}); reconnecting")
                outcome = "failed"
            if outcome == "denied" or self._stop.is_set():
                break
            if outcome == "served":
                delay = self.retry
            try:
                await asyncio.wait_for(self._stopped(), delay)
            except TimeoutError:
                pass
            delay = min(delay * 2, self.retry_max)

    async def _stopped(self) -> None:
        import asyncio

        while not self._stop.is_set():
            await asyncio.sleep(0.05)

    async def _connect_once(self) -> str:

        from websockets.asyncio.client import connect
        from websockets.exceptions import WebSocketException

        self.stats.state = "connecting"
        try:
            ws = await connect(
                self.url,
                open_timeout=self.open_timeout,
                compression=None,
                max_size=MAX_MESSAGE,
                max_queue=4,  # unread messages buffered (then the socket is not read)
                ping_interval=10,
                ping_timeout=10,
                close_timeout=1,
            )
        except (TimeoutError, OSError, WebSocketException) as e:
            self.stats.errors += 1
            self.stats.state = "waiting for VTube Studio"
            self.warn(
                f"cannot connect ({_why(e)}); is VTube Studio running with 'Allow Plugin API "
                "access' on and this port? retrying"
            )
            return "failed"
        self.stats.connects += 1
        self.stats.state = "connected"
        self.warn.reset()
        log.info("VTube Studio %s: connected", self.url)
        try:
            for m in self.session.opened():
                await ws.send(json.dumps(m))
            # e.g. "click Allow": said now, while VTS shows its pop-up, not after the answer
            outcome = self._handle_events() or await self._serve(ws)
        except (OSError, WebSocketException) as e:
            self.stats.errors += 1
            sent = getattr(e, "sent", None)
            if sent is not None and getattr(sent, "code", None) == 1009:  # we closed: too big
                self.stats.flooded += 1
                self.warn(
                    f"VTube Studio sent a message over {MAX_MESSAGE >> 10} KiB; closing the "
                    "connection (reconnecting later)"
                )
                outcome = "failed"  # back off: a server that does this once does it again
            else:
                self.warn(f"connection lost ({_why(e)}); reconnecting")
                outcome = "served"
        except Exception as e:  # whatever the server sent: this connection ends, the output goes on
            self.stats.errors += 1
            self.warn(f"connection dropped after an error ({type(e).__name__}: {_why(e)}); reconnecting")
            outcome = "failed"
        finally:
            self.session.state = "closed"
            try:
                await ws.close()
            except Exception:
                pass
        self.stats.state = "denied" if outcome == "denied" else "waiting for VTube Studio"
        return outcome

    async def _serve(self, ws) -> str:
        import asyncio

        woken = self._wake
        assert woken is not None, "_main sets the event before it serves"
        recv = asyncio.ensure_future(ws.recv())
        wake = asyncio.ensure_future(woken.wait())
        last_sent = -math.inf
        budget = InboundBudget()
        try:
            while not self._stop.is_set():
                done, _ = await asyncio.wait({recv, wake}, return_when=asyncio.FIRST_COMPLETED)
                if recv in done:
                    text = recv.result()
                    if not budget.take(len(text), asyncio.get_running_loop().time()):
                        self.stats.flooded += 1
                        self.stats.errors += 1
                        self.warn(
                            f"VTube Studio sent more than {MAX_MESSAGES_PER_S} messages or "
                            f"{MAX_BYTES_PER_S >> 10} KiB in a second; closing the connection "
                            "so the tracker keeps its time (reconnecting later)"
                        )
                        return "failed"  # back off: do not reconnect into the flood at once
                    for m in self.session.received(text):
                        await ws.send(json.dumps(m))
                    outcome = self._handle_events()
                    if outcome:
                        return outcome
                    recv = asyncio.ensure_future(ws.recv())
                if wake in done:
                    woken.clear()
                    wake = asyncio.ensure_future(woken.wait())
                    with self._lock:
                        frame, self._frame = self._frame, None
                    if frame is None:
                        continue
                    now = self._loop.time()
                    if now - last_sent < self.min_interval:
                        await asyncio.sleep(self.min_interval - (now - last_sent))
                    msg = self._injection(frame)
                    if msg is not None:
                        await ws.send(json.dumps(msg))
                        last_sent = self._loop.time()
            return "stopped"
        finally:
            recv.cancel()
            wake.cancel()

    def _injection(self, frame) -> dict | None:
        # Only what was measured (interop.measured): a predicted marker's parameters and the
        # eyes while not measured are left out (VTS keeps its own); an unsure head is held.
        m = self.mapping
        p = measured_params(frame.params, frame.predicted, m.send_predicted)
        face = bool(np.isfinite(p[list(EXPRESSION)]).any())
        pose, _ = self._head.update(frame.head_pose, frame.pose_unsure, frame.t)
        values = parameter_values(p, pose, m, frame.image_size, frame.eyes)
        return self.session.inject(values, face)

    def _handle_events(self) -> str | None:
        events, self.session.events = self.session.events, []
        outcome = None
        for kind, detail in events:
            self.stats.events.append(kind)
            del self.stats.events[:-32]
            if kind == "token":
                try:
                    save_token(self.token_path, self.key, detail)
                    log.info("VTube Studio: facecast allowed; token kept in %s", self.token_path)
                except OSError as e:
                    log.warning(
                        "VTube Studio: cannot keep the token in %s (%s); you will be asked "
                        "again next time (--vts-token FILE)",
                        self.token_path,
                        e,
                    )
            elif kind == "forget_token":
                try:
                    save_token(self.token_path, self.key, None)
                except OSError:
                    pass
            elif kind == "waiting_for_user":
                log.warning(
                    "VTube Studio: click 'Allow' in VTube Studio's pop-up to let facecast drive the model"
                )
            elif kind == "ready":
                log.info("VTube Studio: authenticated; injecting parameters")
            elif kind == "denied":
                log.error(
                    "VTube Studio: the plugin was denied (%s); facecast stops sending to "
                    "it; restart with --vts to ask again",
                    detail,
                )
                outcome = "denied"
            elif kind == "error":
                self.stats.errors += 1
                self.stats.last_error = detail
                self.warn(detail)
            elif kind == "close":
                self.stats.errors += 1
                self.warn(detail)
                outcome = outcome or "failed"  # VTS refused something: back off, do not hammer
        return outcome


def _lower_thread_priority() -> None:
    """Give this output thread a lower priority than the tracker's (Linux: per thread)."""
    if sys.platform.startswith("linux"):
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 10)
        except (OSError, AttributeError):
            pass


def _why(e: BaseException) -> str:
    s = getattr(e, "strerror", None) or str(e) or type(e).__name__
    return re.sub(r"\s+", " ", s)[:120]


__all__ = [
    "DEFAULT_PORT",
    "DEFAULT_TABLE",
    "SOURCES",
    "VALUE_LIMIT",
    "VTS_DEFAULT_PARAMETERS",
    "VtsOutput",
    "VtsParam",
    "VtsSession",
    "parameter_values",
    "vts_table_from_dict",
]
