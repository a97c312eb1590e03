"""The iFacialMocap text-over-UDP format, as VSeeFace, VNyan, Warudo, VMagicMirror and VRCFaceTracking read it.

iFacialMocap is an iPhone face tracker; PC apps listen on UDP port 49983 for
its frames, one ASCII datagram per frame::

    mouthSmile_L-42|mouthSmile_R-40|jawOpen-12|...|=head#-3.1,12.0,1.5,0.0,0.0,0.0|rightEye#0.0,0.0,0.0|leftEye#0.0,0.0,0.0|

- ``NAME-VALUE|`` per blendshape: the ARKit name, with a side suffix ``_L`` /
  ``_R`` instead of ARKit's ``Left`` / ``Right`` for paired shapes
  (``mouthSmileLeft`` -> ``mouthSmile_L``; ``mouthLeft``, ``jawLeft`` and their
  ``Right`` twins move the whole mouth or jaw and keep their names), and an
  integer weight 0..100. Format version 2 separates name and value with ``&``
  instead of ``-`` (``mouthSmile_L&42|``); receivers ask for it by adding
  ``|sendDataVersion=v2`` to their start request.
- then, after exactly one ``=``: ``head#RX,RY,RZ,PX,PY,PZ|``, the head's Euler
  rotation in degrees (applied by Unity receivers as ``Quaternion.Euler``) and
  its position, and ``rightEye#X,Y,Z|leftEye#X,Y,Z|`` eye rotations in
  degrees (X > 0 looking down, Y > 0 towards the performer's left, as in the
  format's published sample frame). Every entry ends with ``|``.

Only what was measured is sent (interop.measured): the eye shapes
(``eyeBlink_L``, ``eyeLook*``) and an eye's rotation only while that eye is
measured, so the receiver's own auto-blink runs otherwise; a predicted marker's
shapes are left out (the receiver keeps their last values); an unsure head
pose repeats the last sure one, eased back when the tracker is sure again.

The layout was checked against public receivers (read, not copied; see
docs/interop.md): VMagicMirror's ``iFacialMocapReceiver`` (drops spaces, needs
exactly one ``=``, splits blendshapes on ``-`` and the head on ``#`` and ``,``,
reads 6 head numbers as rotation + position, and takes a datagram identical to
the previous one as "tracking lost"), and the VRCFaceTracking iFacialMocap
module (version 2, ``&``; ``=head`` with 6 numbers, eyes with 3).

Pure: parameters in, text out. :class:`IfmEncoder` keeps the last sure head
pose, so a frame without one does not snap the avatar's head to the front.
"""

from __future__ import annotations

import numpy as np

from protocol.frame import Eyes, HeadPose
from protocol.layout import EXPRESSION

from .blendshapes import (
    ARKIT_NAMES,
    ARKIT_SHAPES,
    DEFAULT_MAPPING,
    EYE_SHAPES,
    Mapping,
    head_rotation,
    performer_eyes,
    quaternion_to_euler,
    weights,
)
from .measured import HeadHold, measured_params

DEFAULT_PORT = 49983

_WHOLE = {"mouthLeft", "mouthRight", "jawLeft", "jawRight"}
_OBSERVED = tuple(s.name for s in ARKIT_SHAPES)


def ifm_name(arkit: str) -> str:
    """ARKit name -> iFacialMocap name: ``mouthSmileLeft`` -> ``mouthSmile_L``; ``mouthLeft`` stays."""
    if arkit not in _WHOLE:
        if arkit.endswith("Left"):
            return arkit[:-4] + "_L"
        if arkit.endswith("Right"):
            return arkit[:-5] + "_R"
    return arkit


IFM_NAMES = {n: ifm_name(n) for n in ARKIT_NAMES}


def head_euler(pose: HeadPose, mapping: Mapping = DEFAULT_MAPPING) -> tuple[float, float, float]:
    """(RX, RY, RZ) degrees for ``=head#``: the Unity Euler angles of the VMC Head bone.

    RX > 0 nods the chin down, RY > 0 turns the head to the avatar's right,
    RZ > 0 tilts it to the avatar's left shoulder (Unity, left-handed, y up);
    the ``[head]`` gains of the mapping scale or invert each axis.
    """
    # The VMC bone's rotation (composed in the tracker's order), said as the Euler
    # angles a receiver's Quaternion.Euler turns back into that same rotation.
    return quaternion_to_euler(head_rotation(pose, mapping))


def _num(x: float) -> str:
    s = f"{x:.4f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def eye_euler(gaze: tuple[float, float], mapping: Mapping = DEFAULT_MAPPING) -> tuple[float, float, float]:
    """(X, Y, Z) degrees for ``rightEye#`` / ``leftEye#`` from a gaze (towards the performer's
    left, down): X > 0 looks down, Y > 0 towards the performer's left (the published sample
    frame: both eyes turned in, ``eyeLookIn_R`` with Y > 0 and ``eyeLookIn_L`` with Y < 0;
    ``eyeLookDown`` with X > 0), scaled by the ``[eyes]`` gains; no roll."""
    gs, gp = mapping.eye_gain
    return gp * gaze[1], gs * gaze[0], 0.0


def encode_text(
    shape_weights: dict[str, float],
    head: tuple[float, ...],
    *,
    version: int = 1,
    eyes: tuple[tuple[float, ...] | None, tuple[float, ...] | None] = (None, None),
) -> str:
    """One datagram's text.

    Parameters
    ----------
    shape_weights : dict
        ``{ARKit name: weight in [0, 1]}``; sent as integers 0..100 in the given order.
    head : sequence of 6 floats
        RX, RY, RZ (degrees), PX, PY, PZ.
    version : 1 or 2
        ``-`` or ``&`` between name and value.
    eyes : (right, left), each (X, Y, Z) degrees or None
        The eye rotations; an eye that is None is left out.
    """
    sep = "-" if version == 1 else "&"
    parts = [
        f"{IFM_NAMES.get(n) or ifm_name(n)}{sep}{min(max(int(round(w * 100)), 0), 100)}"
        for n, w in shape_weights.items()
    ]
    parts.append("=head#" + ",".join(_num(float(v)) for v in head))
    for key, rot in zip(("rightEye", "leftEye"), eyes):
        if rot is not None:
            parts.append(key + "#" + ",".join(_num(float(v)) for v in rot))
    return "|".join(parts) + "|"


class IfmEncoder:
    """Frames -> datagrams for one receiver; holds the last sure head pose."""

    def __init__(self, mapping: Mapping = DEFAULT_MAPPING):
        self.mapping = mapping
        self.head = HeadHold()
        self._rest = (0.0, 0.0, 0.0) + tuple(mapping.head_position)

    def frame_weights(self, params, eyes: Eyes | None = None) -> dict[str, float]:
        """The ARKit weights sent for a frame: the tuned, enabled ones that were measured; the
        shapes nothing observes (cheekPuff, tongueOut, ...) as 0 when ``send_unobserved``.
        An eye shape is sent only from a measured eye: never a 0 over the receiver's blink."""
        m = self.mapping
        w = weights(params, m, eyes)
        out = {}
        for name in ARKIT_NAMES if m.ifm_unobserved else _OBSERVED:
            tu = m.tuning.get(name)
            if tu is None:
                if name not in EYE_SHAPES:
                    out[name] = 0.0  # nothing observes it
            elif tu.enabled and w[name] == w[name]:
                out[name] = w[name]
            elif not tu.enabled and m.ifm_unobserved and name not in EYE_SHAPES:
                out[name] = 0.0
        return out

    def encode(
        self,
        params,
        head_pose: HeadPose | None,
        *,
        eyes: Eyes | None = None,
        predicted=None,
        pose_unsure: bool = False,
        t: float = 0.0,
    ) -> bytes | None:
        """The datagram for a frame, or None when no expression marker was tracked (nothing to say).

        ``predicted`` (14 bools) marks markers estimated, not measured: their shapes are
        left out. ``pose_unsure`` holds the head at the last sure pose; ``t`` (seconds)
        times the ease back.
        """
        m = self.mapping
        p = np.asarray(params, float)
        if not np.isfinite(p[list(EXPRESSION)]).any():
            return None
        p = measured_params(p, predicted, m.send_predicted)
        pose, _ = self.head.update(head_pose if m.head else None, pose_unsure, t)
        head = self._rest if pose is None else head_euler(pose, m) + tuple(m.head_position)
        left, right = performer_eyes(eyes, m.mirror)
        right_rot, left_rot = (
            None if e is None or e.gaze is None else eye_euler(e.gaze, m) for e in (right, left)
        )
        return encode_text(
            self.frame_weights(p, eyes) if m.arkit else {},
            head,
            version=m.ifm_version,
            eyes=(right_rot, left_rot),
        ).encode("ascii")


def parse_text(text: str) -> tuple[dict[str, int], dict[str, tuple[float, ...]]]:
    """Read a datagram back (for tests and diagnostics): ({name: 0..100}, {"head"|"rightEye"|"leftEye": numbers}).

    Raises ValueError naming what is malformed.
    """
    if text.count("=") != 1:
        raise ValueError("an iFacialMocap frame has exactly one '=' before head#")
    shapes_part, rest = text.split("=")
    shapes: dict[str, int] = {}
    for item in filter(None, shapes_part.split("|")):
        sep = "&" if "&" in item else "-"
        name, _, value = item.partition(sep)
        if not name or not value.isdigit() or not 0 <= int(value) <= 100:
            raise ValueError(f"bad blendshape entry {item!r}: expected NAME-0..100")
        shapes[name] = int(value)
    if not rest.endswith("|"):
        raise ValueError("an iFacialMocap frame ends with '|'")
    poses = {}
    for item in filter(None, rest.split("|")):
        key, _, nums = item.partition("#")
        poses[key] = tuple(float(v) for v in nums.split(","))
    return shapes, poses
