"""Head motion of the faces: the stream's head pose, smoothed and limited, as a 2.5-D map of the plane.

Pure numpy; time is passed in. Both faces use it: the cartoon moves its head
parts (not its neck and shoulders) and the morph face moves the nodes of its
mesh (not the picture frame), so the same pose looks the same on both.

The head is a relief over its ellipse (centre ``c``, radii ``rx, ry``; ``a, b``
a point's coordinates in radii). A turn (yaw) moves each point of the head
towards the turn in proportion to how far it stands out, as a rotation about
an upright axis does to what is in front of it, and foreshortens it::

    x' = x + rx sin(yaw) (depth z_yaw + sway) + (x - cx) (cos(yaw) - 1) z_yaw
    z_yaw = F(|a|; 0.3, 1) V(b),   V(b) = F(-b; 0.55, 1) above the centre, F(b; 0.6, 1.6) below

and a tilt (pitch) likewise in y with ``z_pitch = F(|a|; 0.55, 1) V(b)``.
``F(t; t0, t1)`` is 1 up to ``t0`` and falls as ``cos^2`` to 0 at ``t1``, with
no slope at either end. The front of the face, from the forehead down past the
chin and up to 0.3 radii either side of the middle, is a plateau that turns as
one piece, so the features keep their shapes (the chin goes with the nose: a
chin that lagged behind would bend the face like rubber); the relief falls off
smoothly towards the sides and the crown, and down the neck, which bends under
the turning chin instead of creasing below it. The outline of the crown and the
sides stays (moved only by ``sway``, the whole head turning about the neck
behind the face), the far side narrows and the near side widens. Parts that
stand out further (a nose) add their own depth. Then roll and scale about a
pivot under the jaw, and the shift::

    p = pivot + scale R(roll) (p - pivot) + shift * face_width

The map's Jacobian determinant over the head is at least about ``1 - depth
|(SLOPE_YAW sin yaw, SLOPE_PITCH sin pitch)|`` (the steepest falls of the
relief); a turn and a tilt together are scaled back so that it stays above
``MIN_DET`` (no fold, the far side narrowed at most to a quarter). Roll is clockwise on screen for a
positive angle, yaw turns the nose towards +x, pitch tilts the chin down
(facecast's conventions, docs/interop.md).

Limits: the performer may turn further than a face in a fixed panel can
follow. Each quantity goes through a soft limit ``L tanh(v / L)`` (linear for
small motion, never beyond ``L``), and the coarse yaw and pitch of the tracker
(docs/tracker.md) are low-passed so their frame-to-frame noise does not shake
the faces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


@dataclass(frozen=True)
class Pose:
    """A head pose relative to the neutral face.

    Attributes
    ----------
    roll, yaw, pitch : float
        Degrees (clockwise on screen; nose towards +x; chin down).
    scale : float
        Size ratio (1 = neutral).
    x, y : float
        Shift in face widths (right, down).
    """

    roll: float = 0.0
    scale: float = 1.0
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    pitch: float = 0.0

    @classmethod
    def from_rows(cls, rows) -> Pose:
        """From playback's pose rows ``(roll, scale - 1), (x, y)[, (yaw, pitch)]`` (None: neutral)."""
        if rows is None:
            return cls()
        r = np.nan_to_num(np.asarray(rows, float))
        yaw, pitch = (float(r[2, 0]), float(r[2, 1])) if len(r) > 2 else (0.0, 0.0)
        return cls(float(r[0, 0]), 1.0 + float(r[0, 1]), float(r[1, 0]), float(r[1, 1]), yaw, pitch)

    def is_neutral(self) -> bool:
        return self == Pose()

    def scaled(self, k: float) -> Pose:
        """The pose ``k`` of the way from neutral (k = 0) to this one (k = 1)."""
        return Pose(
            self.roll * k, 1.0 + (self.scale - 1.0) * k, self.x * k, self.y * k, self.yaw * k, self.pitch * k
        )


@dataclass(frozen=True)
class Limits:
    """Soft limits of the motion a face shows (``L tanh(v / L)``), and the smoothing."""

    roll: float = 30.0  # degrees
    yaw: float = 35.0
    pitch: float = 20.0
    scale: float = 0.12  # +- this around 1
    x: float = 0.30  # face widths
    y: float = 0.20
    pitch_gain: float = 0.6  # the tracker's pitch is the coarsest (docs/tracker.md)
    tau_s: float = 0.12  # low-pass time constant of yaw and pitch, seconds


def _soft(v: float, limit: float) -> float:
    return limit * math.tanh(v / limit) if limit > 0 else 0.0


class HeadMotion:
    """Turns playback's pose rows into the :class:`Pose` a face shows: limited and smoothed.

    ``update(rows, now)`` once per display frame (``now`` in seconds, any
    monotonic origin); ``enabled=False`` always gives the neutral pose.
    """

    def __init__(self, limits: Limits = Limits(), enabled: bool = True):
        self.limits = limits
        self.enabled = enabled
        self._angles: tuple[float, float] | None = None
        self._last: float | None = None
        self.pose = Pose()

    def update(self, rows, now: float) -> Pose:
        if not self.enabled:
            self.pose = Pose()
            return self.pose
        L = self.limits
        p = Pose.from_rows(rows)
        target = (p.yaw, p.pitch * L.pitch_gain)
        if self._angles is None or self._last is None:
            angles = target
        elif now > self._last and L.tau_s > 0:
            k = 1.0 - math.exp(-(now - self._last) / L.tau_s)
            (yaw, pitch), (to_yaw, to_pitch) = self._angles, target
            angles = (yaw + k * (to_yaw - yaw), pitch + k * (to_pitch - pitch))
        elif now > self._last:
            angles = target
        else:
            angles = self._angles
        self._angles, self._last = angles, now
        self.pose = Pose(
            roll=_soft(p.roll, L.roll),
            scale=1.0 + _soft(p.scale - 1.0, L.scale),
            x=_soft(p.x, L.x),
            y=_soft(p.y, L.y),
            yaw=_soft(angles[0], L.yaw),
            pitch=_soft(angles[1], L.pitch),
        )
        return self.pose


MIN_DET = 0.25  # the turn never squeezes the head's far side below this (area ratio)
# The relief (in head radii from the ellipse's centre; module docstring): the face's front
# turns as one piece up to PLATEAU either side of the middle (a tilt: SIDES), and from the
# crown (CROWN above the centre) down past the chin (CHIN below it), falling to nothing at
# the sides and the top of the ellipse and NECK radii below its centre, down the neck.
PLATEAU, SIDES = 0.3, 0.55
CROWN, CHIN, NECK = 0.55, 0.6, 1.6
NARROW, NECK_WIDTH = (0.75, 1.15), 0.6  # from the chin down the relief narrows to the neck
# The steepest fall of the relief per radius, across (a turn) and up and down (a tilt).
SLOPE_YAW = math.pi / 2 / (1.0 - PLATEAU)
SLOPE_PITCH = math.pi / 2 / (1.0 - CROWN)


def _fall(t: np.ndarray, t0, t1: float) -> np.ndarray:
    """1 up to ``t0``, falling as cos^2 to 0 at ``t1`` (no slope at either end), 0 beyond."""
    # (minimum/maximum: np.clip's dispatch costs more than the work on a face's few points)
    u = np.minimum(np.maximum((t - t0) / (t1 - t0), 0.0), 1.0)
    c = np.cos(0.5 * np.pi * u)
    return c * c


@dataclass(frozen=True)
class HeadGeometry:
    """Where a face's head is on its canvas, for :meth:`apply`.

    Attributes
    ----------
    centre : (float, float)
        Centre of the head ellipse, canvas pixels.
    radii : (float, float)
        Half width and half height of the head ellipse, pixels.
    pivot : (float, float)
        Point the head rolls and scales about.
    face_width : float
        The face's width in pixels (the unit of the shift).
    depth : float
        Height of the relief in head radii (0: a flat turn, only shifts).
    sway : float
        How far the whole head moves with a turn, in head radii per sin(angle): it
        turns about the neck, behind the face.
    """

    centre: tuple[float, float]
    radii: tuple[float, float]
    pivot: tuple[float, float]
    face_width: float
    depth: float = 0.55
    sway: float = 0.15

    def scaled(self, sx: float, sy: float) -> HeadGeometry:
        """The same geometry on a canvas scaled by (sx, sy)."""
        c, r, v = self.centre, self.radii, self.pivot
        return replace(
            self,
            centre=(c[0] * sx, c[1] * sy),
            radii=(r[0] * sx, r[1] * sy),
            pivot=(v[0] * sx, v[1] * sy),
            face_width=self.face_width * sx,
        )

    def relief(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(z_yaw, z_pitch)`` at points (..., 2): how far each stands out for a turn and for
        a tilt, 1 on the face's front, falling to 0 at the sides, the crown and down the
        neck (module docstring)."""
        a = np.abs(points[..., 0] - self.centre[0]) / self.radii[0]
        b = (points[..., 1] - self.centre[1]) / self.radii[1]
        v = np.where(b < 0, _fall(-b, CROWN, 1.0), _fall(b, CHIN, NECK))
        # Below the chin the relief narrows to the front of the neck: the neck twists under
        # the chin and its sides stay upright over the shoulders.
        u = np.minimum(np.maximum((b - NARROW[0]) / (NARROW[1] - NARROW[0]), 0.0), 1.0)
        u = u * u * (3.0 - 2.0 * u)
        width = 1.0 - (1.0 - NECK_WIDTH) * u
        return _fall(a / width, PLATEAU * (1.0 - u), 1.0) * v, _fall(a / width, SIDES, 1.0) * v

    def dome(self, points: np.ndarray) -> np.ndarray:
        """The relief of a turn at points (..., 2) (:meth:`relief`'s first half)."""
        return self.relief(points)[0]

    def apply(self, points, pose: Pose, extra_depth=0.0, relief=None) -> np.ndarray:
        """Points (..., 2) moved by the head pose (see the module docstring).

        ``extra_depth`` (scalar or broadcastable to points[..., 0]) raises parts
        above the relief (a nose), so they move further in a turn. ``relief`` is
        :meth:`relief` of ``points`` when the caller has it already (points that do
        not move between frames: it depends on the points alone).
        """
        pts = np.asarray(points, float)
        if pose.is_neutral():
            return pts
        out = pts.copy()
        if pose.yaw or pose.pitch:
            yaw, pitch = math.radians(pose.yaw), math.radians(pose.pitch)
            sy, sp = math.sin(yaw), math.sin(pitch)
            # The Jacobian determinant is at least 1 - depth SLOPE |(sy, sp)| over the head:
            # a turn and a tilt together are kept to MIN_DET.
            n = self.depth * math.hypot(SLOPE_YAW * sy, SLOPE_PITCH * sp)
            if n > 1.0 - MIN_DET:
                k = (1.0 - MIN_DET) / n
                sy, sp = sy * k, sp * k
                yaw, pitch = math.asin(sy), math.asin(sp)
            zy, zp = self.relief(pts) if relief is None else relief
            out[..., 0] += self.radii[0] * sy * ((zy + extra_depth) * self.depth + self.sway)
            out[..., 0] += (pts[..., 0] - self.centre[0]) * (math.cos(yaw) - 1.0) * zy
            out[..., 1] += self.radii[1] * sp * ((zp + extra_depth) * self.depth + self.sway)
            out[..., 1] += (pts[..., 1] - self.centre[1]) * (math.cos(pitch) - 1.0) * zp
        a = math.radians(pose.roll)
        ca, sa = math.cos(a) * pose.scale, math.sin(a) * pose.scale
        px, py = self.pivot
        dx, dy = out[..., 0] - px, out[..., 1] - py
        res = np.empty_like(out)
        res[..., 0] = px + ca * dx - sa * dy + pose.x * self.face_width
        res[..., 1] = py + sa * dx + ca * dy + pose.y * self.face_width
        return res

    def rigid(self, points, pose: Pose) -> np.ndarray:
        """Points moved by the roll, scale and shift only (no turn): parts attached to the skull."""
        return self.apply(points, replace(pose, yaw=0.0, pitch=0.0))
