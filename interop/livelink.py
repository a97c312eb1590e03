"""Unreal Engine and MetaHumans over Live Link Face: facecast speaks the iPhone app's UDP stream.

Epic's Live Link Face app sends one UDP datagram per ARKit frame to Unreal's
Live Link plugin (port 11111 by default), which makes a Live Link subject of
it: the 52 ARKit curves, the head rotation and the eye rotations. facecast
sends the same packets from the webcam and the beads, so a MetaHuman's face
(or any Live Link Face set-up) moves with no phone.

Wire layout (big-endian, "network byte order", packet version 6)::

    offset     size  field
    0          1     uint8 packet version: 6
    1          4     int32 device id length N, in bytes
    5          N     device id, UTF-8 (the phone sends its 36-character UUID)
    5+N        4     int32 subject name length M
    9+N        M     subject name, UTF-8: the Live Link subject Unreal lists
    9+N+M      4     int32 frame number      \\  FQualifiedFrameTime: the capture time as
    13+N+M     4     float32 sub-frame 0..1   |  a frame number and its fraction at the
    17+N+M     4     int32 rate numerator     |  rate numerator / denominator frames per
    21+N+M     4     int32 rate denominator  /   second (facecast: time of day)
    25+N+M     1     uint8 curve count: 61
    26+N+M     244   61 float32 curves: the 52 ARKit blendshapes (0..1) in Unreal's
                     EARFaceBlendShape order (:data:`CURVES`), then HeadYaw, HeadPitch,
                     HeadRoll, LeftEyeYaw, LeftEyePitch, LeftEyeRoll, RightEyeYaw,
                     RightEyePitch, RightEyeRoll in radians

so a datagram is 270 + N + M bytes: 314 with a UUID and the subject "facecast".
docs/interop.md cites where the layout is documented.

Rotations, in the ARKit face frame (right-handed: x the face's own left, y up,
z out of the face): yaw > 0 turns to the performer's left, pitch > 0 nods
the chin down (an eye: looks down), roll > 0 tilts the head to the
performer's right shoulder. Left and Right are the performer's own.

The curves come from the one mapping table (:mod:`interop.blendshapes`, as VMC
and iFacialMocap); the format carries every curve in every frame, so a value
not measured this frame (an eye not measured, a predicted marker's shapes) is
held and then faded to rest (:class:`interop.measured.HoldFade`), and an
unsure head pose is held still (:class:`interop.measured.HeadHold`). Shapes
nothing observes (cheekPuff, tongueOut, ...) are 0, their rest.

Pure: :class:`LiveLinkEncoder` turns frames into datagrams; the paced UDP
thread is :class:`interop.outputs.UdpOutput`.
"""

from __future__ import annotations

import math
import socket
import struct
import time
import uuid
from fractions import Fraction

from .blendshapes import (
    ARKIT_NAMES,
    DEFAULT_MAPPING,
    Mapping,
    performer_angles,
    performer_eyes,
    weights,
)
from .measured import HeadHold, HoldFade, OutputFrame, measured_params

DEFAULT_PORT = 11111
PACKET_VERSION = 6
DEFAULT_SUBJECT = "facecast"
DEFAULT_FPS = 60  # Live Link Face's own rate
MAX_NAME_BYTES = 64

# Unreal's EARFaceBlendShape order (the order the app and Unreal's receiver use), by the
# ARKit names of interop.blendshapes; then the head and eye rotations.
ARKIT_ORDER = (
    "eyeBlinkLeft",
    "eyeLookDownLeft",
    "eyeLookInLeft",
    "eyeLookOutLeft",
    "eyeLookUpLeft",
    "eyeSquintLeft",
    "eyeWideLeft",
    "eyeBlinkRight",
    "eyeLookDownRight",
    "eyeLookInRight",
    "eyeLookOutRight",
    "eyeLookUpRight",
    "eyeSquintRight",
    "eyeWideRight",
    "jawForward",
    "jawLeft",
    "jawRight",
    "jawOpen",
    "mouthClose",
    "mouthFunnel",
    "mouthPucker",
    "mouthLeft",
    "mouthRight",
    "mouthSmileLeft",
    "mouthSmileRight",
    "mouthFrownLeft",
    "mouthFrownRight",
    "mouthDimpleLeft",
    "mouthDimpleRight",
    "mouthStretchLeft",
    "mouthStretchRight",
    "mouthRollLower",
    "mouthRollUpper",
    "mouthShrugLower",
    "mouthShrugUpper",
    "mouthPressLeft",
    "mouthPressRight",
    "mouthLowerDownLeft",
    "mouthLowerDownRight",
    "mouthUpperUpLeft",
    "mouthUpperUpRight",
    "browDownLeft",
    "browDownRight",
    "browInnerUp",
    "browOuterUpLeft",
    "browOuterUpRight",
    "cheekPuff",
    "cheekSquintLeft",
    "cheekSquintRight",
    "noseSneerLeft",
    "noseSneerRight",
    "tongueOut",
)
ROTATIONS = (
    "HeadYaw",
    "HeadPitch",
    "HeadRoll",
    "LeftEyeYaw",
    "LeftEyePitch",
    "LeftEyeRoll",
    "RightEyeYaw",
    "RightEyePitch",
    "RightEyeRoll",
)
CURVES = ARKIT_ORDER + ROTATIONS
assert sorted(ARKIT_ORDER) == sorted(ARKIT_NAMES) and len(CURVES) == 61

_LENGTH = struct.Struct(">i")
_FRAME_TIME = struct.Struct(">ifii")
_CURVE_VALUES = struct.Struct(">B61f")
_SUBFRAME_MAX = 0.99999994  # the largest float32 below 1
_ANGLE_LIMIT = 2 * math.pi
_PLAUSIBLE_WALL_US = 10**15  # 2001-09-09: smaller capture times are not Unix-epoch times


def check_subject(name: str) -> str:
    """``name`` if it can be a Live Link subject name, else ValueError saying what to give."""
    if (
        not isinstance(name, str)
        or not name.strip()
        or not name.isprintable()
        or len(name.encode("utf-8")) > MAX_NAME_BYTES
    ):
        raise ValueError(
            f"Live Link subject {str(name)[:80]!r}: give 1 to {MAX_NAME_BYTES} printable characters "
            "(the subject name Unreal's Live Link panel and the MetaHuman's face use)"
        )
    return name


def frame_rate(fps: float) -> Fraction:
    """The packet's rate numerator / denominator for ``fps`` (29.97 and 59.94 as n*1000/1001)."""
    if not isinstance(fps, (int, float)) or isinstance(fps, bool) or not 1 <= fps <= 240:
        raise ValueError(f"Live Link frame rate {fps!r}: give frames per second, 1 to 240 (default 60)")
    for n in (24, 30, 48, 60, 120):
        if abs(fps - n * 1000 / 1001) < 0.005:
            return Fraction(n * 1000, 1001)
    return Fraction(fps).limit_denominator(1001)


def default_device_id(subject: str, host: str | None = None) -> str:
    """A 36-character UUID string, the same on every run of this PC and subject (as a phone's is)."""
    host = socket.gethostname() if host is None else host
    return str(uuid.uuid5(uuid.NAMESPACE_URL, f"facecast:{host}:{subject}")).upper()


def _string(text: str) -> bytes:
    b = text.encode("utf-8")
    return _LENGTH.pack(len(b)) + b


class LiveLinkEncoder:
    """Frames (:class:`interop.measured.OutputFrame`) -> Live Link Face datagrams for one subject.

    Parameters
    ----------
    mapping : Mapping
        The one mapping (TOML ``--map``): shape tuning, ``[head]`` and ``[eyes]`` gains,
        ``[livelink]`` head gains, mirror.
    subject : str
        The Live Link subject name.
    device_id : str, optional
        Default: :func:`default_device_id` (36 characters, as the phone's).
    fps : float
        The frame time's rate (default 60, Live Link Face's own): frames are sent as they
        are tracked, each carrying its capture time at this rate.
    clock : callable
        Wall-clock seconds, read once when a frame has no Unix-epoch capture time, to
        anchor the time of day.
    """

    protocol = "Live Link"

    def __init__(
        self,
        mapping: Mapping = DEFAULT_MAPPING,
        subject: str = DEFAULT_SUBJECT,
        *,
        device_id: str | None = None,
        fps: float = DEFAULT_FPS,
        clock=time.time,
    ):
        self.mapping = mapping
        self.subject = check_subject(subject)
        self.device_id = device_id if device_id is not None else default_device_id(subject)
        self.rate = frame_rate(fps)
        self.clock = clock
        self.head = HeadHold()
        self.values = HoldFade(dict.fromkeys(CURVES, 0.0))
        self._head_bytes = bytes((PACKET_VERSION,)) + _string(self.device_id) + _string(self.subject)
        self._anchor: float | None = None
        tuning = mapping.tuning
        # Curves sent from the mapping: the enabled shapes of the table; the others stay at rest.
        self._shapes = tuple(n for n in ARKIT_ORDER if n in tuning and tuning[n].enabled)

    def curves(self, frame: OutputFrame) -> dict[str, float]:
        """The 61 curve values of a frame, by name: measured, held, faded or at rest."""
        m = self.mapping
        params = measured_params(frame.params, frame.predicted, m.send_predicted)
        w = weights(params, m, frame.eyes)
        vals = {n: w[n] for n in self._shapes}  # NaN: not measured this frame
        pose, _ = self.head.update(frame.head_pose if m.head else None, frame.pose_unsure, frame.t)
        if pose is not None:
            left, down, tilt = performer_angles(pose, m.mirror)
            (gy, gp, gr), (ly, lp, lr) = m.head_gain, m.livelink_gain
            vals["HeadYaw"] = math.radians(ly * gy * left)
            vals["HeadPitch"] = math.radians(lp * gp * down)
            vals["HeadRoll"] = math.radians(-lr * gr * tilt)  # ARKit: roll > 0 to the right shoulder
        gs, gv = m.eye_gain
        for side, e in zip(("Left", "Right"), performer_eyes(frame.eyes, m.mirror)):
            if e is not None and e.gaze is not None:
                vals[side + "EyeYaw"] = math.radians(gs * e.gaze[0])
                vals[side + "EyePitch"] = math.radians(gv * e.gaze[1])
                vals[side + "EyeRoll"] = 0.0
            else:
                vals[side + "EyeYaw"] = vals[side + "EyePitch"] = vals[side + "EyeRoll"] = math.nan
        return self.values.update(vals, frame.t)

    def frame_time(self, frame: OutputFrame) -> tuple[int, float]:
        """(frame number, sub-frame) of the capture's local time of day at the packet's rate."""
        if frame.wall_us is not None and frame.wall_us >= _PLAUSIBLE_WALL_US:
            wall = frame.wall_us / 1e6
        else:
            if self._anchor is None:
                self._anchor = self.clock() - frame.t
            wall = self._anchor + frame.t
        day = (wall + time.localtime(wall).tm_gmtoff) % 86400.0
        f = day * self.rate.numerator / self.rate.denominator
        n = math.floor(f)
        return int(n), min(f - n, _SUBFRAME_MAX)

    def encode(self, frame: OutputFrame) -> bytes:
        """The datagram for a frame (every frame has one: values not measured are held or at rest)."""
        c = self.curves(frame)
        # The weights are in [0, 1] already (tuned, or held and faded between such values);
        # only the angles can be anything a gain makes of them.
        vals = [c[n] for n in ARKIT_ORDER]
        vals += [min(max(c[n], -_ANGLE_LIMIT), _ANGLE_LIMIT) for n in ROTATIONS]
        number, sub = self.frame_time(frame)
        r = self.rate
        return (
            self._head_bytes
            + _FRAME_TIME.pack(number, sub, r.numerator, r.denominator)
            + _CURVE_VALUES.pack(len(CURVES), *vals)
        )
