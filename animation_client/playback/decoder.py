"""From packets to applied frames: calibration tracking, ordering, epochs, sinks. Pure.

Every packet that reaches the client (a calibration over TCP or in a stream
file, a frame over UDP or in a stream file) goes through :meth:`Decoder.feed`.
Frames pass through :class:`protocol.FrameReceiver`, which drops stale,
duplicate, replayed and out-of-order ones by sequence number. A frame of a
calibration epoch the client does not hold yet waits (bounded) until that
calibration arrives, then is applied in order; frames of an epoch that is
superseded are dropped.

An *applied* frame is handed to every sink: callables
``sink(frame: AppliedFrame, calibration: CalibrationPacket)``, e.g. the
playback buffer, the ``--dump-jsonl`` writer, or a VMC sender.
"""

from __future__ import annotations

import json
import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

import protocol
from protocol import CalibrationPacket, FramePacket, FrameReceiver
from protocol.frame import EPOCH_MOD
from protocol.wire import PacketType

log = logging.getLogger("animation_client.decoder")

_CALIBRATION = int(PacketType.CALIBRATION)


@dataclass(frozen=True, slots=True)
class AppliedFrame:
    packet: FramePacket
    index: int  # extended sequence number
    t_us: int  # capture time, microseconds (unwrapped)
    lost: int  # frames skipped before this one
    arrival: float  # local time it arrived, seconds

    @property
    def params(self) -> list[list[float] | None]:
        return self.packet.params

    def params_array(self) -> np.ndarray:
        return self.packet.params_array()


Sink = Callable[[AppliedFrame, CalibrationPacket], None]


class Decoder:
    """Packets in, applied frames out to sinks; counts everything it drops, by reason."""

    def __init__(self, psk: bytes | None = None, max_pending: int = 90):
        self.receiver = FrameReceiver(psk)
        self.sinks: list[Sink] = []
        self._pending: deque[tuple[protocol.AcceptedFrame, float]] = deque(maxlen=max_pending)
        self.waiting_since: float | None = None
        self.applied = 0
        self.calibrations = 0
        self.dropped: dict[str, int] = {}
        self.fatal: str | None = None  # a sink that cannot go on (e.g. a full disk)
        self.unverified = 0  # frames signed by their sender, applied without a key to check them
        self.sink_errors = 0  # frames an output failed on (a bug, a value it cannot take)
        self.live_session: bytes | None = None  # session id of a live (network) session

    @property
    def calibration(self) -> CalibrationPacket | None:
        return self.receiver.calibration

    def _drop(self, reason: str, n: int = 1) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + n

    def start_session(
        self, session_id: bytes, frame_key: bytes | None = None, first_index: int | None = None
    ) -> None:
        """A new session (e.g. after a reconnect): new sequence space and frame key."""
        self.receiver.set_session(session_id, key=frame_key, first_index=first_index)
        self.live_session = session_id
        if self.receiver.calibration is not None and self.receiver.calibration.session_id != session_id:
            self.receiver.calibration = None
        self._pending.clear()
        self.waiting_since = None

    def feed(self, data: bytes, now: float, datagram: bool = False) -> list[AppliedFrame]:
        """Process one packet's bytes; returns the frames applied because of it.

        ``datagram``: it came over UDP. The daemon sends calibrations over TCP only,
        and calibrations carry no tag, so one arriving as a datagram is refused.
        """
        if len(data) >= 3 and data[0] == 0xFC and data[2] == _CALIBRATION:
            if datagram:
                self._drop("calibration_over_udp")
                return []
            try:
                cal = protocol.decode(data)
            except protocol.ProtocolError as e:
                self._drop(e.reason)
                return []
            if self.live_session is not None and cal.session_id != self.live_session:
                # A live session's calibrations are of its own session id (WELCOME's).
                self._drop("foreign_calibration")
                return []
            return self.set_calibration(cal, now)
        try:
            acc = self.receiver.receive(data)
        except protocol.ProtocolError as e:
            self._drop(e.reason)
            return []
        held = self.receiver.calibration
        if not acc.calibrated or held is None:
            if self._pending.maxlen == len(self._pending):
                self._drop("pending_overflow")
            self._pending.append((acc, now))
            if self.waiting_since is None:
                self.waiting_since = now
            return []
        return [self._apply(acc, now, held)]

    def set_calibration(self, cal: CalibrationPacket, now: float) -> list[AppliedFrame]:
        self.receiver.set_calibration(cal)
        self.calibrations += 1
        out = []
        epoch = cal.epoch % EPOCH_MOD
        for acc, arrival in self._pending:
            if acc.packet.epoch == epoch:
                out.append(self._apply(self.receiver.anchor(acc), arrival, cal))
            else:
                self._drop("epoch")
        self._pending.clear()
        self.waiting_since = None
        return out

    def _apply(self, acc: protocol.AcceptedFrame, arrival: float, cal: CalibrationPacket) -> AppliedFrame:
        f = AppliedFrame(acc.packet, acc.index, acc.t_us, acc.lost, arrival)
        self.applied += 1
        if acc.packet.tag is not None and self.receiver.psk is None:
            self.unverified += 1
        for sink in list(self.sinks):
            try:
                sink(f, cal)
            except SinkFailed as e:
                self.sinks.remove(sink)
                self.fatal = self.fatal or str(e)
            except Exception as e:  # an output's bug costs it this frame, never the client
                self.sink_errors += 1
                if self.sink_errors == 1 or self.sink_errors % 1000 == 0:
                    log.warning(
                        "an output failed on frame %d (%d failures so far): %s: %s",
                        f.index,
                        self.sink_errors,
                        type(e).__name__,
                        str(e)[:120],
                    )
        return f

    @property
    def pending(self) -> int:
        return len(self._pending)

    def loss_ratio(self) -> float:
        r = self.receiver
        total = r.accepted + r.lost
        return r.lost / total if total else 0.0


class SinkFailed(Exception):
    """A sink cannot go on; the message is one line for the user (the client exits 2)."""


class JsonlDump:
    """Sink writing ``{"seq", "t_us", "params"}`` per applied frame, flushed line by line."""

    def __init__(self, f, name: str = "--dump-jsonl"):
        self.f = f
        self.name = name
        self.lines = 0

    def __call__(self, frame: AppliedFrame, calibration) -> None:
        try:
            self.f.write(
                json.dumps(
                    {"seq": frame.index, "t_us": frame.t_us, "params": frame.params}, separators=(",", ":")
                )
                + "\n"
            )
            self.f.flush()
        except OSError as e:
            try:
                self.f.close()  # closes the file even though the flush inside fails again
            except OSError:
                pass
            raise SinkFailed(
                f"cannot write {self.name}: {e.strerror or e} (after {self.lines} lines)"
            ) from None
        self.lines += 1


class PerformerDump:
    """``--dump-jsonl`` for a room: every line names its performer."""

    def __init__(self, f, name: str):
        self.f, self.name = f, name

    def __call__(self, frame: AppliedFrame, calibration) -> None:
        self.f.write(
            json.dumps(
                {"performer": self.name, "seq": frame.index, "t_us": frame.t_us, "params": frame.params},
                separators=(",", ":"),
            )
            + "\n"
        )
        self.f.flush()
