"""The receiving side's frame logic, sans-I/O: bytes in, accepted frames out.

``FrameReceiver.receive`` decodes a datagram, extends its 16-bit sequence
number, verifies the tag when a key is set, rejects replays, duplicates and
frames older than the newest accepted (so playback never goes backwards),
unwraps the 32-bit capture time, and says whether the frame belongs to the
calibration the receiver holds. Every rejection is a ProtocolError subclass
with a ``reason``, so callers count them.

**Plausible gaps.** No single frame may move the sequence window far: a frame
more than ``max_gap`` indices past the newest accepted one is held, not
accepted, until ``confirm`` further frames arrive that follow it closely
(each within ``confirm_gap`` of the previous). Genuine frames after a long
outage confirm themselves within a few frames; one forged or replayed frame
(or a few scattered ones) never confirms, so it cannot make the receiver drop
every genuine frame as old. The rule is the same with and without a key.

**A stream's first frame.** Without a WELCOME (a stream file) the first frame
sets the start. If it was corrupt (its sequence number far from the rest),
the frames after it would all be old; so when ``confirm`` + 1 frames in a
row, following each other closely, fall behind a lone first frame, they
start the stream instead (counted ``first_frame_outlier``).

**Plausible capture times.** Playback follows capture times and never goes
backwards, so one frame stamped far ahead would make every genuine frame
after it look old (a forged frame 2 s ahead once cost half the display ticks
and showed the forged face on the rest). A frame more than ``MAX_TIME_JUMP_US`` plus
``MAX_STEP_US`` per index ahead of the newest accepted one is held like a
jump (``time_jump``) until ``confirm`` further frames follow it closely in
time and index: a genuine pause (the daemon lost the face, the camera
stalled) costs the two frames that confirm it, a forged time never confirms.
Smaller leads, and times that run backwards, are the playback's to judge
against the arrival clock (animation_client.playback.timeline): refusing them
here would let one accepted forgery make the genuine frames after it look old.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from .auth import ReplayWindow, SequenceExtender, derive_stream_key, verify_frame
from .calibration import CalibrationPacket
from .errors import ProtocolError, Replay
from .frame import EPOCH_MOD, TIME_MOD, FramePacket, unwrap
from .packets import decode

MAX_GAP = 64  # frames a single frame may move the window (2 s at 30 fps)
CONFIRM = 2  # further frames that must follow a larger jump
CONFIRM_GAP = 4  # how closely they must follow (loss allowed in between)
MAX_TIME_JUMP_US = 1_000_000  # a capture-time lead that no stall of a live daemon explains...
MAX_STEP_US = 250_000  # ...plus this per index (a 4 fps floor), beyond which a frame is held


class StaleFrame(ProtocolError):
    """A frame at or behind the newest accepted index (a replay or a late duplicate)."""

    reason = "stale"

    def __init__(self, index: int, newest: int):
        self.value, self.newest = index, newest
        super().__init__(f"frame {index} is older than the newest accepted frame {newest}")


class NotAFrame(ProtocolError):
    """A datagram that is a valid packet but not a frame (frames are the only UDP traffic)."""

    reason = "not_frame"

    def __init__(self, kind: str):
        self.value = kind
        super().__init__(f"expected a frame packet, got {kind}")


class ImplausibleJump(ProtocolError):
    """A frame far ahead of the newest accepted one, not (yet) confirmed by the frames after it."""

    reason = "jump"

    def __init__(self, index: int, newest: int):
        self.value, self.newest = index, newest
        super().__init__(
            f"frame {index} is {index - newest} frames past the newest accepted "
            f"frame {newest}: held until the frames after it confirm the jump"
        )


class ImplausibleTime(ProtocolError):
    """A frame whose capture time cannot follow the newest accepted one's (module docstring)."""

    reason = "time_jump"

    def __init__(self, index: int, dt_us: int):
        self.value = dt_us
        super().__init__(
            f"frame {index}: its capture time jumps {dt_us / 1e6:.3f} s ahead of the newest "
            "accepted frame's; held until the frames after it confirm it"
        )


@dataclass(frozen=True, slots=True)
class AcceptedFrame:
    """A frame the receiver took: the packet, its full index and capture time."""

    packet: FramePacket
    index: int  # extended sequence number
    t_us: int  # unwrapped capture time, microseconds
    calibrated: bool  # epoch matches the held calibration
    lost: int  # frames skipped since the previous accepted one
    anchored: bool = True  # False: accepted before any time base, t_us is the wrapped 32-bit time


class FrameReceiver:
    """Frame acceptance for one receiver.

    Parameters
    ----------
    psk : bytes or None
        Pre-shared key. With a key every frame must carry a valid tag. The frame key of a
        live session is given to :meth:`set_session` (it depends on the handshake); a
        stream file's key is derived from the key and the calibration's session id.
    max_gap, confirm, confirm_gap : int
        The plausible-gap rule (module docstring).
    """

    def __init__(
        self,
        psk: bytes | None = None,
        *,
        max_gap: int = MAX_GAP,
        confirm: int = CONFIRM,
        confirm_gap: int = CONFIRM_GAP,
    ):
        self.psk = psk
        self.max_gap, self.confirm, self.confirm_gap = max_gap, confirm, confirm_gap
        self._key: bytes | None = None
        self.session_id: bytes | None = None
        self.calibration: CalibrationPacket | None = None
        self._floor: int | None = None  # first index of the session, when known (WELCOME)
        self._ext = SequenceExtender()
        self._window = ReplayWindow()
        self._jump: tuple[int, int] | None = None  # (last index, frames seen) of a held jump
        self._tjump: tuple[int, int, int] | None = None  # (index, time, frames seen) of a held time
        self._behind_first: tuple[int, int] | None = None  # (index, run) behind a lone first frame
        self._last_t: int | None = None
        self._anchored = False  # _last_t is placed against a time base
        self.accepted = 0
        self.lost = 0
        self.rejected: dict[str, int] = {}

    def set_session(
        self, session_id: bytes, *, key: bytes | None = None, first_index: int | None = None, version: int = 2
    ) -> None:
        """Start a new session: new sequence space and, with a key, a new frame key.

        ``key`` is the frame key of a live connection (``derive_connection_key``); without
        it, a receiver with a psk uses the stream-file key of ``session_id``.
        ``first_index`` is the daemon's frame counter from WELCOME: frames before it are
        stale, and the 16-bit sequence numbers are extended from it.
        """
        self.session_id = session_id
        if self.psk is None:
            self._key = None
        else:
            self._key = key if key is not None else derive_stream_key(self.psk, session_id, version)
        self._floor = first_index
        self._ext = SequenceExtender(first_index - 1 if first_index else None)
        self._window = ReplayWindow()
        self._jump = None
        self._tjump = None
        self._behind_first = None
        cal = self.calibration
        self._last_t = cal.time_base_us if cal is not None and cal.session_id == session_id else None
        self._anchored = self._last_t is not None

    def set_calibration(self, cal: CalibrationPacket) -> None:
        """Hold ``cal``: frames of its epoch count as calibrated; another session starts afresh."""
        # A calibration of the session already started keeps its sequence state
        # (frames may have been accepted before the calibration push arrived).
        if cal.session_id != self.session_id:
            self.set_session(cal.session_id, version=cal.version)
        self.calibration = cal
        if cal.time_base_us is not None and not self._anchored:
            # Frames may have come before the calibration push (UDP overtakes TCP): their
            # times were only the wrapped 32-bit ones. Place the newest next to the time
            # base, so the frames after it get their full capture times, not wrapped ones.
            last = self._last_t
            self._last_t = cal.time_base_us if last is None else unwrap(last, cal.time_base_us, TIME_MOD)
            self._anchored = True

    def anchor(self, frame: AcceptedFrame) -> AcceptedFrame:
        """``frame`` with its full capture time if it was accepted before any time base
        (a frame held for its calibration) and one is known now; else ``frame`` itself."""
        if frame.anchored or not self._anchored or self._last_t is None:
            return frame
        return replace(frame, t_us=unwrap(frame.packet.t_us, self._last_t, TIME_MOD), anchored=True)

    def receive(self, data: bytes) -> AcceptedFrame:
        """Decode, check and accept one datagram; a ProtocolError says why not (and is counted)."""
        try:
            return self._receive(data)
        except ProtocolError as e:
            self.rejected[e.reason] = self.rejected.get(e.reason, 0) + 1
            raise

    def _first_contradicted(self, index: int) -> bool:
        """``confirm`` + 1 frames in a row behind a lone first frame, each following the one
        before within ``confirm_gap``: it is the first frame that was wrong."""
        run = self._behind_first
        if run is not None and 0 < index - run[0] <= self.confirm_gap:
            run = (index, run[1] + 1)
        else:
            run = (index, 1)
        self._behind_first = run
        return run[1] > self.confirm

    def _plausible(self, index: int, ref: int) -> bool:
        """Apply the plausible-gap rule to a verified frame past ``ref``, the newest accepted
        one (or the one before the floor)."""
        if index - ref <= self.max_gap:
            return True
        held = self._jump
        if held is not None and 0 < index - held[0] <= self.confirm_gap:
            if held[1] >= self.confirm:
                self._jump = None
                return True
            self._jump = (index, held[1] + 1)
        else:
            self._jump = (index, 1)
        return False

    def _time_allowance(self, di: int) -> int:
        return MAX_TIME_JUMP_US + di * MAX_STEP_US

    def _plausible_time(self, index: int, t: int, di: int, dt: int) -> None:
        """Apply the capture-time rule to a frame ``di`` indices and ``dt`` µs past the newest
        accepted one; returns when it is plausible (or confirmed), raises otherwise."""
        if dt <= self._time_allowance(di):  # an earlier time is the playback's to judge
            self._tjump = None
            return
        held = self._tjump
        if (
            held is not None
            and 0 < index - held[0] <= self.confirm_gap
            and 0 <= t - held[1] <= self._time_allowance(index - held[0])
        ):
            if held[2] >= self.confirm:
                self._tjump = None
                return
            self._tjump = (index, t, held[2] + 1)
        else:
            self._tjump = (index, t, 1)
        raise ImplausibleTime(index, dt)

    def _receive(self, data: bytes) -> AcceptedFrame:
        packet = decode(data)
        if not isinstance(packet, FramePacket):
            raise NotAFrame(type(packet).__name__)
        index = self._ext.estimate(packet.seq)
        if self.psk is not None:
            if self._key is None:
                raise NotAFrame("an authenticated frame before any calibration")
            verify_frame(self._key, index, data, packet)
        newest = self._window.highest
        if newest >= 0 and index <= newest:
            if self._window.seen(index):
                raise Replay(index)  # a copy of a frame already accepted
            if self._floor is None and self.accepted == 1 and self._first_contradicted(index):
                # A stream's first frame, with no WELCOME to anchor it, was an outlier (a
                # corrupt sequence number): the frames after it agree among themselves, not
                # with it. They start the stream; the window starts again from them.
                self._window = ReplayWindow()
                self._ext = SequenceExtender()
                self._jump = self._tjump = None
                cal = self.calibration
                base = cal.time_base_us if cal is not None and cal.session_id == self.session_id else None
                self._last_t, self._anchored = base, base is not None
                self.rejected["first_frame_outlier"] = self.rejected.get("first_frame_outlier", 0) + 1
                return self._receive(data)
            raise StaleFrame(index, newest)  # late (playback never goes backwards)
        floor = self._floor
        if floor is not None and index < floor:
            raise StaleFrame(index, floor - 1)
        # The jump is measured from the newest accepted frame, or from the floor before any.
        ref = newest if newest >= 0 else (None if floor is None else floor - 1)
        if ref is not None and not self._plausible(index, ref):
            raise ImplausibleJump(index, ref)
        t = packet.t_us if self._last_t is None else unwrap(packet.t_us, self._last_t, TIME_MOD)
        if newest >= 0 and self._last_t is not None:
            self._plausible_time(index, t, index - newest, t - self._last_t)
        self._window.accept(index)
        self._ext.commit(index)
        lost = index - newest - 1 if newest >= 0 else 0
        self.lost += lost
        self.accepted += 1
        self._last_t = t
        cal = self.calibration
        calibrated = cal is not None and cal.epoch % EPOCH_MOD == packet.epoch
        return AcceptedFrame(packet, index, t, calibrated, lost, self._anchored)
