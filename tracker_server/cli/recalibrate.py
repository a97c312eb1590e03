"""``tracker-server recalibrate HOST:PORT``: ask a running daemon to calibrate again.

Connects as a client (``protocol.connection.ClientSession``: HELLO, WELCOME,
the key proofs when ``--psk-file`` is given), sends RECALIBRATE and waits for
the calibration with a new epoch, which the daemon pushes to every client::

    $ tracker-server recalibrate 127.0.0.1:7370
    recalibrating: hold a relaxed face (3 s) ... recalibrated: epoch 4

Exit status 0 once the new calibration arrived; 2 with one line on stderr when
it cannot be had: no daemon, a wrong key, a daemon that just recalibrated
(busy), a bad address, or no new calibration before ``--timeout``.
"""

from __future__ import annotations

import asyncio
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from protocol.connection import (
    ByeReceived,
    CalibrationReceived,
    ClientSession,
    ErrorReceived,
    Failed,
    Ready,
    StatusReceived,
    said,
)
from protocol.session import ErrorCode
from protocol.session_asyncio import Closed, SessionStream, Tick
from tracker_server import TRACKER_NAME, __version__
from tracker_server.cli import UserError

DEFAULT_TIMEOUT_S = 20.0
STATUS_POLL_S = 0.3  # STATUS asked for this often while waiting (the daemon caches 0.25 s)
PENDING = ("requested", "counting down", "calibrating")


def add_arguments(p) -> None:
    p.add_argument("address", metavar="HOST:PORT", help="the daemon's TCP address, e.g. 127.0.0.1:7370")
    p.add_argument(
        "--psk-file",
        type=Path,
        metavar="KEYFILE",
        help="file holding the daemon's pre-shared key (when it was started with --psk-file)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        metavar="S",
        help="give up when no new calibration came within S seconds, countdown included "
        "(default %(default)s)",
    )


def parse_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[v6]:PORT`` too) as ``(host, port)``; UserError naming what is wrong."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host:
        raise UserError(f"{text[:60]!r} is not HOST:PORT; give the daemon's address, e.g. 127.0.0.1:7370")
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise UserError(f"{text[:60]!r}: the port must be a number in 1..65535, e.g. 127.0.0.1:7370")
    return host, int(port)


@dataclass
class Watch:
    """What the daemon said since RECALIBRATE was sent, and what that means (sans-I/O).

    ``epoch`` is the newest epoch known before the request. The answer is a
    higher one that came after the countdown: a calibration made during it (a
    face that just came into view) is not the one asked for, so while the
    daemon's STATUS says the request is still ``requested`` or ``counting
    down`` a new epoch only counts once a later STATUS shows the request done.
    """

    epoch: int = -1
    asked_at: float | None = None
    countdown_s: float | None = None  # from the first STATUS that shows the request
    new_epoch: int | None = None
    reason: str = ""  # the daemon's last tracking reason
    busy: str = ""  # set when the daemon ignored the request
    state: str | None = None  # the request's state in the last STATUS (None: not said)
    status: dict[str, Any] = field(default_factory=dict)

    def calibration(self, epoch: int) -> None:
        if not self.status:
            # Before the answer to RECALIBRATE: the current calibration, pushed on connecting
            # (the daemon answers the request with a STATUS before any calibration it causes).
            self.epoch = max(self.epoch, epoch)
        elif epoch > self.epoch and self.state not in ("requested", "counting down"):
            self.new_epoch = epoch

    def on_status(self, fields: dict[str, Any], now: float) -> None:
        self.status = fields
        self.reason = str(fields.get("tracking_reason", "") or "")
        if self.asked_at is None:
            return
        recal = fields.get("recalibration")
        state = recal.get("state") if isinstance(recal, dict) else None
        self.state = state if isinstance(state, str) else None
        epoch = fields.get("epoch")
        if isinstance(epoch, int) and epoch > self.epoch and self.state not in PENDING:
            self.new_epoch = epoch  # done (or an older daemon that does not say)
            return
        if not isinstance(recal, dict):
            return  # an older daemon says nothing of it: wait for the calibration
        if state in PENDING:
            if self.countdown_s is None:
                cd = recal.get("countdown_s")
                self.countdown_s = float(cd) if isinstance(cd, (int, float)) else 0.0
        elif state == "idle" and now - self.asked_at >= STATUS_POLL_S:
            # A fresh STATUS (the daemon caches it a moment), nothing pending and no new
            # epoch: the request was ignored (one answered from the cache may have shown
            # the end of an earlier recalibration as pending).
            retry = recal.get("retry_in_s")
            later = f"; try again in {retry:.1f} s" if isinstance(retry, (int, float)) and retry > 0 else ""
            self.busy = f"the daemon is busy: it recalibrated moments ago and ignored this request{later}"


async def recalibrate(host: str, port: int, psk: bytes | None, timeout: float, say=print) -> int:
    """Ask the daemon at ``host:port`` to recalibrate; the new epoch, or UserError."""
    loop = asyncio.get_running_loop()
    start = loop.time()
    deadline = start + timeout
    where = f"{host}:{port}"
    session = ClientSession(
        os.urandom(16), psk=psk, peer=f"{TRACKER_NAME} {__version__} recalibrate", handshake_timeout=timeout
    )
    try:
        stream = await SessionStream.open(host, port, session, timeout=timeout)
    except TimeoutError:
        raise UserError(f"cannot connect to {where}: timed out after {timeout:g} s") from None
    except OSError as e:
        why = "connection refused" if isinstance(e, ConnectionRefusedError) else (e.strerror or str(e))
        raise UserError(
            f"cannot connect to {where}: {why}; is `tracker-server serve` running there "
            "(its --listen address)?"
        ) from None
    watch = Watch()
    announced = False
    try:
        next_poll: float | None = None
        stream.wake_at(deadline)
        async for ev in stream:
            now = stream.now
            match ev:
                case Tick():
                    if now >= deadline:
                        break
                case Closed(error=None):
                    raise UserError(f"{where} closed the connection{_reason_hint(watch)}")
                case Closed(error=OSError() as broke):
                    raise UserError(f"{where}: the connection broke ({broke.strerror or broke})")
                case Failed(kind=kind, message=message, error=error):
                    if kind == "refused" and error is not None and error.code == ErrorCode.TOO_MANY_CLIENTS:
                        raise UserError(f"{where}: the daemon is busy: {said(error.reason)}")
                    if kind == "timeout":
                        raise UserError(f"{where}: no answer to the handshake within {timeout:g} s")
                    raise UserError(f"{where}: {message}")
                case Ready():
                    session.recalibrate()
                    watch.asked_at = now
                    next_poll = now + STATUS_POLL_S
                case CalibrationReceived():
                    try:
                        watch.calibration(ev.packet().epoch)
                    except (ValueError, TypeError):
                        pass  # a malformed push says nothing about the epoch
                case StatusReceived(fields=fields):
                    watch.on_status(fields, now)
                case ErrorReceived(reason=reason):
                    raise UserError(f"{where}: the daemon refused: {said(reason)}")
                case ByeReceived(reason=reason):
                    raise UserError(f"{where}: the daemon closed the session ({said(reason) or 'no reason'})")
            if watch.new_epoch is not None:
                break
            if watch.busy:
                raise UserError(f"{where}: {watch.busy}")
            if watch.countdown_s is not None and not announced:
                announced = True
                wait_s = f" ({watch.countdown_s:g} s)" if watch.countdown_s > 0 else ""
                say(f"recalibrating: hold a relaxed face{wait_s} ...", end=" ", flush=True)
            if next_poll is not None and loop.time() >= next_poll:
                session.request_status()  # sent before the next read
                next_poll = loop.time() + STATUS_POLL_S
            stream.wake_at(deadline if next_poll is None else min(deadline, next_poll))
        if watch.new_epoch is None:
            raise UserError(
                f"{where}: no new calibration within {timeout:g} s{_reason_hint(watch)}; "
                "is the face in view, relaxed and lit? (--timeout S waits longer)"
            )
        if not announced:
            say("recalibrating ...", end=" ", flush=True)
        say(f"recalibrated: epoch {watch.new_epoch}")
        announced = False
        return watch.new_epoch
    finally:
        if announced:  # the line said "recalibrating ..."; end it before the error
            say("")
        await stream.aclose("recalibrated")


def _reason_hint(watch: Watch) -> str:
    return f" (the daemon says: {said(watch.reason)})" if watch.reason else ""


def run(args) -> int:
    host, port = parse_address(args.address)
    if not (0 < args.timeout <= 3600):  # also rejects NaN
        raise UserError(f"--timeout {args.timeout}: give 0 < seconds <= 3600")
    psk = None
    if args.psk_file is not None:
        from facecast_common.key_files import load_psk

        psk = load_psk(args.psk_file)
    asyncio.run(recalibrate(host, port, psk, args.timeout))
    return 0
