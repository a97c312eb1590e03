"""The client's TCP session over asyncio streams: an async iterator of session events.

:class:`~protocol.connection.ClientSession` is sans-I/O; this module is its one
I/O loop, shared by the animation client, ``tracker-server recalibrate`` and the
benchmarks. It moves the daemon's bytes into the session with the loop's clock
as ``now``, writes whatever the session queued, runs the handshake deadline,
and yields the session's events one at a time::

    stream = await SessionStream.open(host, port, ClientSession(nonce, psk=key))
    async for ev in stream:
        match ev:
            case Ready():
                stream.session.subscribe(udp_port)  # sent before the next read
            case Closed(): ...

Two events are added to the session's own: :class:`Closed` when the socket ends
(the daemon hung up, or the connection broke) and :class:`Tick` when the time
asked for with :meth:`SessionStream.wake_at` has come. The iterator ends after
an event that ends the session (``Failed``, ``ByeReceived``) or the socket
(``Closed``); nothing the daemon sends makes it raise.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

from .connection import ByeReceived, ClientSession, Event, Failed

READ_SIZE = 65536


@dataclass(frozen=True, slots=True)
class Closed:
    """The connection ended.

    Attributes
    ----------
    established : bool
        Whether the handshake had completed before it ended.
    error : OSError or None
        Why it broke; None when the daemon closed it in order (end of stream).
    """

    established: bool
    error: OSError | None = None


@dataclass(frozen=True, slots=True)
class Tick:
    """The time given to :meth:`SessionStream.wake_at` came; ``now`` is the loop's clock."""

    now: float


StreamEvent = Event | Closed | Tick


class SessionStream:
    """Drive one :class:`ClientSession` over an asyncio stream reader and writer.

    Parameters
    ----------
    session : ClientSession
        The session, already started (see :meth:`open`).
    reader, writer : asyncio.StreamReader, asyncio.StreamWriter
        The connection to the daemon.
    """

    def __init__(
        self, session: ClientSession, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        self.session = session
        self.reader = reader
        self.writer = writer
        self.now = asyncio.get_running_loop().time()  # when the current events happened
        self._pending: list[StreamEvent] = []
        self._wake: float | None = None
        self._ended = False

    @classmethod
    async def open(
        cls, host: str, port: int, session: ClientSession, *, timeout: float | None = None
    ) -> SessionStream:
        """Connect to ``host:port`` and send HELLO.

        Raises TimeoutError or OSError when the connection cannot be made (the
        caller words them for its user: it knows what it was connecting to).
        """
        reader, writer = await asyncio.wait_for(asyncio.open_connection(host, port), timeout)
        stream = cls(session, reader, writer)
        session.start(stream.now)
        stream.flush()
        return stream

    # ------------------------------------------------------------------ output

    def flush(self) -> None:
        """Write what the session queued (the iterator does it before every read)."""
        data = self.session.data_to_send()
        if data and not self.writer.is_closing():
            self.writer.write(data)

    def wake_at(self, when: float | None) -> None:
        """Yield a :class:`Tick` once the loop's clock reaches ``when`` (None: no timer)."""
        self._wake = when

    async def aclose(self, bye: str | None = None, *, wait: float | None = 1.0) -> None:
        """Close the connection, saying BYE with ``bye`` first when given.

        Waits at most ``wait`` seconds for the socket to close; errors closing are
        not the user's concern and are dropped.
        """
        if bye is not None:
            self.session.close(bye)
            self.flush()
        self._ended = True
        try:
            self.writer.close()
            await asyncio.wait_for(self.writer.wait_closed(), wait)
        except (TimeoutError, OSError):
            pass

    # ------------------------------------------------------------------ input

    def __aiter__(self) -> SessionStream:
        return self

    async def __anext__(self) -> StreamEvent:
        while not self._pending:
            if self._ended:
                raise StopAsyncIteration
            self.flush()
            self._pending = await self._next_events()
        ev = self._pending.pop(0)
        if isinstance(ev, (Closed, Failed, ByeReceived)):
            # Nothing follows the end of the session (it drops further input anyway).
            self._ended = True
            self._pending.clear()
        return ev

    async def _next_events(self) -> list[StreamEvent]:
        loop = asyncio.get_running_loop()
        session = self.session
        self.now = now = loop.time()
        if self._wake is not None and now >= self._wake:
            self._wake = None
            return [Tick(now)]
        timeout: float | None = None
        if not session.established and session.deadline is not None:
            timeout = session.deadline - now
        if self._wake is not None:
            timeout = self._wake - now if timeout is None else min(timeout, self._wake - now)
        try:
            data = await asyncio.wait_for(
                self.reader.read(READ_SIZE), None if timeout is None else max(timeout, 0.0)
            )
        except TimeoutError:
            self.now = now = loop.time()
            late: list[StreamEvent] = list(session.check_timeout(now))
            return late or self._tick(now)
        except OSError as e:
            return [Closed(session.established, e)]
        self.now = now = loop.time()
        if not data:
            return [Closed(session.established)]
        return list(session.receive_data(data, now))

    def _tick(self, now: float) -> list[StreamEvent]:
        if self._wake is not None and now >= self._wake:
            self._wake = None
            return [Tick(now)]
        return []  # woke early (the clock's resolution): wait again
