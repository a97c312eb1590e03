"""What was measured this frame, and what each output does with the rest.

Every output sends only what facecast measured. A value is *not measured*
this frame when:

- its marker was predicted, not seen (``FramePacket.predicted``): the shapes
  computed from it are unknown (unless ``[options] send_predicted = true``);
- an eye was not measured (``FramePacket.eyes`` None, or that eye None), or
  its iris was not seen (gaze None, e.g. a shut eye): that eye's shapes,
  resp. its gaze, are unknown;
- the tracker flags the head pose as unsure (``FramePacket.pose_unsure``), or
  there is none: the head is held still at the last sure pose.

Formats that let a value be left out (VMC, iFacialMocap, VTube Studio's eyes)
leave it out: the receiver keeps its own behaviour (an app's auto-blink, its
last value). A format that carries every value in every frame (Live Link Face:
61 floats) holds the last measured value for :data:`HOLD_S` and then fades it
linearly to its rest value over :data:`FADE_S` (:class:`HoldFade`). The head
is never faded: it is held still, and eased back onto the measured pose over
:data:`EASE_S` once the tracker is sure again (:class:`HeadHold`).
docs/interop.md has the table of what each output sends.

Pure: values and times (seconds) in, values out; no clock is read here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.frame import Eyes, HeadPose

HOLD_S = 0.25  # a value not measured keeps its last measurement this long (a blink is ~0.1-0.3 s)...
FADE_S = 0.5  # ...then fades to its rest value over this long (formats that cannot leave it out)
EASE_S = 0.2  # a held head eases back onto the measured pose over this long


@dataclass(frozen=True)
class OutputFrame:
    """One tracked frame as every output sees it.

    Attributes
    ----------
    params : np.ndarray, shape (14, 2)
        design.md parameters ``(h, v)``; NaN rows are missing markers.
    head_pose : protocol.HeadPose or None
    t : float
        Seconds since the first frame handed to the outputs (monotonic).
    image_size : (width, height) or None
        Of the calibration.
    eyes : protocol.Eyes or None
        The measured eyes; None when the eyes were not measured.
    pose_unsure : bool
        The tracker is not sure of ``head_pose``: hold the head still.
    predicted : tuple of 14 bool, or None
        True where the marker was estimated, not measured (None: none was).
    wall_us : int or None
        Capture time in microseconds since the Unix epoch, when the sender's clock is
        one (the daemon's is); None when unknown.
    """

    params: np.ndarray
    head_pose: HeadPose | None
    t: float
    image_size: tuple[int, int] | None = None
    eyes: Eyes | None = None
    pose_unsure: bool = False
    predicted: tuple[bool, ...] | None = None
    wall_us: int | None = None

    @classmethod
    def from_packet(cls, packet, t: float, image_size=None, wall_us: int | None = None) -> OutputFrame:
        """The frame of a :class:`protocol.FramePacket` (its eyes, flags and predicted markers)."""
        return cls(
            packet.params_array(),
            packet.head_pose,
            t,
            image_size,
            packet.eyes,
            bool(packet.pose_unsure),
            tuple(packet.predicted_flags()) if packet.predicted else None,
            wall_us,
        )


def measured_params(params, predicted=None, send_predicted: bool = False) -> np.ndarray:
    """``params`` with the rows of predicted markers set to NaN (not measured).

    Parameters
    ----------
    params : array_like, shape (14, 2)
        design.md parameters; NaN rows are missing markers.
    predicted : array_like of bool, shape (14,), or None
        True where the tracker estimated the marker instead of seeing it.
    send_predicted : bool
        Keep the predicted rows (the user asked for estimates too).
    """
    p = np.asarray(params, dtype=float)
    if predicted is None or send_predicted:
        return p
    mask = np.asarray(predicted, dtype=bool)
    if not mask.any():
        return p
    p = p.copy()
    p[mask] = np.nan
    return p


def _lerp_pose(a: HeadPose, b: HeadPose, k: float) -> HeadPose:
    return HeadPose(
        a.yaw + (b.yaw - a.yaw) * k,
        a.pitch + (b.pitch - a.pitch) * k,
        a.roll + (b.roll - a.roll) * k,
        a.x + (b.x - a.x) * k,
        a.y + (b.y - a.y) * k,
        a.scale + (b.scale - a.scale) * k,
    )


class HeadHold:
    """The head pose an output sends: the measured one, or the last sure one held still.

    :meth:`update` returns ``(pose, held)``: ``held`` is True when ``pose`` is the
    held pose (the frame's pose is unsure or missing; ``pose`` None before any
    sure pose); an output that may leave the head out then leaves it out, the
    others send the held pose. When the tracker is sure again the pose sent eases
    from the held one onto the measured one over ``ease`` seconds, so the head
    does not jump.
    """

    def __init__(self, ease: float = EASE_S):
        self.ease = ease
        self.last: HeadPose | None = None  # the last pose sent (or that would have been)
        self._from: HeadPose | None = None  # where an ease started
        self._t_back = -math.inf
        self._holding = False

    def update(self, pose: HeadPose | None, unsure: bool, t: float) -> tuple[HeadPose | None, bool]:
        if pose is None or unsure:
            self._holding = True
            return self.last, True
        if self._holding:
            self._holding = False
            self._from, self._t_back = self.last, t
        k = (t - self._t_back) / self.ease if self.ease > 0 else 1.0
        if self._from is not None and 0.0 <= k < 1.0:
            pose = _lerp_pose(self._from, pose, k)
        else:
            self._from = None
        self.last = pose
        return pose, False


class HoldFade:
    """Per-channel values for a format that must send every channel in every frame.

    :meth:`update` takes ``{channel: value}`` with NaN for a channel not measured
    this frame and returns every channel of ``rest`` with a finite value: the
    measured value; for one not measured, its last measurement for ``hold``
    seconds, then a linear fade to its rest value over ``fade`` seconds, then
    the rest value (also before it was ever measured).
    """

    def __init__(self, rest: dict[str, float], hold: float = HOLD_S, fade: float = FADE_S):
        self.rest = dict(rest)
        self.hold, self.fade = hold, fade
        self._last: dict[str, tuple[float, float]] = {}  # channel -> (value, time measured)

    def value(self, name: str, x: float, t: float) -> float:
        if x == x:
            self._last[name] = (x, t)
            return x
        rest = self.rest[name]
        got = self._last.get(name)
        if got is None:
            return rest
        v, tm = got
        dt = t - tm - self.hold
        if dt <= 0:
            return v
        if self.fade <= 0 or dt >= self.fade:
            del self._last[name]
            return rest
        return v + (rest - v) * (dt / self.fade)

    def update(self, values: dict[str, float], t: float) -> dict[str, float]:
        out = {}
        last = self._last
        for n in self.rest:
            x = values.get(n, math.nan)
            if x == x:  # measured: the common case, kept short
                last[n] = (x, t)
                out[n] = x
            else:
                out[n] = self.value(n, x, t)
        return out
