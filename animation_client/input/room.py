"""Room input: ``--connect nats://HOST:4222/ROOM[/PERFORMER]``, frames through a NATS broker.

One nats-py connection in an asyncio loop on a background thread, as the
direct session's (net_input.py), moving bytes into queues that the display
thread drains without blocking. Each performer gets a :class:`PerformerFeed`,
an input source with the same events as a direct session (Session, Packet,
State, Warning, Fatal), so its frames go through the same Decoder,
FrameReceiver (with tags verified), jitter buffer and faces.

Per performer: a calibration request with a fresh nonce when the performer is
first seen (a frame, a push, or named in the URL), after every reconnect, and
when its frames stop verifying; frames are dropped (counted) until the
proved reply arrived; pushes of the same session move the epoch forward.
Broker loss and reconnects are nats-py's, reported as State lines like the
direct session's. Subjects and proofs: protocol/rooms.py.

Anyone who may publish on a room's subjects can invent performer names, so
what a viewer keeps for names it has not seen proved is bounded: at most
``MAX_UNPROVED`` of them at once (the least recently seen make way), asked at
most ``UNPROVED_TRIES`` times and ``UNPROVED_ASK_RATE`` a second in all, then
left quiet for ``QUIET_S``; they are reported as one summary line, never one
line each. A push of another session while the performer's frames still
verify is ignored: only a dead session makes the viewer ask again.
"""

from __future__ import annotations

import asyncio
import collections
import os
import queue
import threading
import time
from typing import TYPE_CHECKING

import protocol
from animation_client.input.events import Fatal, Packet, Session, State, Warning
from animation_client.input.source import InputEvent, QuietSource
from protocol import rooms
from protocol.auth import derive_stream_key

if TYPE_CHECKING:
    from nats.aio.client import Client

REQUEST_TIMEOUT = 2.0
MAX_UNPROVED = 32  # names seen (frames, pushes) whose calibration is not proved yet
MAX_PERFORMERS = 256  # proved performers kept (places and those without one)
UNPROVED_TRIES = 3  # requests to a name never proved before it is left quiet
UNPROVED_ASK_RATE = (10.0, 20.0)  # such requests a second, and at once, for all names
QUIET_S = 30.0  # a name that never answered: its frames ask nothing for this long
QUIET_NAMES = 1024  # quiet names remembered (the oldest forgotten)
LIVE_S = 2.0  # frames verified this recently: the session is alive...
PUSH_ASK_GAP_S = 5.0  # ...and a push of another session asks again at most this often
SUMMARY_S = 10.0  # ignored names are reported at most this often
REPRIME_GAP = 1 << 15  # a longer gap than this cannot be bridged by 16-bit sequence numbers


def derive_room_key_of(psk: bytes, session_id: bytes, room: str, name: str) -> bytes:
    """The room key of ``name``'s daemon run ``session_id`` in ``room`` (protocol/rooms.py)."""
    return rooms.derive_room_key(derive_stream_key(psk, session_id), room, name)


class PerformerFeed(QuietSource):
    """One performer's events: the input-source surface the Player polls."""

    live = True
    name: str

    def __init__(self, room: RoomSource, name: str, with_room_events: bool):
        self.room, self.name = room, name
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._with_room = with_room_events
        # Made now, not in bind(): the network thread may arm it before the decoder exists.
        self.receiver = rooms.RoomReceiver(room.psk)
        self._bad_seen = 0
        self._accepted_seen = 0
        self._asked_at = 0.0
        self._decoder = None  # the player's (bind)
        self.owner = with_room_events  # closing this feed closes the connection

    def bind(self, decoder) -> None:
        """Give the decoder a receiver that can start at the performer's current index."""
        decoder.receiver = self.receiver
        self._decoder = decoder

    def put(self, ev) -> None:
        self._q.put(ev)

    def poll(self, now: float) -> list[InputEvent]:
        out: list[InputEvent] = self.room.poll_room() if self._with_room else []
        while True:
            try:
                out.append(self._q.get_nowait())
            except queue.Empty:
                break
        self._watch_tags()
        return out

    def _watch_tags(self) -> None:
        # Frames that keep failing their tag with nothing accepted: the performer started a
        # new session whose calibration we missed. Ask again (at most once a second).
        r = self.receiver
        bad = r.rejected.get("bad_tag", 0)
        if r.accepted != self._accepted_seen:
            self._accepted_seen, self._bad_seen = r.accepted, bad
        elif bad - self._bad_seen >= 15 and time.monotonic() - self._asked_at > 1.0:
            self._bad_seen = bad
            self._ask_now()

    def request_status(self) -> None:
        """The player's once-a-second call: ask the performer for its current calibration
        only when frames wait for one we lack (every viewer asking every second would cost
        a show's performers one answer per viewer a second)."""
        d = self._decoder
        if d is not None and d.waiting_since is None:
            return
        self._ask_now()

    def _ask_now(self) -> None:
        self._asked_at = time.monotonic()
        self.room.request_calibration(self.name)

    def close(self) -> None:
        if self.owner:
            self.room.close()


class _Performer:
    """Network-thread state of one performer."""

    def __init__(self, name: str):
        self.name = name
        self.session_id: bytes | None = None
        self.epoch = -1
        self.ready = False
        self.index_seen = 0  # the latest index a proved calibration message named
        self.asking: asyncio.Task | None = None
        self.early = 0  # frames dropped before the calibration reply
        self.asked_at = 0.0  # loop time of the last request
        self.said = ""  # the last state line given for this performer
        self.announced = False  # given to the stage (after its first accepted calibration)
        self.refused = 0  # calibration messages rejected (bad proof, malformed)
        self.known = False  # named by the URL or the roll call (not only by its messages)
        self.seen_at = 0.0  # loop time of its last message
        self.tries = 0  # requests unanswered while never proved
        self.live_mark = (0, 0.0)  # (frames its receiver had accepted, loop time) at the last look
        self.push_asked_at = -PUSH_ASK_GAP_S  # loop time a push of another session last asked
        self.old_sessions: collections.deque[bytes] = collections.deque(maxlen=8)  # held before


class RoomSource:
    """A NATS connection to one room, for one performer or all of them.

    Parameters
    ----------
    url : protocol.rooms.RoomUrl
    psk : bytes, optional
        The performers' pre-shared key: frames and calibrations must verify under it.
    options : dict
        Extra ``nats.connect`` arguments (credentials, from protocol.rooms.connect_options).
    wait : bool
        Keep retrying the first connection instead of reporting it as fatal.
    """

    live = True

    def __init__(
        self,
        url,
        psk: bytes | None = None,
        options: dict | None = None,
        wait: bool = False,
        connect_timeout: float = 5.0,
        reconnect_wait: float = 0.5,
    ):
        self.url, self.psk, self.wait = url, psk, wait
        self.options = dict(options or {})
        self.connect_timeout, self.reconnect_wait = connect_timeout, reconnect_wait
        self._room_q: queue.SimpleQueue = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._feeds: dict[str, PerformerFeed] = {}
        self.new_performers: queue.SimpleQueue = queue.SimpleQueue()
        self.ignored: set[str] = set()  # performers with no place: their frames are not kept
        self._perf: dict[str, _Performer] = {}
        self._quiet: collections.OrderedDict[str, float] = collections.OrderedDict()  # name -> until
        self._unproved_asks = rooms.TokenBucket(*UNPROVED_ASK_RATE)
        self.names_ignored = 0  # messages of names not kept (over the bounds, or quiet)
        self._ignored_said = (0, -SUMMARY_S)  # (count reported, when)
        self.pushes_ignored = 0  # pushes of another session while ours still verifies
        self._loop = asyncio.new_event_loop()
        self._nc: Client | None = None
        self._connected = threading.Event()
        self._settled = threading.Event()  # connected, or given up
        self._stopping: asyncio.Event | None = None
        self.frames = 0
        self.reconnects = 0
        self._last_error: Exception | None = None  # what nats-py reported (its error_cb gets Exceptions)
        self._thread = threading.Thread(target=self._run, name="room-input", daemon=True)
        self._thread.start()

    # -- display-thread side --------------------------------------------------
    def feed(self, name: str, with_room_events: bool = False) -> PerformerFeed:
        with self._lock:
            f = self._feeds.get(name)
            if f is None:
                f = self._feeds[name] = PerformerFeed(self, name, with_room_events)
            return f

    def poll_room(self) -> list:
        out = []
        while True:
            try:
                out.append(self._room_q.get_nowait())
            except queue.Empty:
                return out

    def discover(self, timeout: float = 0.5) -> list[str]:
        """Performers in the room now (a roll call), sorted; [] if the broker is not reachable."""
        self._settled.wait(self.connect_timeout + 0.5)
        if not self._connected.is_set():
            return []
        fut = asyncio.run_coroutine_threadsafe(self._roll_call(timeout), self._loop)
        try:
            return fut.result(timeout + 2.0)
        except Exception:
            return []

    def request_calibration(self, name: str) -> None:
        try:
            self._loop.call_soon_threadsafe(self._ask, name, name == self.url.performer)
        except RuntimeError:  # loop closed
            pass

    def close(self) -> None:
        if self._thread.is_alive():
            try:
                self._loop.call_soon_threadsafe(self._shutdown)
            except RuntimeError:
                pass
            self._thread.join(timeout=3.0)

    # -- network thread -------------------------------------------------------
    def _room(self, ev) -> None:
        self._room_q.put(ev)

    def _to(self, name: str, ev) -> None:
        p = self._perf.get(name)
        if isinstance(ev, State) and p is not None:  # say a state once, not at every retry
            if p.said == ev.text:
                return
            p.said = ev.text
        if isinstance(ev, (State, Warning)) and self.url.performer is None and (p is None or not p.announced):
            if p is not None and p.seen_at and not p.known and p.refused > 1:
                return  # a name that keeps failing its proof: the summary line covers it
            # No place (yet) to show it: the room's console line, not its connection state.
            self._room(State(ev.text, name) if isinstance(ev, State) else ev)
            return
        self.feed(name).put(ev)

    def _shutdown(self) -> None:
        if self._stopping is not None:
            self._stopping.set()

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._main())
        finally:
            self._settled.set()
            self._loop.close()

    async def _main(self) -> None:
        import nats
        from nats import errors as nerr

        self._stopping = asyncio.Event()
        where = str(self.url)
        attempt = 0
        while not self._stopping.is_set():
            self._room(State(f"connecting to {where}"))
            try:
                # Two attempts first (nats-py would retry a refused login for ever), then
                # reconnect for ever once the show is on.
                self._last_error = None
                self._nc = await nats.connect(
                    servers=[self.url.server],
                    name=f"facecast viewer {self.url.room}",
                    connect_timeout=self.connect_timeout,
                    allow_reconnect=True,
                    max_reconnect_attempts=1,
                    reconnect_time_wait=self.reconnect_wait,
                    error_cb=self._on_error,
                    disconnected_cb=self._on_disconnect,
                    reconnected_cb=self._on_reconnect,
                    **self.options,
                )
                self._nc.options["max_reconnect_attempts"] = -1
                break
            except Exception as e:
                if isinstance(e, nerr.NoServersError) and self._last_error is not None:
                    e = self._last_error  # what the attempts met, not "no servers"
                detail = rooms.describe_connect_error(e)
                refused = isinstance(e, (nerr.AuthorizationError,)) or "credentials" in detail
                if refused:
                    self._room(
                        Fatal(
                            f"cannot join {where}: {detail}; check --nats-user/"
                            "--nats-password-file, --nats-token-file, --nats-creds "
                            "or --nats-nkey"
                        )
                    )
                    return
                if not self.wait:
                    self._room(
                        Fatal(
                            f"cannot connect to {where}: {detail}; is a NATS server "
                            "running there? (--wait keeps retrying)"
                        )
                    )
                    return
                delay = min(2.0, 0.5 * 2**attempt)  # a waiting viewer joins soon after the broker is up
                attempt += 1
                self._room(State(f"{detail}; reconnecting in {delay:.1f} s"))
                try:
                    await asyncio.wait_for(self._stopping.wait(), delay)
                except TimeoutError:
                    pass
        if self._nc is None:
            return
        try:
            room, perf = self.url.room, self.url.performer
            await self._nc.subscribe(rooms.frame_subject(room, perf or "*"), cb=self._on_frame)
            await self._nc.subscribe(rooms.push_subject(room, perf or "*"), cb=self._on_push)
            await self._nc.flush(self.connect_timeout)  # type: ignore[arg-type]  # nats-py says int; wait_for takes float
            self._connected.set()
            self._settled.set()
            self._room(State(f"connected to {where}"))
            if perf is not None:
                self._ask(perf, known=True)
            else:
                for name in await self._roll_call(0.3):
                    self._ask(name)
            await self._stopping.wait()
        except Exception as e:  # subscribing failed: permissions, or the broker went away
            self._room(
                Fatal(
                    f"cannot subscribe to room {room} on {self.url.server}: {rooms.describe_connect_error(e)}"
                )
            )
        finally:
            asking = [p.asking for p in self._perf.values() if p.asking and not p.asking.done()]
            for t in asking:
                t.cancel()
            await asyncio.gather(*asking, return_exceptions=True)
            nc, self._nc = self._nc, None
            try:
                await asyncio.wait_for(nc.close(), 2.0)
            except Exception:
                pass

    async def _on_error(self, e: Exception) -> None:
        text = rooms.describe_connect_error(e)
        # A refused login is the news, not the connection reset that follows it.
        if self._last_error is None or "credentials" not in rooms.describe_connect_error(self._last_error):
            self._last_error = e
        if "credentials" in text and self._connected.is_set():
            self._room(Warning(f"broker {self.url.server}: {text}"))

    async def _on_disconnect(self) -> None:
        if self._stopping is not None and not self._stopping.is_set():
            for p in self._perf.values():
                p.ready = False
            self._room(
                State(
                    f"connection to the broker {self.url.server} lost; reconnecting "
                    f"every {self.reconnect_wait:.1f} s"
                )
            )

    async def _on_reconnect(self) -> None:
        self.reconnects += 1
        # Perhaps another node of the cluster than the one named (servers advertise their peers).
        at = self._nc.connected_url if self._nc is not None else None
        where = f"{self.url.scheme}://{at.netloc.rsplit('@', 1)[-1]}" if at else self.url.server
        tail = f"/{self.url.performer}" if self.url.performer else ""
        self._room(State(f"connected to {where}/{self.url.room}{tail} again"))
        for name, p in list(self._perf.items()):
            if p.announced or p.known:
                self._ask(name)

    def _state(self, name: str, known: bool = False) -> _Performer | None:
        """The performer's state; a name not seen before gets one within the bounds (module
        docstring), else None (its message is ignored, counted)."""
        p = self._perf.get(name)
        now = self._loop.time()
        if p is None:
            if not known:
                until = self._quiet.get(name)
                if until is not None and now < until:
                    self._ignore()
                    return None
            unproved = [q for q in self._perf.values() if not q.announced]
            if len(unproved) >= MAX_UNPROVED:
                idle = [q for q in unproved if not q.known and (q.asking is None or q.asking.done())]
                if not idle:
                    self._ignore()
                    return None
                oldest = min(idle, key=lambda q: q.seen_at)
                del self._perf[oldest.name]  # the least recently seen unproved name makes way
            if len(self._perf) >= MAX_UNPROVED + MAX_PERFORMERS:
                self._ignore()
                return None
            self._quiet.pop(name, None)
            p = self._perf[name] = _Performer(name)
        p.known |= known
        p.seen_at = now
        return p

    def _ignore(self) -> None:
        """One more message of a name not kept; said as one line at most every SUMMARY_S."""
        self.names_ignored += 1
        said, at = self._ignored_said
        now = self._loop.time()
        if now - at >= SUMMARY_S:
            self._ignored_said = (self.names_ignored, now)
            self._room(
                Warning(
                    f"room {self.url.room}: {self.names_ignored - said} messages of performer names "
                    "that never proved a calibration were ignored (someone publishing under "
                    "made-up names, or performers without the key)"
                )
            )

    def _live(self, p: _Performer) -> bool:
        """The performer's current session still verifies: frames accepted in the last LIVE_S."""
        feed = self._feeds.get(p.name)
        if feed is None or not p.ready:
            return False
        n, at = p.live_mark
        now = self._loop.time()
        if feed.receiver.accepted != n:
            p.live_mark = (feed.receiver.accepted, now)
            return True
        return now - at < LIVE_S

    async def _on_frame(self, msg) -> None:
        name = rooms.performer_of(msg.subject)
        if name is None:
            return
        if name in self.ignored:
            return
        p = self._state(name)
        if p is None:
            return
        if not p.ready:
            p.early += 1
            # Frames but no session: ask (again, once a second, if the push never came).
            if p.asking is None or self._loop.time() - p.asked_at > 1.0:
                self._ask(name)
            return
        self.frames += 1
        self._to(name, Packet(msg.data, time.monotonic_ns()))  # stamped on arrival

    def _ask(self, name: str, known: bool = False) -> None:
        if self._loop.is_closed():  # shut down: nobody to ask
            return
        p = self._state(name, known)
        if p is None:
            return
        if p.asking is None or p.asking.done():
            if not (p.announced or p.known) and not self._unproved_asks.take(self._loop.time()):
                self._ignore()  # its next frame asks again, when the budget allows
                return
            p.asked_at = self._loop.time()
            p.asking = self._loop.create_task(self._request(p))

    async def _request(self, p: _Performer) -> None:
        from nats import errors as nerr

        assert self._stopping is not None  # made by _main before anything is asked
        subject = rooms.request_subject(self.url.room, p.name)
        delay = 0.25
        while self._nc is not None and not self._stopping.is_set():
            nonce = os.urandom(rooms.NONCE_SIZE) if self.psk is not None else b""
            try:
                reply = await self._nc.request(subject, nonce, timeout=REQUEST_TIMEOUT)
            except (TimeoutError, nerr.NoRespondersError, nerr.TimeoutError):
                if not (p.announced or p.known):
                    # a name known only from its messages: asked a few times, then left quiet
                    p.tries += 1
                    if p.tries >= UNPROVED_TRIES:
                        self._forget(p)
                        return
                    await asyncio.sleep(delay)
                    delay = min(2.0, delay * 2)
                    continue
                self._to(p.name, State(f"waiting for performer {p.name} in room {self.url.room}"))
            except Exception:  # reconnecting: the reconnect asks again
                return
            else:
                if not reply.data:
                    if p.announced or p.known:
                        self._to(p.name, State(f"performer {p.name} is not calibrated yet"))
                    return  # its push will come
                if self._accept(p, reply.data, reply.headers, nonce):
                    return
            await asyncio.sleep(delay)
            delay = min(2.0, delay * 2)

    def _forget(self, p: _Performer) -> None:
        """A name that never answered: its state goes, and its frames ask nothing for a while."""
        if self._perf.get(p.name) is p and not p.announced:
            del self._perf[p.name]
            self._quiet[p.name] = self._loop.time() + QUIET_S
            self._quiet.move_to_end(p.name)
            while len(self._quiet) > QUIET_NAMES:
                self._quiet.popitem(last=False)

    def _room_key(self, session_id: bytes, name: str) -> bytes | None:
        if self.psk is None:
            return None
        return derive_room_key_of(self.psk, session_id, self.url.room, name)

    async def _on_push(self, msg) -> None:
        name = rooms.performer_of(msg.subject)
        if name is None or name in self.ignored:
            return
        p = self._state(name)
        if p is None:
            return
        if self.psk is not None:
            try:
                cal = protocol.decode(msg.data)
                sid = cal.session_id
                key = derive_room_key_of(self.psk, sid, self.url.room, name)
                rooms.check_proof(key, b"", rooms.read_index(msg.headers), msg.data, msg.headers)
            except (protocol.ProtocolError, AttributeError, rooms.RoomError, TypeError):
                p.refused += 1  # a push nobody with the key made: nothing to ask about
                return
            if not p.ready or sid != p.session_id:
                now = self._loop.time()
                if sid in p.old_sessions or (self._live(p) and now - p.push_asked_at < PUSH_ASK_GAP_S):
                    # a session we held before, or ours still verifies and we asked moments
                    # ago: a replayed push; asking again would cost the performer one answer
                    # per viewer for every copy sent
                    self.pushes_ignored += 1
                    return
                p.push_asked_at = now
                # A new session (the daemon was restarted), or we hold none: only a fresh,
                # proved reply starts a keyed session, never a push on its own word.
                self._ask(name)
                return
        self._accept(p, msg.data, msg.headers, b"")

    def _accept(self, p: _Performer, data: bytes, headers, nonce: bytes) -> bool:
        """A calibration message: check it, then start or continue the performer's session."""
        try:
            cal = protocol.decode(data)
            if not isinstance(cal, protocol.CalibrationPacket):
                raise rooms.RoomError(f"expected a calibration, got {type(cal).__name__}")
            index = rooms.read_index(headers)
            other = next(
                (q.name for q in self._perf.values() if q is not p and q.session_id == cal.session_id),
                None,
            )
            if other is not None:
                raise rooms.BadProof(f"the session of performer {other}, under another name")
            if self.psk is not None:
                if not nonce and cal.session_id != p.session_id:
                    raise rooms.BadProof("a pushed calibration of another session")
                key = derive_room_key_of(self.psk, cal.session_id, self.url.room, p.name)
                rooms.check_proof(key, nonce, index, data, headers)
        except (protocol.ProtocolError, rooms.RoomError) as e:
            p.refused += 1
            if p.refused == 1 or (p.refused <= 5 and (p.known or p.announced)):
                self._to(p.name, Warning(f"performer {p.name}: calibration refused: {e}"))
            if not nonce and self.psk is not None:
                self._ask(p.name)  # ask the performer itself, with a nonce
            return False
        feed = self.feed(p.name)
        if cal.session_id != p.session_id or index > p.index_seen + REPRIME_GAP:
            feed.receiver.expect(cal.session_id, index)
            if p.session_id is not None and p.session_id != cal.session_id:
                p.old_sessions.append(p.session_id)
            p.session_id, p.epoch = cal.session_id, -1
            p.live_mark = (feed.receiver.accepted, self._loop.time())
            # frames in the room are signed with the performer's room key
            feed.put(Session(cal.session_id, frame_key=self._room_key(cal.session_id, p.name)))
            text = f"performer {p.name}: session {cal.session_id.hex()}"
            p.said = text
            feed.put(State(text))  # its place's line shows the session, even one made later
            if self.url.performer is None and not p.announced:
                self._room(State(text, p.name))  # the console says it before the place exists
        elif cal.epoch < p.epoch:
            return True  # an old calibration of this session: ours is newer
        p.index_seen = max(p.index_seen, index)
        if cal.epoch != p.epoch:
            p.epoch = cal.epoch
            feed.put(Packet(data))
        p.ready = True
        p.tries = 0
        if not p.announced:
            # Only a performer whose calibration was accepted (proved, with a key) gets a
            # place: anyone can publish on a room's subjects if the broker lets them.
            p.announced = True
            if self.url.performer is None:
                self.new_performers.put(p.name)
        return True

    async def _roll_call(self, timeout: float) -> list[str]:
        nc = self._nc
        if nc is None:
            return []
        inbox = nc.new_inbox()
        names: set[str] = set()

        async def on_reply(msg):
            if len(names) >= MAX_PERFORMERS:
                return
            try:
                names.add(rooms.check_name("performer", msg.data.decode()))
            except (UnicodeDecodeError, rooms.RoomError):
                pass

        sub = await nc.subscribe(inbox, cb=on_reply)
        try:
            await nc.publish(rooms.roll_subject(self.url.room), b"", reply=inbox)
            await asyncio.sleep(timeout)
        finally:
            await sub.unsubscribe()
        return sorted(names)


# ---------------------------------------------------------------------------- command line


def open_room(url, psk, room, *, wait=False, vmc_out=None):
    """The input for a room URL: a PerformerFeed (one performer) or the RoomSource (all).

    ``room`` holds the places and broker credentials, read (the app's RoomOptions);
    ``wait`` keeps retrying the first connection; ``vmc_out`` the --vmc-out targets (none: empty).
    """
    from facecast_common.errors import UserError

    options = rooms.connect_options(url, room.credentials)
    n = room.performers
    if n is not None and not 1 <= n <= 64:
        raise UserError(f"--performers {n}: give 1..64 places")
    if url.performer is None and vmc_out:
        raise UserError(
            f"--vmc-out drives one avatar: name the performer in the URL ({url.server}/{url.room}/PERFORMER)"
        )
    source = RoomSource(url, psk, options, wait=wait)
    if url.performer is not None:
        return source.feed(url.performer, with_room_events=True)
    return source
