"""``serve --publish nats://HOST:4222 --room NAME``: the daemon's frames into a NATS room.

The publisher runs its own asyncio loop on its own thread with one nats-py
connection, so a slow or lost broker never touches the daemon's sessions or
the tracker. The tracker thread hands it each frame's bytes (exactly the
packet the recording gets: signed over the 64-bit index, sequence base 0) and
each new calibration; the loop publishes them on the room's subjects and
answers calibration requests and roll calls (subjects and proofs:
protocol/rooms.py).

While the broker is unreachable frames are dropped, not queued (a live show
wants the newest expression, not a burst of old ones), and counted; nats-py
reconnects by itself and re-subscribes the responders, and the next frame goes
out as usual. The direct TCP/UDP service is unaffected throughout.

With a key, every frame is re-signed with the performer's room key (the tag
alone changes: it binds the room and the name, protocol/rooms.py). The
responders answer only on inbox reply subjects and at most ``REPLY_RATE`` a
second (``REPLY_BURST`` at once), so no requester can make the performer
publish into another subject or spend its time answering.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import threading
from typing import TYPE_CHECKING

import protocol
from protocol import rooms
from protocol.auth import FrameSigner, derive_stream_key
from protocol.frame import TAG_SIZE

if TYPE_CHECKING:
    from nats.aio.client import Client

log = logging.getLogger("tracker_server.room")
REPLY_RATE = 50.0  # calibration replies and roll-call answers a second...
REPLY_BURST = 100.0  # ...and at once (a room's viewers reconnecting after a broker restart)


class PublishError(Exception):
    """The broker cannot be used (unreachable, refused the credentials): one line for the user."""


def default_performer() -> str:
    """This machine's name as a performer name (so two capture PCs differ by default)."""
    name = "".join(c if c.isalnum() or c in "-_" else "-" for c in socket.gethostname())[:64]
    return name.strip("-") or "performer"


class RoomPublisher:
    """Publishes one performer's stream into a room.

    Parameters
    ----------
    url : protocol.rooms.RoomUrl
        The broker (its room and performer fields are ignored: ``room`` and ``performer`` rule).
    room, performer : str
        Subject names (checked by the caller with ``rooms.check_name``).
    session_id : bytes
        The daemon run's session id (frames' key derivation).
    psk : bytes or None
        The daemon's pre-shared key: calibration replies and pushes carry proofs.
    connect_options : dict
        Extra ``nats.connect`` arguments (credentials).
    """

    def __init__(
        self,
        url,
        room: str,
        performer: str,
        *,
        session_id: bytes,
        psk: bytes | None = None,
        connect_options: dict | None = None,
        connect_timeout: float = 5.0,
        reconnect_wait: float = 0.5,
    ):
        self.url, self.room, self.performer = url, room, performer
        self.session_id = session_id
        stream_key = derive_stream_key(psk, session_id) if psk is not None else None
        self.room_key = rooms.derive_room_key(stream_key, room, performer) if stream_key else None
        self._signer = FrameSigner(self.room_key) if self.room_key is not None else None
        self._replies = rooms.TokenBucket(REPLY_RATE, REPLY_BURST)
        self.requests_refused = 0  # requests not answered: not an inbox, or over the rate
        self.options = dict(connect_options or {})
        self.connect_timeout, self.reconnect_wait = connect_timeout, reconnect_wait
        self.frame_subject = rooms.frame_subject(room, performer)
        self.push_subject = rooms.push_subject(room, performer)
        self.request_subject = rooms.request_subject(room, performer)
        self.roll_subject = rooms.roll_subject(room)
        self._loop = asyncio.new_event_loop()
        self._nc: Client | None = None
        self._thread: threading.Thread | None = None
        self._calibration: bytes = b""
        self._next_index = 0  # loop side: the index of the next frame handed to nats-py
        self.published = 0
        self.dropped_disconnected = 0
        self.publish_errors = 0
        self.requests_answered = 0
        self.disconnects = 0
        self.reconnects = 0
        self.connected = False
        self._closing = False
        self._last_error: BaseException | None = None

    # ------------------------------------------------------------------ lifecycle (caller's thread)

    def start(self) -> None:
        """Connect (raises PublishError with a one-line reason) and start the loop thread."""
        ready = threading.Event()
        failure: list[BaseException] = []

        def run():
            asyncio.set_event_loop(self._loop)
            try:
                self._loop.run_until_complete(self._connect())
            except BaseException as e:  # reported to start(); the thread ends
                failure.append(e)
                ready.set()
                self._loop.close()
                return
            ready.set()
            try:
                self._loop.run_forever()
            finally:
                self._loop.close()

        self._thread = threading.Thread(target=run, name="room-publisher", daemon=True)
        self._thread.start()
        ready.wait()
        if failure:
            self._thread.join(1.0)
            raise PublishError(
                f"cannot publish to {self.url.server}: "
                f"{rooms.describe_connect_error(failure[0])}; is a NATS server "
                "running there, and are the credentials right?"
            )
        log.info(
            "publishing room %s performer %s to %s (subject %s)",
            self.room,
            self.performer,
            self.url.server,
            self.frame_subject,
        )

    def close(self) -> None:
        if self._thread is None or not self._thread.is_alive():
            return
        fut = asyncio.run_coroutine_threadsafe(self._close(), self._loop)
        try:
            fut.result(timeout=3.0)
        except Exception:
            pass
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(3.0)
        log.info(
            "room publisher closed: %d frames published, %d dropped while disconnected",
            self.published,
            self.dropped_disconnected,
        )

    # ------------------------------------------------------------------ tracker thread side

    def publish_frame(self, index: int, data: bytes) -> None:
        """Hand one frame packet (its final bytes) to the loop; never blocks."""
        try:
            self._loop.call_soon_threadsafe(self._publish_frame, index, data)
        except RuntimeError:  # loop closed: shutting down
            pass

    def publish_calibration(self, cal) -> None:
        data = protocol.encode(cal)
        try:
            self._loop.call_soon_threadsafe(self._publish_calibration, data)
        except RuntimeError:
            pass

    def status(self) -> dict:
        return {
            "server": self.url.server,
            "room": self.room,
            "performer": self.performer,
            "connected": self.connected,
            "published": self.published,
            "dropped_disconnected": self.dropped_disconnected,
            "publish_errors": self.publish_errors,
            "requests": self.requests_answered,
            "requests_refused": self.requests_refused,
            "reconnects": self.reconnects,
        }

    # ------------------------------------------------------------------ loop side

    async def _connect(self) -> None:
        import nats

        async def on_error(e):
            # A refused login is the news, not the connection reset that follows it.
            last = self._last_error
            if last is None or "credentials" not in rooms.describe_connect_error(last):
                self._last_error = e
            if not self.connected and self._nc is None:
                return  # the first attempt: start() reports it
            log.warning("broker %s: %s", self.url.server, rooms.describe_connect_error(e))

        async def on_disconnect():
            if self.connected and not self._closing:
                self.disconnects += 1
                log.warning(
                    "lost the broker %s; frames are dropped until it is back (reconnecting)", self.url.server
                )
            self.connected = False

        async def on_reconnect():
            self.connected = True
            self.reconnects += 1
            at = self._nc.connected_url if self._nc is not None else None
            log.info(
                "broker %s is back: publishing again", at.netloc.rsplit("@", 1)[-1] if at else self.url.server
            )

        # Two attempts first (nats-py would retry a refused login for ever), then reconnect
        # for ever once the show is on.
        try:
            nc = self._nc = await nats.connect(
                servers=[self.url.server],
                name=f"facecast {self.room}/{self.performer}",
                connect_timeout=self.connect_timeout,
                allow_reconnect=True,
                max_reconnect_attempts=1,
                reconnect_time_wait=self.reconnect_wait,
                error_cb=on_error,
                disconnected_cb=on_disconnect,
                reconnected_cb=on_reconnect,
                # A frame that cannot go now is dropped, not buffered behind the outage.
                pending_size=256 * 1024,
                **self.options,
            )
        except nats.errors.NoServersError:
            raise self._last_error or ConnectionRefusedError("no broker answered") from None
        nc.options["max_reconnect_attempts"] = -1
        self.connected = True
        await nc.subscribe(self.request_subject, cb=self._on_request)
        await nc.subscribe(self.roll_subject, cb=self._on_roll_call)
        # nats-py annotates the time-out as int but waits with asyncio.wait_for: seconds, any float
        await nc.flush(timeout=self.connect_timeout)  # type: ignore[arg-type]

    async def _close(self) -> None:
        self._closing = True
        nc, self._nc = self._nc, None
        if nc is not None and not nc.is_closed:
            try:
                await asyncio.wait_for(nc.drain(), 2.0)
            except Exception:
                try:
                    await nc.close()
                except Exception:
                    pass

    def _publish_frame(self, index: int, data: bytes) -> None:
        self._next_index = index + 1
        nc = self._nc
        if nc is None or not nc.is_connected:
            self.dropped_disconnected += 1
            return
        if self._signer is not None and len(data) > TAG_SIZE:
            data = self._signer.sign(index, data[:-TAG_SIZE])  # the room's key: binds the name
        self._spawn(nc.publish(self.frame_subject, data))
        self.published += 1

    def _publish_calibration(self, data: bytes) -> None:
        self._calibration = data
        nc = self._nc
        if nc is None or not nc.is_connected:
            return  # viewers ask for it when they are back
        headers = rooms.calibration_headers(self.room_key, b"", self._next_index, data)
        self._spawn(nc.publish(self.push_subject, data, headers=headers))

    def _spawn(self, coro) -> None:
        task = self._loop.create_task(coro)
        task.add_done_callback(self._publish_done)

    def _publish_done(self, task) -> None:
        if not task.cancelled() and task.exception() is not None:
            self.publish_errors += 1
            if self.publish_errors == 1 or self.publish_errors % 1000 == 0:
                log.warning(
                    "publish to %s failed (%d so far): %s",
                    self.url.server,
                    self.publish_errors,
                    rooms.describe_connect_error(task.exception()),
                )

    def _may_answer(self, msg) -> bool:
        """An inbox to answer on, within the reply rate; else counted and left unanswered."""
        if self._nc is None or not msg.reply:
            return False
        if not rooms.is_inbox(msg.reply) or not self._replies.take(self._loop.time()):
            self.requests_refused += 1
            if self.requests_refused == 1 or self.requests_refused % 1000 == 0:
                log.warning(
                    "room %s: %d requests left unanswered (a reply subject that is not an "
                    "inbox, or more than %g a second)",
                    self.room,
                    self.requests_refused,
                    REPLY_RATE,
                )
            return False
        return True

    async def _on_request(self, msg) -> None:
        nc = self._nc
        if nc is None or not self._may_answer(msg):
            return
        nonce = msg.data if len(msg.data) == rooms.NONCE_SIZE else b""
        data = self._calibration
        headers = rooms.calibration_headers(self.room_key, nonce, self._next_index, data)
        self.requests_answered += 1
        try:
            await nc.publish(msg.reply, data, headers=headers)
        except Exception as e:
            self.publish_errors += 1
            log.debug("calibration reply failed: %s", e)

    async def _on_roll_call(self, msg) -> None:
        nc = self._nc
        if nc is not None and self._may_answer(msg):
            try:
                await nc.publish(msg.reply, self.performer.encode())
            except Exception:
                pass
