"""Jitter buffer, interpolation, extrapolation, hold and ease to neutral: stream frames in,
display-rate parameters out.

Pure: the caller passes the local time (seconds, any monotonic origin) into
every call, so tests drive it with exact clocks.

Frames are placed on the local clock by their transit ``local - capture``
(:mod:`animation_client.playback.jitter`): the least delayed frame of the last seconds
gives the *base*, and the playout delay covers the jitter above it, adapting
to the network (close to zero on loopback, growing under jitter and shrinking
back), or fixed with ``delay_s`` (the client's ``--jitter-ms``). A display tick
at local time ``now`` shows the stream as it was at capture time
``now - (base + delay)``: between two frames the parameters are interpolated;
past the newest frame (a late or lost frame, or a buffer shorter than a frame
interval) they are extrapolated along the last frames' velocity, which decays
(time constant ``extrapolate_tau_s``), never further than the last frame's own
change and within the wire's range, and stops after ``extrapolate_s``, so a
guess is brief and bounded. When the frame that was guessed arrives, the
difference between what was shown and what the frames now say is carried as a
correction that fades out (``correct_tau_s``), so the face never jumps. The
play clock follows changes of base and delay at most ``slew`` fast or slow.

When frames stop arriving the last expression is held (state ``holding``, for
an indicator), then eased to neutral (``easing``, then ``neutral``). When they
resume, the face blends from what was shown to the stream in ``resume_s``.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

import numpy as np

from animation_client.playback.jitter import PlayoutDelay
from protocol.layout import EXPRESSION, N_MARKERS, REFERENCE

_EXPR = list(EXPRESSION)


def ease(x: float) -> float:
    """Smooth step from 0 to 1 over x in [0, 1] (cosine ease in and out)."""
    x = min(max(x, 0.0), 1.0)
    return 0.5 - 0.5 * math.cos(math.pi * x)


def neutral_params() -> np.ndarray:
    """All-zero expression, NaN reference rows, shape (14, 2)."""
    p = np.zeros((N_MARKERS, 2))
    p[list(REFERENCE)] = np.nan
    return p


# Internally a frame is 17 rows: the 14 markers, then the head pose as
# (roll degrees, scale - 1), (x, y) shift in face widths and (yaw, pitch)
# degrees, so the pose is interpolated, held and eased to neutral (zero)
# exactly like the expression.
N_POSE_ROWS = 3
_POSE = slice(N_MARKERS, N_MARKERS + N_POSE_ROWS)


def _neutral_state() -> np.ndarray:
    return np.vstack([neutral_params(), np.zeros((N_POSE_ROWS, 2))])


def pose_rows(
    roll_deg: float, scale: float, dx_fw: float, dy_fw: float, yaw_deg: float = 0.0, pitch_deg: float = 0.0
) -> np.ndarray:
    """Head pose as playback carries it, shape (3, 2)."""
    return np.array([[roll_deg, scale - 1.0], [dx_fw, dy_fw], [yaw_deg, pitch_deg]])


def guess_reach(ahead: float, cfg: PlaybackConfig) -> float:
    """How far (seconds of the last velocity) the guess ``ahead`` s past the newest frame goes.

    The velocity decays with ``extrapolate_tau_s``, so the guess moves less every
    tick and never more than ``tau`` seconds' worth; after ``extrapolate_s`` it
    is withdrawn to the newest frame over as long again (a gap that long is a
    loss or a stall, not jitter, and is held, not guessed).
    """
    tau, span = cfg.extrapolate_tau_s, cfg.extrapolate_s
    reach = tau * (1.0 - math.exp(-min(ahead, span) / tau))
    if ahead > span:
        reach *= 1.0 - ease((ahead - span) / span)
    return reach


@dataclass(frozen=True)
class PlaybackConfig:
    delay_s: float | None = None  # None: adaptive jitter buffer; seconds: a fixed one
    stall_s: float = 0.25  # no frame for this long: the stream is held
    hold_s: float = 1.5  # then the last expression is held this long
    ease_s: float = 1.0  # then it eases to neutral over this
    resume_s: float = 0.15  # blend back into the stream when frames return
    resync_s: float = 2.0  # a capture-time jump larger than this restarts the buffer
    ahead_s: float = 0.25  # a frame captured this much "earlier" than its arrival allows is held
    slew: float = 0.1  # the play clock runs at most 10% fast or slow to follow
    window_s: float = 2.0  # transits of this long decide the adaptive delay
    quantile: float = 0.7  # share of frames the adaptive delay waits for (the rest are guessed)
    max_delay_s: float = 0.25  # upper bound of the adaptive delay
    extrapolate_s: float = 0.1  # longest guess past the newest frame
    extrapolate_tau_s: float = 0.06  # the guessed velocity decays with this time constant
    correct_tau_s: float = 0.08  # a guess's error fades out with this time constant
    max_frames: int = 64


@dataclass
class PlaybackSample:
    """What to show at one display tick."""

    params: np.ndarray  # (14, 2), NaN reference rows
    state: str  # waiting | playing | holding | easing | neutral
    index: int | None  # newest frame index used
    capture_us: float | None  # capture time being shown (interpolated), microseconds
    buffered: int  # frames in the buffer ahead of the play point
    neutral_weight: float = 0.0  # 0 = the stream's expression, 1 = fully eased to neutral
    pose: np.ndarray | None = None  # (3, 2): (roll, scale - 1), (x, y) face widths, (yaw, pitch)
    extrapolated: bool = False  # shown past the newest frame (a guess)


@dataclass
class _Frame:
    t: float  # capture time, seconds
    index: int
    params: np.ndarray  # (16, 2), expression and pose rows filled, reference NaN


class Playback:
    """See the module docstring. ``push`` frames as they arrive, ``sample`` at display rate."""

    def __init__(self, config: PlaybackConfig = PlaybackConfig()):
        self.config = config
        self.estimator = PlayoutDelay(
            config.window_s, config.quantile, max_delay_s=config.max_delay_s, fixed_s=config.delay_s
        )
        self._frames: list[_Frame] = []
        self._times: list[float] = []
        self._play_offset: float | None = None  # slews towards base + delay: no jumps
        self._last_sample: float | None = None
        self._last_arrival: float | None = None
        self._known = _neutral_state()  # last known value per marker and pose
        self._shown = _neutral_state()
        self._corr = np.zeros_like(self._known)  # fading correction of a guess
        self._guess: tuple[float, np.ndarray] | None = None  # (target, raw) of a guessed tick
        self._resume: tuple[float, np.ndarray] | None = None
        self._stalled = False
        self.pushed = 0
        self.resyncs = 0
        self.extrapolated = 0  # display ticks shown past the newest frame
        self.late = 0  # frames that arrived after their capture time was shown
        self.ahead = 0  # frames held for a capture time ahead of their arrival (_plausible)
        self._ahead: tuple[float, int, int] | None = None  # (transit, index, frames seen) held

    # -- input ---------------------------------------------------------------
    def push(self, index: int, t_us: int, params, now: float, pose=None) -> None:
        """Add a frame that arrived at local time ``now``.

        Parameters
        ----------
        index : int
            Extended sequence number (frames arrive in increasing order; the
            receiver already dropped stale, duplicate and reordered ones).
        t_us : int
            Capture time, microseconds.
        params : array_like, shape (14, 2)
            Decoded parameters; NaN rows are missing markers, which keep their
            last known value.
        pose : array_like, shape (3, 2), optional
            Head pose from :func:`pose_rows`; None keeps the last one.
        """
        cfg = self.config
        t = t_us / 1e6
        p = np.vstack(
            [np.asarray(params, dtype=float), self._known[_POSE] if pose is None else np.asarray(pose, float)]
        )
        missing = np.isnan(p[_EXPR]).any(axis=1)
        ex = p[_EXPR]
        ex[missing] = self._known[_EXPR][missing]
        p[_EXPR] = ex
        p[list(REFERENCE)] = np.nan
        transit = now - t
        if not self._plausible(index, t, transit):
            return
        self._known = p
        if self._frames:
            last = self._frames[-1].t
            if t <= last - 1e-9 and t > last - cfg.resync_s:
                return  # an older capture time within the session: cannot play backwards
            if t <= last - cfg.resync_s or t > last + cfg.resync_s:
                self._restart()
                self.resyncs += 1
        if self._stalled:
            self._resume = (now, self._shown.copy())
            self._stalled = False
            # The held frames are history now: start from this frame.
            self._frames.clear()
            self._times.clear()
            self._play_offset = None
            self._corr[:] = 0.0
            self._guess = None
        self.estimator.update(transit, now)
        if self._play_offset is None:
            self._play_offset = self._target_offset()
        self._frames.append(_Frame(t, index, p))
        self._times.append(t)
        if len(self._frames) > cfg.max_frames:
            del self._frames[0], self._times[0]
        if self._guess is not None:
            # The last tick showed a guess past the frames then known. Carry the difference
            # to what the frames say now as a correction that fades: continuous, no jump.
            target, raw = self._guess
            if t <= target:
                self.late += 1
            now_raw = self._raw(target)[0]
            self._corr += np.nan_to_num(raw - now_raw)
            self._guess = None
        self._last_arrival = now
        self.pushed += 1

    def _plausible(self, index: int, t: float, transit: float) -> bool:
        """False for a frame whose capture time its arrival cannot explain.

        A frame cannot arrive before it was captured plus the least transit seen
        (the base): one whose transit is ``ahead_s`` below the base claims a capture
        time in the future, and playing it would make the genuine frames after it
        look old. One ``resync_s`` older than the newest frame would restart the
        buffer. Either is held (counted ``ahead``) until two more follow it closely
        (indices within 4, the same transit): a real change (the sender's clock
        stepped, a file played from elsewhere) then restarts the buffer; a forged
        frame, between genuine ones, never confirms.
        """
        cfg = self.config
        base = self.estimator.base
        early = base is not None and transit < base - cfg.ahead_s
        old = bool(self._frames) and t <= self._frames[-1].t - cfg.resync_s
        if not (early or old):
            self._ahead = None
            return True
        held = self._ahead
        if held is not None and 0 < index - held[1] <= 4 and abs(transit - held[0]) <= 0.05:
            if held[2] >= 2:
                self._ahead = None
                self._restart()
                self.resyncs += 1
                return True
            self._ahead = (transit, index, held[2] + 1)
        else:
            self._ahead = (transit, index, 1)
        self.ahead += 1
        return False

    def _target_offset(self) -> float:
        """Base transit plus the playout delay (called after an arrival: the base is known)."""
        e = self.estimator
        base = e.base
        assert base is not None, "the playout offset is asked for only after an arrival"
        return base + e.delay

    def _restart(self) -> None:
        self._frames.clear()
        self._times.clear()
        self._play_offset = None
        self.estimator.reset()
        self._corr[:] = 0.0
        self._guess = None

    # -- output --------------------------------------------------------------
    def _raw(self, target: float):
        """Parameters (16, 2) at capture time ``target`` from the buffered frames alone:
        ``(params, index, shown_t, k, guessed)``, ``k`` the frames at or before ``target``."""
        cfg = self.config
        times = self._times
        k = bisect_right(times, target)
        if k == 0:
            f = self._frames[0]
            return f.params, f.index, f.t, k, False
        if k < len(times):
            a, b = self._frames[k - 1], self._frames[k]
            w = (target - a.t) / (b.t - a.t)
            return a.params + w * (b.params - a.params), a.index, target, k, False
        f = self._frames[-1]
        ahead = target - f.t
        if len(times) < 2 or ahead <= 0.0 or cfg.extrapolate_s <= 0.0:
            return f.params, f.index, f.t, k, False
        e = self._frames[-2]
        dt = f.t - e.t
        if dt <= 0.0 or dt > cfg.stall_s:
            return f.params, f.index, f.t, k, False  # no velocity across a gap
        # never further than the last frame's own change: a glitch must not be amplified
        reach = min(guess_reach(ahead, cfg), dt)
        if reach <= 0.0:
            return f.params, f.index, f.t, k, False
        guess = f.params + (f.params - e.params) * (reach / dt)
        np.clip(guess[:N_MARKERS], -1.0, 1.0, out=guess[:N_MARKERS])  # the wire's range
        return guess, f.index, f.t, k, True

    def sample(self, now: float) -> PlaybackSample:
        cfg = self.config
        # (a frame is buffered only once its arrival and the play offset are known)
        if not self._frames or self._play_offset is None or self._last_arrival is None:
            self._shown = _neutral_state()
            return PlaybackSample(neutral_params(), "waiting", None, None, 0, pose=np.zeros((N_POSE_ROWS, 2)))
        if self._last_sample is not None and now > self._last_sample:
            elapsed = now - self._last_sample
            step = cfg.slew * elapsed
            want = self._target_offset()
            self._play_offset += min(max(want - self._play_offset, -step), step)
            if cfg.correct_tau_s > 0:
                self._corr *= math.exp(-elapsed / cfg.correct_tau_s)
            else:
                self._corr[:] = 0.0
        self._last_sample = now
        target = now - self._play_offset
        raw, index, shown_t, k, guessed = self._raw(target)
        ahead = len(self._times) - k
        # Frames before the pair in use are no longer needed (two kept for the velocity).
        drop = min(k - 1, len(self._times) - 2)
        if drop > 0:
            del self._frames[:drop], self._times[:drop]
        self._guess = (target, raw) if guessed else None
        if guessed:
            self.extrapolated += 1
        params = raw + self._corr
        state, nw = "playing", 0.0
        quiet = now - self._last_arrival
        if quiet > cfg.stall_s:
            self._stalled = True
            over = quiet - cfg.stall_s - cfg.hold_s
            if over <= 0:
                state = "holding"
            else:
                nw = ease(over / cfg.ease_s)
                state = "easing" if nw < 1.0 else "neutral"
                params = params * (1.0 - nw)
        if self._resume is not None:
            t0, start = self._resume
            r = (now - t0) / cfg.resume_s
            if r >= 1:
                self._resume = None
            else:
                params = start + ease(r) * (params - start)
        self._shown = np.array(params, dtype=float)
        return PlaybackSample(
            self._shown[:N_MARKERS].copy(),
            state,
            index,
            shown_t * 1e6,
            ahead,
            nw,
            pose=self._shown[_POSE].copy(),
            extrapolated=guessed,
        )

    def due(self, t_us: int) -> float | None:
        """Local time at which the play clock reaches capture time ``t_us`` (seconds; None
        before the first frame): the display time from which a frame captured then is shown."""
        if self._play_offset is None:
            return None
        return t_us / 1e6 + self._play_offset

    @property
    def offset(self) -> float | None:
        """Local time minus capture time of the least delayed recent frame, seconds."""
        return self.estimator.base

    @property
    def delay(self) -> float:
        """The playout delay in force (adaptive or fixed), seconds."""
        return self.estimator.delay

    @property
    def jitter(self) -> float:
        """RFC 3550 interarrival jitter of the stream, seconds."""
        return self.estimator.jitter.value
