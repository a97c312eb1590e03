"""A 3-D model of the performer's beads: an average head fitted to the calibration frame.

Frames and units
----------------
The *head frame* is the camera frame at calibration: x to the image right, y
down, z away from the camera (into the scene), millimetres, origin at the
camera centre. It is right-handed (x cross y = z). The model's bead points are
where the beads were at calibration, so the calibration pose is the identity
and every later pose is the rigid motion since calibration.

The average head
----------------
:data:`AVERAGE_FACE` holds surface points of a mean adult face, in mm,
frontal, in image axes (x to the image right, y down) with depth positive away
from the camera. The numbers are read off the canonical face mesh of Google's
MediaPipe face geometry module (a mean face, published with its landmark
positions in centimetres; MediaPipe is under the Apache License 2.0), rounded
to 0.1 mm, left half only (the face is taken as symmetric): measurements of an
average face used as data, not code. :data:`AVERAGE_SITES` are the 14 bead sites of the layout
on that face (design.md: forehead above each brow, three points along each
brow, the cheekbones, the mouth corners, the top and bottom lip).

Fitting
-------
:func:`fit_average` maps the calibration frame's bead positions onto the
sites by a least-squares similarity (scale in mm per px, roll, shift), reads
each bead's depth and surface normal off the average face (thin-plate spline
through the surface points) at the bead's mapped position, and puts the bead on
its calibration ray at that depth, the face's distance coming from the
similarity's scale (an average-sized face). :mod:`tracker_server.vision.model_refinement`
then corrects the depths from head motion.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from protocol.layout import EXPRESSION, N_MARKERS, REFERENCE

REF = np.array(REFERENCE)
EXPR = np.array(EXPRESSION)

# (x, y, depth) mm of the average face's left half and midline (image axes, depth away
# from the camera; the nose tip is nearest). Eye sockets are left out: no bead sits there
# and their hollows would only bend the interpolated surface.
_HALF_FACE = np.array(
    [
        # midline: forehead, glabella, nasal bridge, nose tip, lips, chin
        [0.0, -82.6, -44.8],
        [0.0, -65.5, -50.3],
        [0.0, -48.9, -53.9],
        [0.0, -40.2, -52.8],
        [0.0, -24.7, -57.9],
        [0.0, -3.7, -72.4],
        [0.0, 4.6, -75.9],
        [0.0, 11.3, -74.8],
        [0.0, 34.1, -59.8],
        [0.0, 37.1, -58.6],
        [0.0, 45.4, -54.0],
        [0.0, 53.7, -55.4],
        [0.0, 61.5, -50.7],
        [0.0, 94.0, -42.6],
        # forehead
        [-35.2, -80.1, -37.3],
        [-18.9, -82.4, -42.7],
        [-30.6, -65.7, -45.3],
        [-16.2, -66.0, -49.2],
        [-45.4, -63.2, -36.8],
        [-51.3, -74.9, -26.6],
        # brows (upper and lower edge, outer to inner)
        [-57.2, -42.5, -28.3],
        [-49.9, -48.0, -37.5],
        [-39.9, -51.1, -44.7],
        [-27.6, -51.0, -50.2],
        [-14.0, -50.1, -53.2],
        [-52.5, -38.8, -33.6],
        [-45.9, -43.0, -40.5],
        [-37.3, -45.1, -45.5],
        [-26.4, -45.2, -49.2],
        [-12.2, -41.4, -51.1],
        # cheekbones and cheeks
        [-64.7, -9.4, -16.9],
        [-52.6, -9.5, -29.7],
        [-44.3, -7.2, -35.2],
        [-33.0, -8.6, -38.7],
        [-63.4, 5.3, -18.8],
        [-47.7, 7.0, -35.3],
        [-33.3, -1.0, -41.1],
        [-28.4, 7.2, -44.3],
        [-62.3, 19.4, -16.6],
        # mouth, lips and chin
        [-24.6, 43.4, -42.8],
        [-23.7, 31.1, -48.7],
        [-31.0, 43.5, -41.0],
        [-26.5, 50.0, -41.9],
        [-21.7, 54.4, -44.6],
        [-14.3, 35.0, -55.0],
        [-7.1, 33.3, -58.8],
        [-7.0, 52.9, -54.5],
        [-22.7, 74.3, -43.9],
        [-12.9, 93.0, -40.9],
        [-32.1, 85.3, -28.0],
    ]
)


def _mirror(half):
    side = half[half[:, 0] < 0] * (-1.0, 1.0, 1.0)
    return np.concatenate([half, side])


AVERAGE_FACE = _mirror(_HALF_FACE)
AVERAGE_FACE.setflags(write=False)

# The 14 bead sites of the layout on the average face, (x, y) mm, layout order.
AVERAGE_SITES = np.array(
    [
        [-28.0, -66.0],
        [28.0, -66.0],  # m0 m1 forehead above the brows
        [-49.0, -43.0],
        [-33.0, -48.0],
        [-16.0, -46.0],  # m2 m3 m4 left brow outer..inner
        [16.0, -46.0],
        [33.0, -48.0],
        [49.0, -43.0],  # m5 m6 m7 right brow inner..outer
        [-46.0, 0.0],
        [46.0, 0.0],  # m8 m9 cheekbones
        [-25.0, 43.0],
        [25.0, 43.0],  # m10 m11 mouth corners
        [0.0, 36.0],
        [0.0, 52.0],  # m12 m13 top, bottom lip
    ]
)
AVERAGE_SITES.setflags(write=False)


class _Surface:
    """Depth of the average face at (x, y) mm: a thin-plate spline through AVERAGE_FACE.

    ``z(p) = sum_i w_i U(|p - p_i|) + a0 + a1 x + a2 y`` with ``U(r) = r^2 log r``, the
    weights solved once (with a little smoothing, 1 mm^2) from the surface points.
    """

    _fit = None

    @staticmethod
    def _kernel(d2):
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(d2 > 0, 0.5 * d2 * np.log(d2), 0.0)

    @classmethod
    def _weights(cls):
        if cls._fit is None:
            P = AVERAGE_FACE[:, :2]
            n = len(P)
            K = cls._kernel(((P[:, None] - P[None]) ** 2).sum(-1)) + 1.0 * np.eye(n)
            Q = np.concatenate([np.ones((n, 1)), P], axis=1)
            A = np.block([[K, Q], [Q.T, np.zeros((3, 3))]])
            b = np.concatenate([AVERAGE_FACE[:, 2], np.zeros(3)])
            cls._fit = (P, np.linalg.solve(A, b))
        return cls._fit

    @classmethod
    def depth(cls, xy):
        P, w = cls._weights()
        xy = np.asarray(xy, float)
        U = cls._kernel(((xy[:, None] - P[None]) ** 2).sum(-1))
        return U @ w[:-3] + w[-3] + xy @ w[-2:]

    @classmethod
    def depth_and_normal(cls, xy):
        xy = np.asarray(xy, float)
        h = 2.0
        q = np.concatenate([xy, xy + (h, 0), xy - (h, 0), xy + (0, h), xy - (0, h)])
        z = cls.depth(q).reshape(5, len(xy))
        dzdx = (z[1] - z[2]) / (2 * h)
        dzdy = (z[3] - z[4]) / (2 * h)
        # the surface depth - z(x, y) = 0 has gradient (-dz/dx, -dz/dy, 1); outwards is -z
        n = np.stack([dzdx, dzdy, -np.ones_like(dzdx)], axis=1)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return z[0], n


def average_depths(xy):
    """Depth (n,) mm and outward unit normals (n, 3) of the average face at ``xy`` (n, 2) mm."""
    return _Surface.depth_and_normal(xy)


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics: focal lengths and principal point in px, distortion as OpenCV's.

    Attributes
    ----------
    fx, fy, cx, cy : float
    distortion : tuple of float
        OpenCV ``(k1, k2, p1, p2[, k3...])``; empty for none.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple = ()

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def default(cls, size) -> Camera:
        """A typical webcam for an image of ``size`` (w, h): focal length = image width
        (about 53 degrees horizontal field of view), principal point at the centre."""
        w, h = size
        return cls(float(w), float(w), (w - 1) / 2.0, (h - 1) / 2.0)

    def for_size(self, size, calibrated_size=None) -> Camera:
        """These intrinsics for an image of ``size``, scaled from ``calibrated_size`` if given."""
        if calibrated_size is None or tuple(calibrated_size) == tuple(size):
            return self
        sx = size[0] / calibrated_size[0]
        sy = size[1] / calibrated_size[1]
        return replace(
            self,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
        )

    def undistort(self, points) -> np.ndarray:
        """Image points (n, 2) as an ideal pinhole camera with these fx, fy, cx, cy sees them."""
        p = np.asarray(points, float)
        if not self.distortion:
            return p
        import cv2

        ok = np.isfinite(p).all(axis=1)
        out = p.copy()
        if ok.any():
            out[ok] = cv2.undistortPoints(
                p[ok].reshape(-1, 1, 2), self.K, np.array(self.distortion), P=self.K
            ).reshape(-1, 2)
        return out

    def rays(self, points) -> np.ndarray:
        """Unit-depth rays (n, 3) (z = 1) through undistorted image points (n, 2)."""
        p = np.asarray(points, float)
        return np.stack(
            [(p[:, 0] - self.cx) / self.fx, (p[:, 1] - self.cy) / self.fy, np.ones(len(p))], axis=1
        )

    def project(self, X) -> np.ndarray:
        """Ideal (undistorted) image points (n, 2) of camera-frame points (n, 3)."""
        X = np.asarray(X, float)
        return np.stack(
            [self.fx * X[:, 0] / X[:, 2] + self.cx, self.fy * X[:, 1] / X[:, 2] + self.cy], axis=1
        )


@dataclass
class HeadModel:
    """The performer's 14 beads in 3-D (head frame = calibration camera frame, mm).

    Attributes
    ----------
    camera : Camera
    centre : ndarray, shape (3,)
        The face centre: centroid of the four reference beads (derived).
    points : ndarray, shape (14, 3)
        Bead positions at calibration; each lies on its calibration ray.
    normals : ndarray, shape (14, 3)
        Outward skin normals at the beads (the plane an expression bead slides in).
    rays : ndarray, shape (14, 3)
        Calibration rays (z = 1): ``points[i] = rays[i] * depth[i]``.
    mm_per_px : float
        Size of a calibration pixel at the face's distance.
    refined : bool
        Whether the reference depths have been refined from head motion.
    average_depth : ndarray, shape (14,), or None
        The average head's depths, mm (the refinement's prior); None in a model not
        made by :func:`fit_average`.
    image_points : ndarray, shape (14, 2), or None
        The calibration's undistorted bead positions (x, y), px; None likewise.
    calibrated_camera : bool
        The intrinsics were measured (the refinement leaves the focal length alone).
    """

    camera: Camera
    points: np.ndarray
    normals: np.ndarray
    rays: np.ndarray
    mm_per_px: float
    refined: bool = False
    average_depth: np.ndarray | None = None
    image_points: np.ndarray | None = None
    calibrated_camera: bool = False

    @property
    def depth(self) -> np.ndarray:
        return self.points[:, 2]

    def __post_init__(self):
        # the face centre (centroid of the four reference beads) and the beads relative to
        # it, with the normals below them: what every frame's rectification turns
        self.centre = self.points[REF].mean(axis=0)
        self.turned = np.concatenate([self.points - self.centre, self.normals])

    def with_depths(self, depth, refined=True) -> HeadModel:
        d = np.asarray(depth, float)
        return replace(self, points=self.rays * d[:, None], refined=refined)

    def fitted(self) -> tuple[np.ndarray, np.ndarray]:
        """``(image_points, average_depth)`` of a model made by :func:`fit_average`.

        Raises
        ------
        ValueError
            For a model built without them (refining it needs both).
        """
        if self.image_points is None or self.average_depth is None:
            raise ValueError(
                "this head model has no calibration points and average depths: "
                "make it with fit_average to refine it"
            )
        return self.image_points, self.average_depth

    def with_focal_scale(self, s) -> HeadModel:
        """The same beads seen by a camera whose focal length is ``s`` times this one's: the
        rays change, and the depths scale by ``s`` (the face keeps its size in mm)."""
        image_points, average_depth = self.fitted()
        cam = replace(self.camera, fx=self.camera.fx * s, fy=self.camera.fy * s)
        rays = cam.rays(image_points)
        return replace(
            self,
            camera=cam,
            rays=rays,
            points=rays * (self.depth * s)[:, None],
            mm_per_px=self.mm_per_px,
            average_depth=average_depth * s,
        )


def fit_average(neutral, camera: Camera, calibrated: bool = False) -> HeadModel:
    """Fit the average head to the calibration frame.

    Parameters
    ----------
    neutral : ndarray, shape (14, 2)
        Calibration bead positions, image px (x, y).
    camera : Camera
    calibrated : bool
        The intrinsics were measured (the refinement leaves the focal length alone).

    Returns
    -------
    HeadModel

    Raises
    ------
    ValueError
        Positions that are not finite or collapse to a point.
    """
    p = camera.undistort(np.asarray(neutral, float))
    if p.shape != (N_MARKERS, 2) or not np.isfinite(p).all():
        raise ValueError("the calibration needs all 14 bead positions to fit a head model")
    s = AVERAGE_SITES
    pc, sc = p - p.mean(axis=0), s - s.mean(axis=0)
    # least-squares similarity px -> mm (complex-number form: site = a * px + b)
    zp = pc[:, 0] + 1j * pc[:, 1]
    zs = sc[:, 0] + 1j * sc[:, 1]
    den = float(np.vdot(zp, zp).real)
    if den <= 1e-9:
        raise ValueError("calibration bead positions collapse to a point")
    a = np.vdot(zp, zs) / den
    mm_per_px = abs(a)
    mapped = a * zp + complex(*s.mean(axis=0))
    xy = np.stack([mapped.real, mapped.imag], axis=1)
    dz, n = average_depths(xy)
    # the normals are in the average face's axes; turn them by the calibration roll
    roll = -np.angle(a)
    c, si = np.cos(roll), np.sin(roll)
    n = np.stack([c * n[:, 0] - si * n[:, 1], si * n[:, 0] + c * n[:, 1], n[:, 2]], axis=1)
    # distance of the reference beads' mean depth: a pixel spans mm_per_px there
    f = 0.5 * (camera.fx + camera.fy)
    dist = f * mm_per_px
    depth = dist + (dz - dz[REF].mean())
    rays = camera.rays(p)
    return HeadModel(
        camera, rays * depth[:, None], n, rays, mm_per_px, False, depth.copy(), p.copy(), calibrated
    )
