"""Head motion of the faces: the stream's head pose, smoothed and limited, as a 2.5-D map of the plane.

Pure numpy; time is passed in. Both faces use it: the cartoon moves its head
parts (not its neck and shoulders) and the morph face moves the nodes of its
grid (not the picture frame), so the same pose looks the same on both.

The map of a head point ``p`` (canvas pixels, x right, y down) for a pose::

    a, b  = (p - centre) / (rx, ry)              # the head ellipse is a = b = 1
    h     = max(0, 1 - a**2 - b**2) + extra      # depth of a dome over the head
    p    += (rx sin(yaw), ry sin(pitch)) * (depth * h + sway)
    p     = pivot + scale R(roll) (p - pivot) + shift * face_width

The dome makes a yaw a 2.5-D turn: the middle of the face (deep) moves
furthest towards the turn, the outline (no depth) stays, so the far side
narrows and the near side widens; pitch does the same vertically; ``sway``
moves the whole head a little with the turn, as a head turning about the neck
does. The map's Jacobian determinant over the head is ``1 - 2 depth (sin(yaw) a
+ sin(pitch) b)``; a turn and a tilt together are scaled back so that it stays
above ``MIN_DET`` (no fold, the far side narrowed at most to a quarter). Roll is clockwise on screen for a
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
        Height of the dome in head radii (0: a flat turn, only shifts).
    sway : float
        How far the whole head moves with a turn, in head radii per sin(angle): it
        turns about the neck, behind the face.
    """

    centre: tuple[float, float]
    radii: tuple[float, float]
    pivot: tuple[float, float]
    face_width: float
    depth: float = 0.85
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

    def dome(self, points: np.ndarray) -> np.ndarray:
        """Depth of the dome at points (..., 2): 1 at the centre, 0 on and outside the ellipse."""
        a = (points[..., 0] - self.centre[0]) / self.radii[0]
        b = (points[..., 1] - self.centre[1]) / self.radii[1]
        return np.clip(1.0 - a * a - b * b, 0.0, 1.0)

    def apply(self, points, pose: Pose, extra_depth=0.0) -> np.ndarray:
        """Points (..., 2) moved by the head pose (see the module docstring).

        ``extra_depth`` (scalar or broadcastable to points[..., 0]) raises parts
        above the dome (a nose), so they move further in a turn.
        """
        pts = np.asarray(points, float)
        if pose.is_neutral():
            return pts
        out = pts.copy()
        if pose.yaw or pose.pitch:
            sy, sp = math.sin(math.radians(pose.yaw)), math.sin(math.radians(pose.pitch))
            # The dome map's Jacobian determinant is 1 - 2 depth (sy a + sp b) >= 1 - 2 depth
            # |(sy, sp)| over the head: a turn and a tilt together are kept to MIN_DET.
            n = 2.0 * self.depth * math.hypot(sy, sp)
            if n > 1.0 - MIN_DET:
                sy, sp = sy * (1.0 - MIN_DET) / n, sp * (1.0 - MIN_DET) / n
            h = (self.dome(pts) + extra_depth) * self.depth + self.sway
            out[..., 0] += self.radii[0] * sy * h
            out[..., 1] += self.radii[1] * sp * h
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
