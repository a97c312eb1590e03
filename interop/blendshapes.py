"""facecast parameters -> named expression weights (ARKit "perfect sync" and VRM 0 presets).

Pure functions: a (14, 2) parameter array (design.md: ``(h, v)`` per marker,
h positive to image right, v positive downwards, NaN rows missing), the
measured eyes (:class:`protocol.Eyes`, or None) and an optional
:class:`protocol.HeadPose` in, a ``{name: weight}`` dict and head and eye
rotations out. docs/interop.md has the table of every formula; this module is
that table in code (:data:`ARKIT_SHAPES`, :data:`VRM_SHAPES`), the one table
every output (VMC, iFacialMocap, VTube Studio, Live Link) reads.

A shape whose inputs were not measured this frame (a missing marker, an eye
not measured) is NaN: outputs leave it out or hold it (interop.measured).

Every shape is computed in two steps:

1. a *raw* value from the parameters (in parameter units for ARKit shapes,
   already in [0, 1] for the VRM presets, which are built from ARKit weights);
2. ``weight = clamp((raw - deadzone) / (full - deadzone), 0, 1)``: ``full`` is
   the raw value at which the shape is fully on, ``deadzone`` the raw value
   below which it stays off. Both are tunable per shape in a TOML file
   (:func:`load_mapping`).

Sides: ARKit and VRM ``Left``/``Right`` are the performer's own sides. With an
unmirrored camera (what a webcam delivers to OpenCV) the performer's right is
on the image left, so m10 is the right mouth corner and m2..m4 the right brow.
Set ``mirror = true`` for a camera that mirrors its image.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from facecast_common.errors import ConfigError
from facecast_common.files import UserFile
from facecast_common.tables import check_table, check_value, require_table, shown
from interop.vts_table import vts_table_from_dict
from protocol.frame import Eyes, EyeState, HeadPose

# How much the mouth corners drop per unit of bottom-lip drop when the jaw opens
# (the synthetic performer's basis and real faces agree on about a quarter):
# removing it keeps smile and frown at zero while talking.
JAW_CORNER_DROP = 0.25

# Degrees of gaze at which an eyeLook shape is fully on. The receivers are tuned for the
# iPhone's ARKit shapes, and the iPhone's own stream gives about 40 degrees sideways and 35
# up or down per full weight (iFacialMocap's published sample frame: eyeLookIn_R 6 % at
# 2.4 degrees, eyeLookDown 17 % at 6.0 degrees; a Live Link Face take: eyeLookDown 0.28 at
# 0.17 rad).
GAZE_FULL_SIDEWAYS = 40.0
GAZE_FULL_VERTICAL = 35.0


# The 52 ARKit face blendshape locations (ARFaceAnchor.BlendShapeLocation) by their
# conventional camelCase names, the names VMC and iFacialMocap senders use.
ARKIT_NAMES = (
    "browDownLeft",
    "browDownRight",
    "browInnerUp",
    "browOuterUpLeft",
    "browOuterUpRight",
    "cheekPuff",
    "cheekSquintLeft",
    "cheekSquintRight",
    "eyeBlinkLeft",
    "eyeBlinkRight",
    "eyeLookDownLeft",
    "eyeLookDownRight",
    "eyeLookInLeft",
    "eyeLookInRight",
    "eyeLookOutLeft",
    "eyeLookOutRight",
    "eyeLookUpLeft",
    "eyeLookUpRight",
    "eyeSquintLeft",
    "eyeSquintRight",
    "eyeWideLeft",
    "eyeWideRight",
    "jawForward",
    "jawLeft",
    "jawOpen",
    "jawRight",
    "mouthClose",
    "mouthDimpleLeft",
    "mouthDimpleRight",
    "mouthFrownLeft",
    "mouthFrownRight",
    "mouthFunnel",
    "mouthLeft",
    "mouthLowerDownLeft",
    "mouthLowerDownRight",
    "mouthPressLeft",
    "mouthPressRight",
    "mouthPucker",
    "mouthRight",
    "mouthRollLower",
    "mouthRollUpper",
    "mouthShrugLower",
    "mouthShrugUpper",
    "mouthSmileLeft",
    "mouthSmileRight",
    "mouthStretchLeft",
    "mouthStretchRight",
    "mouthUpperUpLeft",
    "mouthUpperUpRight",
    "noseSneerLeft",
    "noseSneerRight",
    "tongueOut",
)


@dataclass(frozen=True)
class Side:
    """Marker indices and the outward horizontal sign of one side of the performer's face."""

    corner: int
    brow_outer: int
    brow_middle: int
    brow_inner: int
    outward: float  # +1 when moving outward from the face centre is image +x


def sides(mirror: bool = False) -> tuple[Side, Side]:
    """(left, right) sides of the performer for an unmirrored (default) or mirrored camera."""
    image_left = Side(10, 2, 3, 4, -1.0)  # outward = towards image left
    image_right = Side(11, 7, 6, 5, +1.0)
    return (image_left, image_right) if mirror else (image_right, image_left)


def performer_eyes(eyes: Eyes | None, mirror: bool = False) -> tuple[EyeState | None, EyeState | None]:
    """The performer's (left, right) eye, gaze as (towards the performer's left, down) in degrees.

    The tracker names the eyes as an unmirrored camera shows them (the right eye
    on the image left) and gives gaze yaw towards the image right; a mirrored
    camera swaps both. None for an eye not measured.
    """
    if eyes is None:
        return None, None
    left, right = (eyes.right, eyes.left) if mirror else (eyes.left, eyes.right)
    s = -1.0 if mirror else 1.0  # unmirrored, image right is the performer's left

    def turn(e):
        if e is None or e.gaze is None:
            return e
        return EyeState(e.openness, (s * e.gaze[0], e.gaze[1]))

    return turn(left), turn(right)


_NAN = math.nan


def eye_features(eyes: Eyes | None, mirror: bool = False) -> dict[str, float]:
    """``eye_open_S`` (0 shut .. 1 open), ``gaze_left_S`` and ``gaze_down_S`` (degrees) per
    side S in L, R of the performer; NaN for an eye not measured or an iris not seen."""
    f = {}
    for tag, e in zip(("L", "R"), performer_eyes(eyes, mirror)):
        f["eye_open_" + tag] = _NAN if e is None else float(e.openness)
        g = None if e is None else e.gaze
        f["gaze_left_" + tag] = _NAN if g is None else float(g[0])
        f["gaze_down_" + tag] = _NAN if g is None else float(g[1])
    return f


def features(params, mirror: bool = False, eyes: Eyes | None = None) -> dict[str, float]:
    """Named raw measurements the shape formulas use; NaN where a marker or an eye is missing.

    Parameters
    ----------
    params : array_like, shape (14, 2)
        ``(h, v)`` per marker in layout order.
    eyes : protocol.Eyes or None
        The measured eyes (None: not measured).
    """
    p = np.asarray(params, dtype=float)
    if p.shape != (14, 2):
        raise ValueError(f"params must have shape (14, 2), got {p.shape}")
    left, right = sides(mirror)
    # Python floats: a few dozen scalar operations cost several times more on numpy scalars.
    h, v = p[:, 0].tolist(), p[:, 1].tolist()
    jaw = v[13]
    f = {
        "jaw": jaw,
        "lips_apart": v[13] - v[12],
        "upper_up": -v[12],
        "brow_inner_up": -(v[left.brow_inner] + v[right.brow_inner]) / 2,
        # The performer's left is image +x unless mirrored.
        "shift_left": left.outward * (h[10] + h[11] + h[12] + h[13]) / 4,
    }
    jaw_pos = max(jaw, 0.0) if jaw == jaw else math.nan
    # Corners move outward relative to the lip centre, so a sideways shift of the
    # whole mouth is not read as one corner stretching.
    centre_h = (h[12] + h[13]) / 2
    for tag, s in (("L", left), ("R", right)):
        f["corner_lift_" + tag] = -v[s.corner] + JAW_CORNER_DROP * jaw_pos
        f["corner_out_" + tag] = s.outward * (h[s.corner] - centre_h)
        f["brow_down_" + tag] = (v[s.brow_inner] + v[s.brow_middle]) / 2
        f["brow_outer_up_" + tag] = -v[s.brow_outer]
    f["inward"] = -(f["corner_out_L"] + f["corner_out_R"]) / 2
    f.update(eye_features(eyes, mirror))
    return f


@dataclass(frozen=True)
class ShapeDef:
    """One output shape: its raw formula (as code and as documentation) and default tuning."""

    name: str
    formula: str  # human-readable, mirrored in docs/interop.md
    raw: Callable[[dict], float]
    full: float
    deadzone: float = 0.0
    enabled: bool = True


def _pos(x: float) -> float:
    return max(x, 0.0) if x == x else x


def _side_pair(
    base: str, formula: str, fn: Callable[[dict, str], float], full: float, deadzone: float = 0.02
) -> list[ShapeDef]:
    return [
        ShapeDef(base + "Left", formula.replace("S", "L"), lambda f: fn(f, "L"), full, deadzone),
        ShapeDef(base + "Right", formula.replace("S", "R"), lambda f: fn(f, "R"), full, deadzone),
    ]


def _opposite_pair(pos: str, neg: str, key: str, what: str, full: float, deadzone: float = 2.0):
    # Two shapes on either side of one measurement (an eye looking out or in).
    return [
        ShapeDef(pos, f"{key}: {what}", lambda f: f[key], full, deadzone),
        ShapeDef(neg, f"-{key}", lambda f: -f[key], full, deadzone),
    ]


ARKIT_SHAPES: tuple[ShapeDef, ...] = tuple(
    [
        ShapeDef("jawOpen", "jaw = v13 (bottom lip down)", lambda f: f["jaw"], 0.8, 0.03),
        *_side_pair(
            "mouthSmile",
            "corner_lift_S = -v(corner S) + 0.25 * max(v13, 0)",
            lambda f, s: f["corner_lift_" + s],
            0.4,
        ),
        *_side_pair("mouthFrown", "-corner_lift_S", lambda f, s: -f["corner_lift_" + s], 0.4),
        *_side_pair(
            "mouthStretch",
            "corner_out_S - max(corner_lift_S, 0), corner_out_S = outward h(corner S) - (h12 + h13) / 2",
            lambda f, s: f["corner_out_" + s] - _pos(f["corner_lift_" + s]),
            0.4,
        ),
        ShapeDef(
            "mouthPucker", "inward = -(corner_out_L + corner_out_R) / 2", lambda f: f["inward"], 0.5, 0.12
        ),
        ShapeDef(
            "mouthFunnel",
            "min(inward, lips_apart), lips_apart = v13 - v12",
            lambda f: min(f["inward"], f["lips_apart"]),
            0.3,
            0.12,
        ),
        ShapeDef(
            "mouthLeft",
            "shift_left = mean h of m10..m13 towards the performer's left",
            lambda f: f["shift_left"],
            0.35,
            0.03,
        ),
        ShapeDef("mouthRight", "-shift_left", lambda f: -f["shift_left"], 0.35, 0.03),
        *_side_pair(
            "mouthUpperUp",
            "upper_up = -v12 (one centre marker: both sides equal)",
            lambda f, s: f["upper_up"],
            0.35,
            0.1,
        ),
        *_side_pair(
            "mouthLowerDown",
            "jaw at half the rate of jawOpen (jaw and lip are not separable)",
            lambda f, s: f["jaw"],
            1.6,
            0.05,
        ),
        *_side_pair(
            "mouthPress", "-lips_apart (lips pushed together)", lambda f, s: -f["lips_apart"], 0.3, 0.05
        ),
        *_side_pair(
            "cheekSquint",
            "corner_lift_S (a smile pushes the cheek up)",
            lambda f, s: f["corner_lift_" + s],
            0.6,
            0.05,
        ),
        ShapeDef(
            "browInnerUp",
            "brow_inner_up = -(v(inner L) + v(inner R)) / 2",
            lambda f: f["brow_inner_up"],
            0.6,
            0.02,
        ),
        *_side_pair("browDown", "(v(inner S) + v(middle S)) / 2", lambda f, s: f["brow_down_" + s], 0.4),
        *_side_pair("browOuterUp", "-v(outer S)", lambda f, s: f["brow_outer_up_" + s], 0.6),
        # The eyes, from the tracker's eye measurement (not the beads).
        ShapeDef("eyeBlinkLeft", "1 - openness of the left eye", lambda f: 1 - f["eye_open_L"], 0.8, 0.1),
        ShapeDef("eyeBlinkRight", "1 - openness of the right eye", lambda f: 1 - f["eye_open_R"], 0.8, 0.1),
        *_opposite_pair(
            "eyeLookOutLeft",
            "eyeLookInLeft",
            "gaze_left_L",
            "the left eye turned to the performer's left, degrees",
            GAZE_FULL_SIDEWAYS,
        ),
        *_opposite_pair(
            "eyeLookInRight",
            "eyeLookOutRight",
            "gaze_left_R",
            "the right eye turned to the performer's left, degrees",
            GAZE_FULL_SIDEWAYS,
        ),
        *_side_pair(
            "eyeLookDown",
            "gaze_down_S: the eye turned down, degrees",
            lambda f, s: f["gaze_down_" + s],
            GAZE_FULL_VERTICAL,
            2.0,
        ),
        *_side_pair("eyeLookUp", "-gaze_down_S", lambda f, s: -f["gaze_down_" + s], GAZE_FULL_VERTICAL, 2.0),
    ]
)

EYE_SHAPES = frozenset(n for n in ARKIT_NAMES if n.startswith("eye"))
"""The 14 ARKit eye shapes: sent only from the measured eyes, never filled in with 0."""


def _mean(w, a, b):
    return (w[a] + w[b]) / 2


def _smile(w):
    return _mean(w, "mouthSmileLeft", "mouthSmileRight")


def _stretch(w):
    return _mean(w, "mouthStretchLeft", "mouthStretchRight")


def _brow_down(w):
    return _mean(w, "browDownLeft", "browDownRight")


def _either(w, a, b):
    # Both eyes' shapes for a preset that has one clip for both: the mean of those measured.
    x, y = w[a], w[b]
    if x != x:
        return y
    if y != y:
        return x
    return (x + y) / 2


# VRM 0 presets, computed from the *tuned* ARKit weights (so raw is in [0, 1]).
VRM_SHAPES: tuple[ShapeDef, ...] = (
    ShapeDef("A", "jawOpen * (1 - mouthPucker)", lambda w: w["jawOpen"] * (1 - w["mouthPucker"]), 1.0),
    ShapeDef("I", "stretch * (1 - jawOpen)", lambda w: _stretch(w) * (1 - w["jawOpen"]), 1.0),
    ShapeDef("U", "mouthPucker * (1 - jawOpen)", lambda w: w["mouthPucker"] * (1 - w["jawOpen"]), 1.0),
    ShapeDef("E", "stretch * jawOpen", lambda w: _stretch(w) * w["jawOpen"], 1.0),
    ShapeDef("O", "mouthPucker * jawOpen", lambda w: w["mouthPucker"] * w["jawOpen"], 1.0),
    ShapeDef("Joy", "smile * (0.5 + 0.5 * jawOpen)", lambda w: _smile(w) * (0.5 + 0.5 * w["jawOpen"]), 1.0),
    ShapeDef("Fun", "smile * 0.5 * (1 - jawOpen)", lambda w: _smile(w) * 0.5 * (1 - w["jawOpen"]), 1.0),
    ShapeDef("Angry", "browDown * (1 - smile)", lambda w: _brow_down(w) * (1 - _smile(w)), 1.0),
    ShapeDef(
        "Sorrow",
        "frown * (1 - browDown)",
        lambda w: _mean(w, "mouthFrownLeft", "mouthFrownRight") * (1 - _brow_down(w)),
        1.0,
    ),
    ShapeDef("Blink_L", "eyeBlinkLeft", lambda w: w["eyeBlinkLeft"], 1.0),
    ShapeDef("Blink_R", "eyeBlinkRight", lambda w: w["eyeBlinkRight"], 1.0),
    # One clip for both eyes: off, as Blink_L and Blink_R carry each eye (both would add up).
    ShapeDef(
        "Blink",
        "mean of the measured eyeBlinkLeft, eyeBlinkRight",
        lambda w: _either(w, "eyeBlinkLeft", "eyeBlinkRight"),
        1.0,
        enabled=False,
    ),
    # VRM look presets turn the avatar's eyes to its own left, right, up, down (the
    # performer's, unmirrored, as the Head bone turns): the mean of the eyes measured.
    ShapeDef(
        "LookLeft",
        "mean of the measured eyeLookOutLeft, eyeLookInRight",
        lambda w: _either(w, "eyeLookOutLeft", "eyeLookInRight"),
        1.0,
    ),
    ShapeDef(
        "LookRight",
        "mean of the measured eyeLookInLeft, eyeLookOutRight",
        lambda w: _either(w, "eyeLookInLeft", "eyeLookOutRight"),
        1.0,
    ),
    ShapeDef(
        "LookUp",
        "mean of the measured eyeLookUpLeft, eyeLookUpRight",
        lambda w: _either(w, "eyeLookUpLeft", "eyeLookUpRight"),
        1.0,
    ),
    ShapeDef(
        "LookDown",
        "mean of the measured eyeLookDownLeft, eyeLookDownRight",
        lambda w: _either(w, "eyeLookDownLeft", "eyeLookDownRight"),
        1.0,
    ),
)

SHAPES = {s.name: s for s in ARKIT_SHAPES + VRM_SHAPES}


@dataclass(frozen=True)
class Tuning:
    full: float
    deadzone: float
    enabled: bool
    name: str  # name sent to the receiver (e.g. a VRM 1 expression name)

    def apply(self, raw: float) -> float:
        if raw != raw:
            return raw
        return min(max((raw - self.deadzone) / (self.full - self.deadzone), 0.0), 1.0)


@dataclass(frozen=True)
class Mapping:
    """A complete, validated mapping: defaults plus a user's overrides."""

    tuning: dict[str, Tuning] = field(default_factory=dict)
    mirror: bool = False
    arkit: bool = True
    vrm: bool = True
    pascal_case: bool = False  # "JawOpen" instead of ARKit's "jawOpen", for avatars named so
    head: bool = True
    head_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)  # yaw, pitch, roll
    head_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    send_predicted: bool = False  # send shapes computed from a predicted (not measured) marker
    eye_gain: tuple[float, float] = (1.0, 1.0)  # eye rotations: sideways, up-down
    eye_bones: bool = True  # VMC: send the LeftEye and RightEye bones
    ifm_version: int = 1  # iFacialMocap text: 1 = "name-value", 2 = "name&value"
    ifm_unobserved: bool = True  # iFacialMocap: send the ARKit shapes nothing observes, as 0
    vts: tuple | None = None  # VTube Studio parameter table (None: the default table)
    livelink_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)  # Live Link HeadYaw, HeadPitch, HeadRoll

    def __post_init__(self):
        full = {s.name: Tuning(s.full, s.deadzone, s.enabled, s.name) for s in SHAPES.values()}
        full.update(self.tuning)
        object.__setattr__(self, "tuning", full)


DEFAULT_MAPPING = Mapping()


def weights(params, mapping: Mapping = DEFAULT_MAPPING, eyes: Eyes | None = None) -> dict[str, float]:
    """Every shape's weight in [0, 1] keyed by its *internal* name; NaN where inputs are missing
    (a missing marker, or ``eyes`` None or without that eye)."""
    f = features(params, mapping.mirror, eyes)
    t = mapping.tuning
    out: dict[str, float] = {}
    for s in ARKIT_SHAPES:
        out[s.name] = t[s.name].apply(s.raw(f))
    for s in VRM_SHAPES:
        out[s.name] = t[s.name].apply(s.raw(out))
    return out


def output_weights(params, mapping: Mapping = DEFAULT_MAPPING, eyes: Eyes | None = None) -> dict[str, float]:
    """The weights to send: enabled shapes of the enabled sets, renamed, missing ones left out.

    Returns
    -------
    dict
        ``{receiver name: weight in [0, 1]}`` in table order (ARKit first).
    """
    w = weights(params, mapping, eyes)
    t = mapping.tuning
    out = {}
    for group, on in ((ARKIT_SHAPES, mapping.arkit), (VRM_SHAPES, mapping.vrm)):
        if not on:
            continue
        for s in group:
            tu = t[s.name]
            x = w[s.name]
            if tu.enabled and x == x:
                name = tu.name
                if mapping.pascal_case and group is ARKIT_SHAPES and name == s.name:
                    name = name[0].upper() + name[1:]
                out[name] = x
    return out


def euler_to_quaternion(x_deg: float, y_deg: float, z_deg: float) -> tuple[float, float, float, float]:
    """Unity ``Quaternion.Euler(x, y, z)`` as ``(qx, qy, qz, qw)``: rotate about z, then x, then y."""
    hx, hy, hz = (math.radians(a) / 2 for a in (x_deg, y_deg, z_deg))
    qx = (math.sin(hx), 0.0, 0.0, math.cos(hx))
    qy = (0.0, math.sin(hy), 0.0, math.cos(hy))
    qz = (0.0, 0.0, math.sin(hz), math.cos(hz))
    return _qmul(_qmul(qy, qx), qz)


def quaternion_to_euler(q) -> tuple[float, float, float]:
    """The Unity Euler angles ``(x, y, z)`` degrees with ``euler_to_quaternion(x, y, z) == q``.

    Unity's ``Quaternion.Euler`` is ``Ry Rx Rz``; of that matrix ``M[1][2] = -sin x``,
    ``M[1][0] / M[1][1] = tan z`` and ``M[0][2] / M[2][2] = tan y``.
    """
    x, y, z, w = q
    m12 = 2 * (y * z - x * w)
    m10, m11 = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z)
    m02, m22 = 2 * (x * z + y * w), 1 - 2 * (x * x + y * y)
    ax = math.asin(max(-1.0, min(1.0, -m12)))
    return math.degrees(ax), math.degrees(math.atan2(m02, m22)), math.degrees(math.atan2(m10, m11))


def _qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def performer_angles(pose: HeadPose, mirror: bool = False) -> tuple[float, float, float]:
    """(turn left, chin down, tilt to left shoulder) in degrees from a facecast head pose.

    facecast's convention (image axes, x right, y down): yaw > 0 turns the face
    towards image right, pitch > 0 tilts the chin down, roll > 0 turns the head
    clockwise in the image. Unmirrored, image right is the performer's left.
    """
    s = -1.0 if mirror else 1.0
    return s * pose.yaw, pose.pitch, s * pose.roll


def head_rotation(pose: HeadPose, mapping: Mapping = DEFAULT_MAPPING) -> tuple[float, float, float, float]:
    """Quaternion ``(qx, qy, qz, qw)`` of the avatar's head bone (Unity axes, left-handed, y up).

    Unity: +y turns the head to the avatar's right, +x nods it down, +z tilts
    it to the avatar's left shoulder. Gains from the mapping scale (or, when
    negative, invert) yaw, pitch and roll.

    The rotation is composed in the tracker's order, ``Rz(roll) Rx(pitch)
    Ry(-yaw)`` (yaw first, docs/tracker.md), not Unity's Euler order (z first):
    with the avatar facing the camera, Unity's axes are the tracker's head axes
    with all three flipped, which leaves a rotation matrix unchanged, so the bone
    turns exactly as the performer's head did.
    """
    left, down, tilt = performer_angles(pose, mapping.mirror)
    gy, gp, gr = mapping.head_gain
    angles = (gp * down, -gy * left, gr * tilt)
    if not all(map(math.isfinite, angles)):
        return (0.0, 0.0, 0.0, 1.0)  # an angle that is not a number turns nothing
    hx, hy, hz = (math.radians(a) / 2 for a in angles)
    qx = (math.sin(hx), 0.0, 0.0, math.cos(hx))
    qy = (0.0, math.sin(hy), 0.0, math.cos(hy))
    qz = (0.0, 0.0, math.sin(hz), math.cos(hz))
    return _qmul(_qmul(qz, qx), qy)


def eye_rotation(
    gaze: tuple[float, float], mapping: Mapping = DEFAULT_MAPPING
) -> tuple[float, float, float, float]:
    """Quaternion ``(qx, qy, qz, qw)`` of an avatar's eye bone (Unity axes, as :func:`head_rotation`).

    ``gaze`` is (towards the performer's left, down) in degrees (:func:`performer_eyes`):
    the eye turns to the avatar's own left (Unity -y) and down (+x), sideways first,
    scaled by the mapping's ``[eyes]`` gains.
    """
    gs, gp = mapping.eye_gain
    hx, hy = math.radians(gp * gaze[1]) / 2, math.radians(-gs * gaze[0]) / 2
    return _qmul((math.sin(hx), 0.0, 0.0, math.cos(hx)), (0.0, math.sin(hy), 0.0, math.cos(hy)))


# ---------------------------------------------------------------- TOML overrides

_SHAPE_KEYS = {"full": float, "deadzone": float, "enabled": bool, "name": str}
_OPTION_KEYS = {"mirror": bool, "arkit": bool, "vrm": bool, "pascal_case": bool, "send_predicted": bool}
_HEAD_KEYS = {"enabled": bool, "yaw": float, "pitch": float, "roll": float, "position": object}
_EYE_KEYS = {"bones": bool, "yaw": float, "pitch": float}
_LIVELINK_KEYS = {"yaw": float, "pitch": float, "roll": float}
# Every number of a mapping file has a range, so that no value can reach an output as an
# infinity or a NaN (a gain of 1e308 made sin() of an infinite angle in the VMC output).
HEAD_GAIN_LIMIT = 10.0  # x10 already turns a 9 degree turn into 90
HEAD_POSITION_LIMIT = 100.0  # metres
SHAPE_FULL_LIMIT = 10.0  # a feature's raw value is about 1 at its fullest


def _in_range(v: float, lo: float, hi: float, where: str, what: str) -> float:
    if not lo <= v <= hi:
        raise ConfigError(f"{where} must be {what} in [{lo:g}, {hi:g}], got {v!r}")
    return v


def mapping_from_dict(doc: dict, source: str = "<mapping>") -> Mapping:
    """Validate a parsed TOML document into a :class:`Mapping` (see docs/interop.md for the format)."""
    known_tables = {"options", "head", "eyes", "shapes", "ifacialmocap", "vts", "livelink"}
    for k in doc:
        if k not in known_tables:
            raise ConfigError(
                f"{source}: unknown table or key [{shown(k)}]; expected one of "
                f"{', '.join(sorted(known_tables))}"
            )
    kw: dict = {}
    if "ifacialmocap" in doc:
        kw.update(_ifm_options(doc["ifacialmocap"], source))
    if "vts" in doc:
        kw["vts"] = vts_table_from_dict(doc["vts"], source, SHAPES)
    kw.update(check_table(doc.get("options", {}), _OPTION_KEYS, source, "options"))
    head = check_table(doc.get("head", {}), _HEAD_KEYS, source, "head")
    gains = list(DEFAULT_MAPPING.head_gain)
    for k, v in head.items():
        where = f"{source}: head.{k}"
        if k == "enabled":
            kw["head"] = v
        elif k == "position":
            if not isinstance(v, list) or len(v) != 3:
                raise ConfigError(f"{where} must be [x, y, z] in metres, got {v!r}")
            pos = tuple(check_value(x, float, where) for x in v)
            if any(abs(x) > HEAD_POSITION_LIMIT for x in pos):
                raise ConfigError(
                    f"{where} is in metres: expected a neck-to-head offset like [0, 0.1, 0], got {v!r}"
                )
            kw["head_position"] = pos
        else:
            gains[("yaw", "pitch", "roll").index(k)] = _in_range(
                v, -HEAD_GAIN_LIMIT, HEAD_GAIN_LIMIT, where, "a gain (negative inverts)"
            )
    kw["head_gain"] = tuple(gains)
    eyes = check_table(doc.get("eyes", {}), _EYE_KEYS, source, "eyes")
    if "bones" in eyes:
        kw["eye_bones"] = eyes["bones"]
    kw["eye_gain"] = tuple(
        _in_range(eyes.get(k, 1.0), -HEAD_GAIN_LIMIT, HEAD_GAIN_LIMIT, f"{source}: eyes.{k}", "a gain")
        for k in ("yaw", "pitch")
    )
    ll = check_table(doc.get("livelink", {}), _LIVELINK_KEYS, source, "livelink")
    kw["livelink_gain"] = tuple(
        _in_range(ll.get(k, 1.0), -HEAD_GAIN_LIMIT, HEAD_GAIN_LIMIT, f"{source}: livelink.{k}", "a gain")
        for k in ("yaw", "pitch", "roll")
    )
    shapes = require_table(doc.get("shapes", {}), source, "shapes", "of [shapes.NAME] tables")
    tuning = {}
    lower = {n.lower(): n for n in SHAPES}
    for name, table in shapes.items():
        if name not in SHAPES:
            hint = (
                f" (did you mean {lower[name.lower()]}? names are case-sensitive)"
                if name.lower() in lower
                else ""
            )
            raise ConfigError(
                f"{source}: unknown shape [shapes.{shown(name)}]{hint}; known shapes: {', '.join(SHAPES)}"
            )
        d = SHAPES[name]
        vals: dict[str, Any] = {"full": d.full, "deadzone": d.deadzone, "enabled": d.enabled, "name": d.name}
        vals.update(check_table(table, _SHAPE_KEYS, source, f"shapes.{name}"))
        _in_range(vals["full"], 0.0, SHAPE_FULL_LIMIT, f"{source}: shapes.{name}.full", "a raw value")
        if not 0.0 <= vals["deadzone"] < vals["full"]:
            raise ConfigError(
                f"{source}: shapes.{name} needs 0 <= deadzone < full, got deadzone "
                f"{vals['deadzone']} and full {vals['full']}"
            )
        if not vals["name"] or any(c.isspace() for c in vals["name"]):
            raise ConfigError(
                f"{source}: shapes.{name}.name must be a non-empty name without spaces, got {vals['name']!r}"
            )
        tuning[name] = Tuning(**vals)
    return Mapping(tuning=tuning, **kw)


def _ifm_options(table, source) -> dict:
    t = check_table(table, {"version": object, "send_unobserved": bool}, source, "ifacialmocap")
    kw = {}
    if "version" in t:
        if isinstance(t["version"], bool) or t["version"] not in (1, 2):
            raise ConfigError(
                f'{source}: ifacialmocap.version must be 1 ("name-value", the '
                f'default) or 2 ("name&value"), got {t["version"]!r}'
            )
        kw["ifm_version"] = int(t["version"])
    if "send_unobserved" in t:
        kw["ifm_unobserved"] = t["send_unobserved"]
    return kw


MAPPING_FILE = UserFile("mapping file", 1 << 20, "give a TOML mapping file (docs/interop.md)", ConfigError)


def load_mapping(path) -> Mapping:
    """Read a TOML mapping file; every problem is a :class:`ConfigError` naming the file and key."""
    p = Path(path)
    text = MAPPING_FILE.read_text(p)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: invalid TOML: {e}") from None
    except (RecursionError, MemoryError, ValueError):
        raise ConfigError(
            f"{p}: TOML nested too deeply or too large to read; a mapping file "
            "is a few flat tables (docs/interop.md)"
        ) from None
    return mapping_from_dict(doc, str(p))
