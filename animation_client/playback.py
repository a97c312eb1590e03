"""Jitter buffer, interpolation, hold and ease to neutral: stream frames in, display-rate parameters out.

Pure: the caller passes the local time (seconds, any monotonic origin) into
every call, so tests drive it with exact clocks.

Frames are placed on the local clock by an offset ``local - capture`` equal to
the smallest transit seen (the least delayed frame), adapting slowly upwards
in case the path got slower. A display tick at local time ``now`` shows the
stream as it was at capture time ``now - offset - delay``: with ``delay`` about
one frame interval, the next frame has normally arrived before it is needed,
and the parameters are interpolated linearly between the frames on either
side, so a 30 Hz stream moves smoothly at 60 Hz.

When frames stop arriving the last expression is held (state ``holding``, for
an indicator), then eased to neutral (``easing``, then ``neutral``). When they
resume, the face blends from what was shown to the stream in ``resume_s``.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field

import numpy as np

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


def pose_rows(roll_deg: float, scale: float, dx_fw: float, dy_fw: float,
              yaw_deg: float = 0.0, pitch_deg: float = 0.0) -> np.ndarray:
    """Head pose as playback carries it, shape (3, 2)."""
    return np.array([[roll_deg, scale - 1.0], [dx_fw, dy_fw], [yaw_deg, pitch_deg]])


@dataclass(frozen=True)
class PlaybackConfig:
    delay_s: float = 1 / 30        # jitter buffer: about one frame at 30 Hz
    stall_s: float = 0.25          # no frame for this long: the stream is held
    hold_s: float = 1.5            # then the last expression is held this long
    ease_s: float = 1.0            # then it eases to neutral over this
    resume_s: float = 0.15         # blend back into the stream when frames return
    resync_s: float = 2.0          # a capture-time jump larger than this restarts the buffer
    adapt: float = 0.02            # how fast the clock offset estimate follows slower transit
    slew: float = 0.1              # the play clock runs at most 10% fast or slow to follow it
    max_frames: int = 64


@dataclass
class PlaybackSample:
    """What to show at one display tick."""

    params: np.ndarray          # (14, 2), NaN reference rows
    state: str                  # waiting | playing | holding | easing | neutral
    index: int | None           # newest frame index used
    capture_us: float | None    # capture time being shown (interpolated), microseconds
    buffered: int               # frames in the buffer ahead of the play point
    neutral_weight: float = 0.0 # 0 = the stream's expression, 1 = fully eased to neutral
    pose: np.ndarray | None = None  # (3, 2): (roll, scale - 1), (x, y) face widths, (yaw, pitch)


@dataclass
class _Frame:
    t: float                   # capture time, seconds
    index: int
    params: np.ndarray         # (14, 2), expression rows filled, reference NaN


class Playback:
    """See the module docstring. ``push`` frames as they arrive, ``sample`` at display rate."""

    def __init__(self, config: PlaybackConfig = PlaybackConfig()):
        self.config = config
        self._frames: list[_Frame] = []
        self._times: list[float] = []
        self._offset: float | None = None
        self._play_offset: float | None = None     # slews towards _offset: no jumps
        self._last_sample: float | None = None
        self._last_arrival: float | None = None
        self._known = _neutral_state()            # last known value per marker and pose
        self._shown = _neutral_state()
        self._resume: tuple[float, np.ndarray] | None = None
        self._stalled = False
        self.pushed = 0
        self.resyncs = 0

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
        p = np.vstack([np.asarray(params, dtype=float),
                       self._known[_POSE] if pose is None else np.asarray(pose, float)])
        missing = np.isnan(p[_EXPR]).any(axis=1)
        ex = p[_EXPR]
        ex[missing] = self._known[_EXPR][missing]
        p[_EXPR] = ex
        p[list(REFERENCE)] = np.nan
        self._known = p
        if self._frames:
            last = self._frames[-1].t
            if t <= last - 1e-9 and t > last - cfg.resync_s:
                return  # an older capture time within the session: cannot play backwards
            if t <= last - cfg.resync_s or t > last + cfg.resync_s:
                self._restart()
                self.resyncs += 1
        transit = now - t
        if self._offset is None or transit < self._offset:
            self._offset = transit
        else:
            self._offset += (transit - self._offset) * cfg.adapt
        if self._stalled:
            self._resume = (now, self._shown.copy())
            self._stalled = False
            # The held frames are history now: start from this frame.
            self._frames.clear()
            self._times.clear()
            self._offset = self._play_offset = transit
        if self._play_offset is None:
            self._play_offset = self._offset
        self._frames.append(_Frame(t, index, p))
        self._times.append(t)
        if len(self._frames) > cfg.max_frames:
            del self._frames[0], self._times[0]
        self._last_arrival = now
        self.pushed += 1

    def _restart(self) -> None:
        self._frames.clear()
        self._times.clear()
        self._offset = self._play_offset = None

    # -- output --------------------------------------------------------------
    def sample(self, now: float) -> PlaybackSample:
        cfg = self.config
        if not self._frames:
            self._shown = _neutral_state()
            return PlaybackSample(neutral_params(), "waiting", None, None, 0,
                                  pose=np.zeros((N_POSE_ROWS, 2)))
        if self._last_sample is not None and now > self._last_sample:
            step = cfg.slew * (now - self._last_sample)
            self._play_offset += min(max(self._offset - self._play_offset, -step), step)
        self._last_sample = now
        target = now - self._play_offset - cfg.delay_s
        times = self._times
        k = bisect_right(times, target)
        ahead = len(times) - k
        if k == 0:
            f = self._frames[0]
            params, shown_t, index = f.params, f.t, f.index
        elif k == len(times):
            f = self._frames[-1]
            params, shown_t, index = f.params, f.t, f.index
        else:
            a, b = self._frames[k - 1], self._frames[k]
            w = (target - a.t) / (b.t - a.t)
            params = a.params + w * (b.params - a.params)
            shown_t, index = target, a.index
            # Frames before a are no longer needed.
            if k > 1:
                del self._frames[:k - 1], self._times[:k - 1]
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
        return PlaybackSample(self._shown[:N_MARKERS].copy(), state, index, shown_t * 1e6, ahead, nw,
                              pose=self._shown[_POSE].copy())

    @property
    def offset(self) -> float | None:
        """Local time minus capture time of the least delayed frame, seconds."""
        return self._offset
