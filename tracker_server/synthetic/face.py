"""The synthetic performer's 3-D head, its beads and the pinhole camera.

Pure geometry, no pixels. Units are millimetres in the *head frame*: x to the
image right, y down, z away from the camera (into the head), origin at the
head's rotation centre (the middle of the head). At the calibration pose the
head frame is parallel to the camera frame (x right, y down, z forward into
the scene), so a frontal face looks along -z.

The head is a bumped ellipsoid, the implicit surface

    F(p) = (x/a)^2 + (y/b)^2 + (z/c)^2 - 1 - beta(x, y) = 0,

where ``beta`` is a sum of Gaussians that push the nose, the cheekbones, the
brow ridges and the mouth forward. The face is therefore not flat: the beads
sit at depths that differ by more than 20 mm, so out-of-plane rotation moves
them the way a real face does (parallax), and no homography removes it exactly.

Beads are spheres resting on the skin: a bead's centre is its skin point plus
its radius along the outward surface normal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.layout import EXPRESSION, N_MARKERS, REFERENCE

# Head ellipsoid semi-axes, mm (half width, half height, half depth).
HEAD_A, HEAD_B, HEAD_C = 80.0, 105.0, 95.0

# Bumps of beta: (x0, y0, sigma_x, sigma_y, amplitude). Amplitude 0.1 moves the
# front surface forward by roughly c * 0.1 / 2 = 5 mm where the face faces the camera.
_BUMPS = np.array(
    [
        (0.0, 4.0, 7.0, 17.0, 0.30),  # nose
        (0.0, 22.0, 9.0, 5.0, 0.10),  # nose tip / nostril wings
        (-44.0, 8.0, 15.0, 12.0, 0.02),  # left cheekbone
        (44.0, 8.0, 15.0, 12.0, 0.02),  # right cheekbone
        (0.0, 50.0, 24.0, 14.0, 0.30),  # mouth / muzzle
        # the forehead: an ellipsoid this tall curves back above the brows far more than a
        # head does; this bump brings the forehead forward so that, as on measured faces
        # (head_model.AVERAGE_FACE), the forehead beads sit about 10 mm nearer the camera
        # than the cheekbone beads, and the lips 15-20 mm in front of the face's plane
        (0.0, -64.0, 34.0, 16.0, 0.50),
        (-28.0, -32.0, 18.0, 6.0, 0.05),  # left brow ridge
        (28.0, -32.0, 18.0, 6.0, 0.05),  # right brow ridge
        (0.0, 78.0, 16.0, 9.0, 0.06),  # chin
    ]
)

# Neutral skin points of the 14 beads (x, y) in mm, layout order (design.md).
BEAD_SKIN_XY = np.array(
    [
        [-28.0, -64.0],
        [28.0, -64.0],  # m0 m1 forehead
        [-48.0, -33.0],
        [-32.0, -37.0],
        [-16.0, -33.0],  # m2 m3 m4 left brow outer..inner
        [16.0, -33.0],
        [32.0, -37.0],
        [48.0, -33.0],  # m5 m6 m7 right brow inner..outer
        [-46.0, 10.0],
        [46.0, 10.0],  # m8 m9 cheekbones
        [-25.0, 50.0],
        [25.0, 50.0],  # m10 m11 mouth corners
        [0.0, 42.0],
        [0.0, 58.0],  # m12 m13 top, bottom lip
    ]
)

EXPRESSION_BEAD_RADIUS = 3.0  # mm
REFERENCE_BEAD_RADIUS = 4.8  # mm (1.6x): the reference beads are larger
BEAD_RADII = np.full(N_MARKERS, EXPRESSION_BEAD_RADIUS)
BEAD_RADII[list(REFERENCE)] = REFERENCE_BEAD_RADIUS

# Direction *towards* the key light in camera coordinates (up-left, in front).
LIGHT_DIR = np.array([-0.35, -0.5, -1.0]) / np.linalg.norm([-0.35, -0.5, -1.0])


_BX0, _BY0, _BSX, _BSY, _BAMP = (_BUMPS[:, k] for k in range(5))


def beta_and_grad(x, y):
    """Bump field and its gradient: ``(beta, d beta/dx, d beta/dy)``, each of the shape of ``x``."""
    x = np.asarray(x, float)[..., None]
    y = np.asarray(y, float)[..., None]
    ux = (x - _BX0) / _BSX
    uy = (y - _BY0) / _BSY
    e = _BAMP * np.exp(-0.5 * (ux * ux + uy * uy))
    return e.sum(-1), -(e * (ux / _BSX)).sum(-1), -(e * (uy / _BSY)).sum(-1)


def beta(x, y):
    """Bump field; arrays of any (equal) shape."""
    x = np.asarray(x, float)[..., None]
    y = np.asarray(y, float)[..., None]
    return (_BAMP * np.exp(-0.5 * (((x - _BX0) / _BSX) ** 2 + ((y - _BY0) / _BSY) ** 2))).sum(-1)


def front_z(x, y):
    """z of the front (camera-facing) skin surface at head-frame ``(x, y)``; NaN off the head."""
    q = 1.0 + beta(x, y) - (np.asarray(x, float) / HEAD_A) ** 2 - (np.asarray(y, float) / HEAD_B) ** 2
    with np.errstate(invalid="ignore"):
        return -HEAD_C * np.sqrt(q)


def surface_normal(p):
    """Outward unit normals of the implicit surface at points ``p``, shape (..., 3)."""
    p = np.asarray(p, float)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    _, bx, by = beta_and_grad(x, y)
    g = np.stack([2 * x / HEAD_A**2 - bx, 2 * y / HEAD_B**2 - by, 2 * z / HEAD_C**2], axis=-1)
    return g / np.linalg.norm(g, axis=-1, keepdims=True)


def skin_points(xy):
    """3-D front-surface points for head-frame ``(x, y)``, shape (..., 2) -> (..., 3)."""
    xy = np.asarray(xy, float)
    return np.concatenate([xy, front_z(xy[..., 0], xy[..., 1])[..., None]], axis=-1)


def bead_centres(xy, radii):
    """Bead centres for skin points ``xy`` (n, 2) and radii (n,): skin + radius * normal."""
    xy = np.asarray(xy, float)
    x, y = xy[..., 0], xy[..., 1]
    bt, bx, by = beta_and_grad(x, y)
    with np.errstate(invalid="ignore"):
        z = -HEAD_C * np.sqrt(1.0 + bt - (x / HEAD_A) ** 2 - (y / HEAD_B) ** 2)
    g = np.stack([2 * x / HEAD_A**2 - bx, 2 * y / HEAD_B**2 - by, 2 * z / HEAD_C**2], axis=-1)
    g /= np.linalg.norm(g, axis=-1, keepdims=True)
    return np.stack([x, y, z], axis=-1) + np.asarray(radii, float)[..., None] * g


def rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Rotation (3, 3) from the head frame to the camera frame, angles in degrees.

    Conventions (all relative to the frontal calibration pose):
    positive yaw turns the nose towards the image right, positive pitch tilts
    the nose down, positive roll turns the face clockwise on screen (image x
    towards image y). ``R = Rz(roll) @ Rx(pitch) @ Ry(-yaw)``: yaw is applied
    first, about the head's vertical axis.
    """
    y, p, r = (math.radians(v) for v in (yaw, pitch, roll))
    cy, sy = math.cos(-y), math.sin(-y)
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    cp, sp = math.cos(p), math.sin(p)
    rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    cr, sr = math.cos(r), math.sin(r)
    rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    return rz @ rx @ ry


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: focal length ``f`` px, principal point ``(cx, cy)`` px, image ``size`` (w, h)."""

    f: float
    cx: float
    cy: float
    size: tuple[int, int]

    def project(self, p_cam):
        """Image ``(x, y)`` of camera-frame points, shape (..., 3) -> (..., 2)."""
        p = np.asarray(p_cam, float)
        return np.stack(
            [self.f * p[..., 0] / p[..., 2] + self.cx, self.f * p[..., 1] / p[..., 2] + self.cy], axis=-1
        )


@dataclass(frozen=True)
class Pose:
    """Rigid head pose: ``R`` (3, 3) head->camera and translation ``t`` (3,) mm."""

    R: np.ndarray
    t: np.ndarray

    def to_camera(self, p):
        return np.asarray(p, float) @ self.R.T + self.t


def pose_from_motion(
    camera: Camera,
    distance: float,
    yaw=0.0,
    pitch=0.0,
    roll=0.0,
    dx=0.0,
    dy=0.0,
    scale=1.0,
    anchor=(0.0, 0.0, 0.0),
) -> Pose:
    """The pose that rotates the head and puts its ``anchor`` point where the motion says.

    In the calibration pose the head centre (head-frame origin) sits on the
    optical axis at ``distance`` mm, unrotated. For the motion, the head is
    rotated by ``rotation(yaw, pitch, roll)`` and translated so that
    ``anchor`` (a head-frame point, mm) appears shifted by ``(dx, dy)`` px from
    its calibration image position, at ``1 / scale`` of its calibration depth
    (apparent size is inversely proportional to depth).
    """
    a = np.asarray(anchor, float)
    z0 = distance + a[2]
    u0 = camera.f * a[0] / z0 + camera.cx
    v0 = camera.f * a[1] / z0 + camera.cy
    z = z0 / scale
    want = np.array([(u0 + dx - camera.cx) * z / camera.f, (v0 + dy - camera.cy) * z / camera.f, z])
    R = rotation(yaw, pitch, roll)
    return Pose(R, want - R @ a)


def solve_skin_xy(camera: Camera, pose: Pose, targets, start_xy, radii, iterations: int = 8):
    """Skin points whose bead centres project onto ``targets`` under ``pose``.

    The bead slides on the skin (its own local surface frame), so a wanted
    image displacement becomes a displacement on the face surface. Newton's
    method in the two skin coordinates with a central-difference Jacobian.

    Parameters
    ----------
    targets : array_like, shape (n, 2)
        Wanted image ``(x, y)`` of the bead centres, px.
    start_xy : array_like, shape (n, 2)
        Initial skin ``(x, y)`` mm (the neutral skin points).
    radii : array_like, shape (n,)
        Bead radii, mm.

    Returns
    -------
    ndarray, shape (n, 2)
        Skin ``(x, y)`` mm. Residuals are below 1e-6 px for targets on the face.
    """
    targets = np.asarray(targets, float)
    xy = np.array(start_xy, float)
    radii = np.asarray(radii, float)
    n = len(xy)
    h = 1e-4
    offsets = np.array([[0.0, 0.0], [h, 0.0], [0.0, h]])
    r3 = np.tile(radii, 3)
    for _ in range(iterations):
        # One vectorised evaluation per iteration: the points and their two forward steps.
        q = (xy[None] + offsets[:, None]).reshape(-1, 2)
        img = camera.project(pose.to_camera(bead_centres(q, r3))).reshape(3, n, 2)
        r = img[0] - targets
        if np.max(np.abs(r)) < 1e-6:
            break
        J = np.stack([(img[1] - img[0]) / h, (img[2] - img[0]) / h], axis=-1)  # (n, 2 img, 2 skin)
        xy = xy - np.linalg.solve(J, r[..., None])[..., 0]
    return xy


def ray_hits(camera: Camera, pose: Pose, u, v, newton: int = 1):
    """Intersect the camera rays through pixels ``(u, v)`` with the head.

    Returns
    -------
    hit_xyz : ndarray, shape (..., 3)
        Head-frame surface point where the ray enters the head; where the ray
        misses, the point of the ellipsoid's closest approach (continuous
        across the silhouette so interpolated texture maps stay smooth).
    inside : ndarray, shape (...)
        ``1 - (scaled distance of the ray from the head centre)``: positive
        where the ray meets the ellipsoid, zero on its silhouette.
    normal : ndarray, shape (..., 3)
        Outward unit surface normal (head frame) at the last Newton iterate,
        accurate enough for shading.
    """
    u = np.asarray(u, float)
    v = np.asarray(v, float)
    R = pose.R
    o = -R.T @ pose.t  # camera centre in the head frame
    # Ray directions R.T @ ((u - cx) / f, (v - cy) / f, 1), for every pixel.
    du, dv = (u - camera.cx) / camera.f, (v - camera.cy) / camera.f
    d = du[..., None] * R[0] + dv[..., None] * R[1] + R[2]
    m = np.array([1 / HEAD_A, 1 / HEAD_B, 1 / HEAD_C])
    mo, md = o * m, d * m
    A = np.sum(md * md, -1)
    B = md @ mo
    C = mo @ mo - 1.0
    qmin = C + 1.0 - B * B / A  # squared scaled distance of the ray from the centre
    inside = qmin < 1.0
    t = np.where(inside, (-B - np.sqrt(np.maximum(B * B - A * C, 0.0))) / A, -B / A)
    grad = None
    for k in range(newton):  # refine onto the bumped surface
        p = o + t[..., None] * d
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        bt, bx, by = beta_and_grad(x, y)
        grad = np.stack([2 * x / HEAD_A**2 - bx, 2 * y / HEAD_B**2 - by, 2 * z / HEAD_C**2], -1)
        if k == newton - 1 and newton > 1:
            break  # keep the last gradient for the normal only
        g = (x / HEAD_A) ** 2 + (y / HEAD_B) ** 2 + (z / HEAD_C) ** 2 - 1.0 - bt
        dg = np.sum(grad * d, -1)
        step = np.where(inside & (np.abs(dg) > 1e-9), g / np.where(dg == 0, 1, dg), 0.0)
        t = t - np.clip(step, -30.0, 30.0)
    hit = o + t[..., None] * d
    if grad is None:
        grad = hit * (m * m)
    normal = grad / np.linalg.norm(grad, axis=-1, keepdims=True)
    return hit, 1.0 - np.sqrt(np.maximum(qmin, 0.0)), normal


class FaceModel:
    """The performer's head: camera, calibration distance and neutral bead geometry.

    Parameters
    ----------
    size : (int, int)
        Image ``(w, h)``; the focal length scales with ``w`` so the framing is
        the same at every size (the head fills about 60 % of the height).
    """

    def __init__(self, size):
        w, h = int(size[0]), int(size[1])
        self.camera = Camera(f=1.25 * w, cx=(w - 1) / 2.0, cy=(h - 1) / 2.0, size=(w, h))
        # Head height 2b mm spans ~58 % of the image height at the calibration distance.
        self.distance = self.camera.f * 2 * HEAD_B / (0.58 * h)
        self.neutral_pose = pose_from_motion(self.camera, self.distance)  # head centre on axis
        self.neutral_xy = BEAD_SKIN_XY.copy()
        self.radii = BEAD_RADII.copy()
        self.neutral_centres = bead_centres(self.neutral_xy, self.radii)  # (14, 3) head frame
        # The face centre that HeadPose x, y and scale describe: the centroid of the
        # four reference bead centres (rigid: reference beads carry no expression).
        self.face_centre = self.neutral_centres[list(REFERENCE)].mean(axis=0)
        self.neutral = self.project_centres(self.neutral_centres, self.neutral_pose)
        self._quad_centre0 = self.neutral[list(REFERENCE)].mean(axis=0)

    def pose(self, yaw=0.0, pitch=0.0, roll=0.0, dx=0.0, dy=0.0, scale=1.0) -> Pose:
        """The rigid pose for a ``HeadPose``-style motion.

        ``(dx, dy)`` is the image shift of the reference quad's centroid (the
        mean of the four projected reference bead centres, what a 2-D tracker
        measures), ``scale`` the inverse depth ratio of the reference beads'
        3-D centroid. The translation starts from :func:`pose_from_motion` with
        that 3-D centroid as anchor and is corrected for perspective (the mean
        of projections is not the projection of the mean) to 1e-9 px.
        """
        pose = pose_from_motion(
            self.camera, self.distance, yaw, pitch, roll, dx, dy, scale, anchor=self.face_centre
        )
        if (yaw, pitch, roll, dx, dy, scale) == (0.0, 0.0, 0.0, 0.0, 0.0, 1.0):
            return self.neutral_pose  # bit-identical calibration frames
        ref = self.neutral_centres[list(REFERENCE)]
        want = self._quad_centre0 + (dx, dy)
        t = pose.t.copy()
        for _ in range(6):
            err = want - self.camera.project(ref @ pose.R.T + t).mean(axis=0)
            if np.max(np.abs(err)) < 1e-10:
                break
            # Moving x, y at fixed depth shifts every projection by f / Z: near-exact steps.
            zc = (self.face_centre @ pose.R.T + t)[2]
            t[:2] += err * zc / self.camera.f
        return Pose(pose.R, t)

    def project_centres(self, centres, pose: Pose):
        return self.camera.project(pose.to_camera(centres))

    def expression_skin_xy(self, displacement_px):
        """Skin points of all beads for frame-0 image displacements ``displacement_px`` (14, 2).

        NaN rows (reference beads) keep their neutral skin points.
        """
        d = np.nan_to_num(np.asarray(displacement_px, float), nan=0.0)
        xy = self.neutral_xy.copy()
        expr = np.asarray(EXPRESSION)
        idx = expr[np.any(d[expr] != 0, axis=1)]
        if len(idx):
            targets = self.neutral[idx] + d[idx]
            # Start from the neutral point moved by the local mm-per-pixel scale.
            mm_per_px = self.neutral_centres[idx, 2:3] + self.distance
            start = self.neutral_xy[idx] + d[idx] * mm_per_px / self.camera.f
            xy[idx] = solve_skin_xy(self.camera, self.neutral_pose, targets, start, self.radii[idx])
        return xy
