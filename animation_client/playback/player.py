"""The playback core of the client, without any window: source -> decoder -> playback and sinks.

One :meth:`Player.tick` per display frame: it takes the events due from the
input source, feeds packets to the decoder (which hands each applied frame to
its output sinks: a JSONL dump, a VMC sender...), pushes the frames the decoder
returns into the playback buffer and samples it for the faces. Data goes one
way: the decoder knows nothing of the player. Time is passed in, so the same core runs under a window,
offscreen, or with no window at all.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from animation_client.faces.eyes import eye_rows
from animation_client.input.events import End, Fatal, Packet, Session, State, TrackerState, Warning
from animation_client.input.source import Source
from animation_client.playback.decoder import AppliedFrame, Decoder
from animation_client.playback.pacing import FrameRateMeter
from animation_client.playback.timeline import Playback, PlaybackSample, PoseHold, pose_rows
from protocol import CalibrationPacket

# The daemon words its reasons for its own log ("searching: ...", "looking for beads: ..."):
# after the state word those openings say the same thing twice.
_REASON_OPENINGS = ("calibration: ", "searching: ", "looking for beads: ")


def tracker_text(state: str, reason: str) -> str:
    """The daemon's tracking state and reason in one line for a person.

    >>> tracker_text("searching", "looking for beads: found 11 of 14 markers")
    'searching — found 11 of 14 markers'
    """
    for opening in _REASON_OPENINGS:
        if reason.startswith(opening):
            reason = reason[len(opening) :]
    return state + (f" — {reason}" if reason else "")


@dataclass
class Stats:
    """Figures for the overlay."""

    source_state: str = "starting"
    tracker_state: str = ""  # the daemon's "tracked", "searching — found 11 of 14 markers; ..."
    frame_rate: float = 0.0
    latency_ms: float | None = None
    loss: float = 0.0
    received: int = 0
    dropped: int = 0


MAX_PLAUSIBLE_LATENCY_MS = 60_000.0  # beyond this the capture time is not on the wall clock


class Player:
    """Wires an input source to a decoder and a playback buffer.

    Parameters
    ----------
    source : Source
        The input (animation_client.input.source): a stream, a daemon, a room performer...
    decoder : Decoder
    playback : Playback
    warn : callable(str)
        Where warnings go (stderr in the CLI).
    info : callable(str), optional
        Where connection state changes are reported.
    wall : callable() -> float
        Wall-clock seconds, to measure latency from capture (capture times
        are wall-clock microseconds at the tracker).
    """

    def __init__(
        self,
        source: Source,
        decoder: Decoder,
        playback: Playback,
        warn=print,
        wall=time.time,
        info=None,
        head_pose: bool = True,
        mono_ns=time.monotonic_ns,
    ):
        self.head_pose = head_pose
        self.source, self.decoder, self.playback = source, decoder, playback
        self.warn, self.wall, self.info = warn, wall, info
        self.mono_ns = mono_ns
        self._connected_once = False
        self.stats = Stats()
        self.fatal: str | None = None
        self.ended = False
        self._arrivals = FrameRateMeter()  # frames applied in the last second
        self._status_requested_at: float | None = None
        self.last_sample: PlaybackSample | None = None
        # Local times from which the frames applied in the last tick can be shown (frames
        # stamped off a socket only: a paced reader's frames come on the loop's own ticks)
        self.ready: list[float] = []
        self._fresh: list[tuple[float, int]] = []  # (arrival, capture us) applied this tick
        self._stamped = False
        self.pose_hold = PoseHold()
        self._said_unverified = False
        self._refused_said: tuple[int, float | None] = (0, None)  # (count said, when)

    def play_frame(self, frame: AppliedFrame, calibration: CalibrationPacket | None) -> None:
        """Push one applied frame (with the calibration it was applied under) into the playback."""
        pose = None
        packet = frame.packet
        hp = packet.head_pose
        if self.head_pose and hp is not None and calibration is not None:
            # Shifts in the performer's face widths, so each face moves in proportion.
            fw = calibration.metrics.face_width
            pose = pose_rows(hp.roll, hp.scale, hp.x / fw, hp.y / fw, hp.yaw, hp.pitch)
            # A pose the tracker is not sure of: the head holds still (the last sure pose).
            pose = self.pose_hold.rows(pose, packet.pose_unsure, frame.t_us / 1e6)
        eyes = packet.eyes  # measured eyes, when the tracker sends them (None: not measured)
        self.playback.push(
            frame.index,
            frame.t_us,
            frame.params_array(),
            frame.arrival,
            pose,
            None if eyes is None else eye_rows(eyes),
        )
        self._arrivals.add(frame.arrival)
        if self._stamped:
            self._fresh.append((frame.arrival, frame.t_us))
        # Capture times of a recording are in the past: no meaningful latency then. Nor
        # before a calibration ties the capture clock to the wall clock, or from a capture
        # time that is not on it at all (the line would read "1797302079474 ms").
        if self.source.live and calibration is not None:
            lat = (self.wall() - frame.t_us / 1e6) * 1e3
            self.stats.latency_ms = lat if -1e3 < lat < MAX_PLAUSIBLE_LATENCY_MS else None

    def tick(self, now: float, display_at: float | None = None) -> PlaybackSample:
        """Take the input due at ``now`` and sample the playback for the display.

        ``display_at`` is when the frame being drawn will be seen (``now`` plus the
        time it takes to render): the face shows the stream as it will be then.
        Afterwards :attr:`ready` holds, for each frame applied, the earliest start
        of a display frame that shows it: its arrival, or later if the jitter
        buffer holds it (for a :class:`~animation_client.playback.pacing.DisplayClock`).
        """
        mono = None
        for ev in self.source.poll(now):
            if isinstance(ev, Packet):
                arrival = now
                self._stamped = ev.received_ns is not None
                if ev.received_ns is not None:
                    # When it really arrived, on the loop's clock (which runs at wall rate
                    # for live sources): the playback measures network jitter, not polling.
                    if mono is None:
                        mono = self.mono_ns()
                    arrival = now - max(0, mono - ev.received_ns) / 1e9
                for frame in self.decoder.feed(ev.data, arrival, datagram=ev.datagram):
                    self.play_frame(frame, self.decoder.calibration)
            elif isinstance(ev, Session):
                self.decoder.start_session(ev.session_id, ev.frame_key, ev.first_index)
            elif isinstance(ev, State):
                self.stats.source_state = ev.text
                # Connection changes go to the console, except the first attempt's
                # "connecting" (a failure there is one error line of its own).
                self._connected_once |= ev.text.startswith("connected")
                if self.info is not None and (self._connected_once or not ev.text.startswith("connecting")):
                    self.info(ev.text)
            elif isinstance(ev, TrackerState):
                text = tracker_text(ev.state, ev.reason)
                if text != self.stats.tracker_state and ev.state == "searching" and self.info:
                    self.info(f"tracker: {text}")  # what the performer must do, in the log too
                self.stats.tracker_state = text
            elif isinstance(ev, Warning):
                self.warn(ev.text)
            elif isinstance(ev, Fatal):
                self.fatal = ev.text
            elif isinstance(ev, End):
                self.ended = True
                self.stats.source_state = ev.text
        self._stamped = False
        lead = 0.0 if display_at is None else max(0.0, display_at - now)
        self.ready = []
        for arrival, t_us in self._fresh:
            due = self.playback.due(t_us)
            if due is not None:
                self.ready.append(max(arrival, due - lead))
        self._fresh.clear()
        d = self.decoder
        if d.unverified and not self._said_unverified and self.source.live:
            self._said_unverified = True
            who = self.source.name
            self.warn(
                f"{'performer ' + who if who else 'the stream'} signs its frames, but this viewer has "
                "no key to check them (--psk-file): they are played unverified, and anyone who can "
                "publish to the room could put words in its mouth"
            )
        if d.fatal is not None and self.fatal is None:
            self.fatal = d.fatal  # a sink failed (e.g. --dump-jsonl on a full disk)
        # The daemon's state for the overlay, and a calibration for frames of an epoch we
        # lack (the daemon pushes them, but ask): one STATUS request a second.
        if self._status_requested_at is None or now - self._status_requested_at > 1.0:
            self.source.request_status()
            self._status_requested_at = now
        self._say_refused(now)
        s = self.stats
        s.frame_rate = self._arrivals.rate(now)
        s.loss = d.loss_ratio()
        s.received = d.applied
        s.dropped = sum(d.dropped.values())
        self.last_sample = self.playback.sample(now if display_at is None else max(now, display_at))
        return self.last_sample

    # Refusals the viewer must hear of: frames that claim what the stream cannot be (another
    # sender's, a forged capture time or index). Said once five have come, then at most every
    # 10 s.
    SUSPECT = ("time_jump", "jump", "bad_tag", "foreign_source")

    def _say_refused(self, now: float) -> None:
        d = dict(self.decoder.dropped)
        if getattr(self.playback, "ahead", 0):
            d["ahead"] = self.playback.ahead  # captured "before" they could have arrived
        n = sum(d.get(k, 0) for k in (*self.SUSPECT, "ahead"))
        said, at = self._refused_said
        # a few in flight over a daemon's restart are normal (old-key frames): five or more
        if n - said >= 5 and (at is None or now - at >= 10.0):
            kinds = ", ".join(f"{k} {d[k]}" for k in (*self.SUSPECT, "ahead") if d.get(k))
            self.warn(
                f"refused {n} frames that cannot be the performer's ({kinds}): another sender "
                "on the network, or a damaged stream; a --psk-file on both sides stops forgeries"
            )
            self._refused_said = (n, now)

    def close(self) -> None:
        self.source.close()
