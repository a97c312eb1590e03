"""facecast parameters -> named expression weights (ARKit "perfect sync" and VRM 0 presets).

Pure functions: a (14, 2) parameter array (design.md: ``(h, v)`` per marker,
h positive to image right, v positive downwards, NaN rows missing) and an
optional :class:`protocol.HeadPose` in, a ``{name: weight}`` dict and a head
quaternion out. docs/interop.md has the table of every formula; this module is
that table in code (:data:`ARKIT_SHAPES`, :data:`VRM_SHAPES`).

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
from protocol.frame import HeadPose

# How much the mouth corners drop per unit of bottom-lip drop when the jaw opens
# (the synthetic performer's basis and real faces agree on about a quarter):
# removing it keeps smile and frown at zero while talking.
JAW_CORNER_DROP = 0.25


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


def features(params, mirror: bool = False) -> dict[str, float]:
    """Named raw measurements (parameter units) the shape formulas use; NaN where a marker is missing.

    Parameters
    ----------
    params : array_like, shape (14, 2)
        ``(h, v)`` per marker in layout order.
    """
    p = np.asarray(params, dtype=float)
    if p.shape != (14, 2):
        raise ValueError(f"params must have shape (14, 2), got {p.shape}")
    left, right = sides(mirror)
    h, v = p[:, 0], p[:, 1]
    jaw = v[13]
    f = {
        "jaw": jaw,
        "lips_apart": v[13] - v[12],
        "upper_up": -v[12],
        "brow_inner_up": -(v[left.brow_inner] + v[right.brow_inner]) / 2,
        # The performer's left is image +x unless mirrored.
        "shift_left": left.outward * float(np.mean(h[[10, 11, 12, 13]])),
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
    return {k: float(x) for k, x in f.items()}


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
    ]
)


def _mean(w, a, b):
    return (w[a] + w[b]) / 2


def _smile(w):
    return _mean(w, "mouthSmileLeft", "mouthSmileRight")


def _stretch(w):
    return _mean(w, "mouthStretchLeft", "mouthStretchRight")


def _brow_down(w):
    return _mean(w, "browDownLeft", "browDownRight")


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
    # The beads do not see the eyelids; off unless a user wants facecast to hold the eyes open.
    ShapeDef("Blink", "0 (eyelids are not observed)", lambda w: 0.0, 1.0, enabled=False),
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
    ifm_version: int = 1  # iFacialMocap text: 1 = "name-value", 2 = "name&value"
    ifm_unobserved: bool = True  # iFacialMocap: send the ARKit shapes the beads do not see, as 0
    vts: tuple | None = None  # VTube Studio parameter table (None: the default table)

    def __post_init__(self):
        full = {s.name: Tuning(s.full, s.deadzone, s.enabled, s.name) for s in SHAPES.values()}
        full.update(self.tuning)
        object.__setattr__(self, "tuning", full)


DEFAULT_MAPPING = Mapping()


def weights(params, mapping: Mapping = DEFAULT_MAPPING) -> dict[str, float]:
    """Every shape's weight in [0, 1] keyed by its *internal* name; NaN where inputs are missing."""
    f = features(params, mapping.mirror)
    t = mapping.tuning
    out: dict[str, float] = {}
    for s in ARKIT_SHAPES:
        out[s.name] = t[s.name].apply(s.raw(f))
    for s in VRM_SHAPES:
        out[s.name] = t[s.name].apply(s.raw(out))
    return out


def output_weights(params, mapping: Mapping = DEFAULT_MAPPING) -> dict[str, float]:
    """The weights to send: enabled shapes of the enabled sets, renamed, missing ones left out.

    Returns
    -------
    dict
        ``{receiver name: weight in [0, 1]}`` in table order (ARKit first).
    """
    w = weights(params, mapping)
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


# ---------------------------------------------------------------- TOML overrides

_SHAPE_KEYS = {"full": float, "deadzone": float, "enabled": bool, "name": str}
_OPTION_KEYS = {"mirror": bool, "arkit": bool, "vrm": bool, "pascal_case": bool}
_HEAD_KEYS = {"enabled": bool, "yaw": float, "pitch": float, "roll": float, "position": object}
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
    known_tables = {"options", "head", "shapes", "ifacialmocap", "vts"}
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
