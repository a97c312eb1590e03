"""The VTube Studio parameter table: which VTS input parameter follows which facecast quantity.

``value = clamp(offset + gain * source, min, max)`` per parameter, with the
defaults of :data:`DEFAULT_TABLE` and the overrides of a mapping file's
``[vts.parameters.ID]`` tables (docs/interop.md). The table is read with the rest
of the mapping (:func:`interop.blendshapes.load_mapping`) and used by the VTS
output (:mod:`interop.vtube_studio`); it lives apart from both so each can import it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

from facecast_common.errors import ConfigError
from facecast_common.tables import check_keys, check_table, require_table, shown

VALUE_LIMIT = 1_000_000  # |value| the API accepts

# VTS default input parameters (VTS manual, "default tracking parameters").
VTS_DEFAULT_PARAMETERS = (
    "FacePositionX",
    "FacePositionY",
    "FacePositionZ",
    "FaceAngleX",
    "FaceAngleY",
    "FaceAngleZ",
    "MouthSmile",
    "MouthOpen",
    "Brows",
    "TongueOut",
    "EyeOpenLeft",
    "EyeOpenRight",
    "EyeLeftX",
    "EyeLeftY",
    "EyeRightX",
    "EyeRightY",
    "CheekPuff",
    "FaceAngry",
    "BrowLeftY",
    "BrowRightY",
    "MouthX",
)


def _brow(w, side):
    return max(w["browOuterUp" + side], w["browInnerUp"]) - w["browDown" + side]


def _eye_x(w, side):
    # Towards the performer's left: the left eye looking out, the right eye looking in.
    if side == "Left":
        return w["eyeLookOutLeft"] - w["eyeLookInLeft"]
    return w["eyeLookInRight"] - w["eyeLookOutRight"]


def _eye_sources(side: str) -> dict[str, tuple[str, Callable]]:
    s = side.lower()
    x = "eyeLookOutLeft - eyeLookInLeft" if side == "Left" else "eyeLookInRight - eyeLookOutRight"
    return {
        f"eye_open_{s}": (
            f"the {s} eye open: 1 - eyeBlink{side}, 0..1",
            lambda w, a, p: 1 - w["eyeBlink" + side],
        ),
        f"eye_{s}_x": (
            f"the {s} eye turned to the performer's left: {x}, -1..1",
            lambda w, a, p: _eye_x(w, side),
        ),
        f"eye_{s}_y": (
            f"the {s} eye turned up: eyeLookUp{side} - eyeLookDown{side}, -1..1",
            lambda w, a, p: w["eyeLookUp" + side] - w["eyeLookDown" + side],
        ),
    }


# Named facecast quantities a VTS parameter can follow. ``w``: tuned shape weights (0..1),
# ``a``: (turn to the performer's left, chin down, tilt to the left shoulder) in degrees after
# the [head] gains, ``p``: (shift to the performer's left, up, closer) in half-image units.
NAMED_SOURCES: dict[str, tuple[str, Callable]] = {
    "head_turn": ("head turned to the performer's left, degrees", lambda w, a, p: a[0]),
    "head_nod": ("chin down, degrees", lambda w, a, p: a[1]),
    "head_tilt": ("head tilted to the performer's left shoulder, degrees", lambda w, a, p: a[2]),
    "head_x": ("head shifted to the performer's left, in half image widths", lambda w, a, p: p[0]),
    "head_y": ("head shifted up, in half image heights", lambda w, a, p: p[1]),
    "head_z": ("head closer to the camera: scale - 1", lambda w, a, p: p[2]),
    "smile_frown": (
        "mean smile minus mean frown, -1..1",
        lambda w, a, p: (
            (w["mouthSmileLeft"] + w["mouthSmileRight"] - w["mouthFrownLeft"] - w["mouthFrownRight"]) / 2
        ),
    ),
    "mouth_left": ("mouthLeft - mouthRight, -1..1", lambda w, a, p: w["mouthLeft"] - w["mouthRight"]),
    "brow_left": (
        "left brow up (max of outer up, inner up) minus down, -1..1",
        lambda w, a, p: _brow(w, "Left"),
    ),
    "brow_right": ("right brow up minus down, -1..1", lambda w, a, p: _brow(w, "Right")),
    "brows": ("mean of brow_left and brow_right", lambda w, a, p: (_brow(w, "Left") + _brow(w, "Right")) / 2),
    **_eye_sources("Left"),
    **_eye_sources("Right"),
}


def sources(shape_names: Iterable[str]) -> dict[str, tuple[str, Callable]]:
    """Every quantity a parameter can follow: the named ones and each shape's weight.

    ``shape_names`` are the mapping's shapes (:data:`interop.blendshapes.SHAPES`),
    passed in so that this table format needs nothing of the mapping module.
    """
    out = dict(NAMED_SOURCES)
    for name in shape_names:
        out.setdefault(name, (f"the {name} weight, 0..1", lambda w, a, p, n=name: w[n]))
    return out


@dataclass(frozen=True)
class VtsParam:
    """One VTS input parameter: ``value = clamp(offset + gain * source, min, max)``."""

    id: str
    source: str
    gain: float = 1.0
    offset: float = 0.0
    min: float = -VALUE_LIMIT
    max: float = VALUE_LIMIT
    enabled: bool = True

    def value(self, raw: float) -> float:
        return min(max(self.offset + self.gain * raw, self.min), self.max)


DEFAULT_TABLE: tuple[VtsParam, ...] = (
    VtsParam("FaceAngleX", "head_turn", 1.0, 0.0, -90.0, 90.0),
    VtsParam("FaceAngleY", "head_nod", -1.0, 0.0, -90.0, 90.0),
    VtsParam("FaceAngleZ", "head_tilt", 1.0, 0.0, -90.0, 90.0),
    VtsParam("FacePositionX", "head_x", 10.0, 0.0, -10.0, 10.0),
    VtsParam("FacePositionY", "head_y", 10.0, 0.0, -10.0, 10.0),
    VtsParam("FacePositionZ", "head_z", 10.0, 0.0, -10.0, 10.0),
    VtsParam("MouthOpen", "jawOpen", 1.0, 0.0, 0.0, 1.0),
    VtsParam("MouthSmile", "smile_frown", 0.5, 0.5, 0.0, 1.0),
    VtsParam("MouthX", "mouth_left", 1.0, 0.0, -1.0, 1.0),
    VtsParam("Brows", "brows", 0.5, 0.5, 0.0, 1.0),
    VtsParam("BrowLeftY", "brow_left", 0.5, 0.5, 0.0, 1.0),
    VtsParam("BrowRightY", "brow_right", 0.5, 0.5, 0.0, 1.0),
    # The eyes, only while measured: left out otherwise, VTS's own eye tracking (or its
    # blinking) keeps them.
    VtsParam("EyeOpenLeft", "eye_open_left", 1.0, 0.0, 0.0, 1.0),
    VtsParam("EyeOpenRight", "eye_open_right", 1.0, 0.0, 0.0, 1.0),
    VtsParam("EyeLeftX", "eye_left_x", 1.0, 0.0, -1.0, 1.0),
    VtsParam("EyeLeftY", "eye_left_y", 1.0, 0.0, -1.0, 1.0),
    VtsParam("EyeRightX", "eye_right_x", 1.0, 0.0, -1.0, 1.0),
    VtsParam("EyeRightY", "eye_right_y", 1.0, 0.0, -1.0, 1.0),
)

_PARAM_KEYS = {"source": str, "gain": float, "offset": float, "min": float, "max": float, "enabled": bool}


def vts_table_from_dict(
    doc, source: str = "<mapping>", shape_names: Iterable[str] = ()
) -> tuple[VtsParam, ...]:
    """``[vts.parameters.ID]`` tables over :data:`DEFAULT_TABLE`; :class:`ConfigError` names a bad key."""
    known = sources(shape_names)
    doc = require_table(doc, source, "vts", "with [vts.parameters.ID] tables")
    check_keys(doc, ("parameters",), source, "vts", expected="expected [vts.parameters.ID] tables")
    table = {p.id: p for p in DEFAULT_TABLE}
    params = require_table(
        doc.get("parameters", {}), source, "vts.parameters", "of [vts.parameters.ID] tables"
    )
    lower = {n.lower(): n for n in VTS_DEFAULT_PARAMETERS}
    for pid, t in params.items():
        where = f"{source}: vts.parameters.{shown(pid)}"
        if pid not in VTS_DEFAULT_PARAMETERS:
            hint = f" (did you mean {lower[pid.lower()]}?)" if pid.lower() in lower else ""
            raise ConfigError(
                f"{where}: not a VTube Studio default input parameter{hint}; known: "
                + ", ".join(VTS_DEFAULT_PARAMETERS)
            )
        base = table.get(pid) or VtsParam(pid, "", enabled=True)
        vals = {k: getattr(base, k) for k in _PARAM_KEYS}
        given = check_table(t, _PARAM_KEYS, source, f"vts.parameters.{pid}")
        for k, v in given.items():
            if _PARAM_KEYS[k] is float and abs(v) > VALUE_LIMIT:
                raise ConfigError(f"{where}.{k} must be a number within ±{VALUE_LIMIT}, got {v!r}")
        vals.update(given)
        if vals["source"] not in known:
            raise ConfigError(
                f"{where}.source {vals['source']!r} is not a facecast quantity; choose "
                "one of " + ", ".join(known)
            )
        if not vals["min"] < vals["max"]:
            raise ConfigError(f"{where} needs min < max, got {vals['min']} and {vals['max']}")
        table[pid] = VtsParam(pid, **vals)
    return tuple(table.values())
