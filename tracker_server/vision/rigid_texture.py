"""Rigid skin texture for the head pose: the nose bridge and the skin between the eyes.

The four reference beads lie close to one plane, so a turn or a nod moves them almost
as a shift does, and the cheekbone pair rises with every smile (the cheek raiser) and
the forehead pair with every brow raise (frontalis): from the beads alone a broad smile
reads as a nod. The nose stands 10-35 mm out of the face's plane, over bone and
cartilage that no mimetic muscle moves much, so its texture (the bridge, its sides, the
inner corners of the eye sockets) shifts against the beads by about a pixel per degree
of yaw or pitch at webcam distances. It is found at calibration (Shi-Tomasi corners in
a box the beads place: between the inner brow beads, from just below them down to a
little below the cheekbone line, which keeps the nostril wings and the upper lip out, as
they rise with a smile) and tracked in every frame by pyramidal Lucas-Kanade optical
flow from frame to frame, starting where the last pose puts it (a template from the
calibration frame drifts less but loses the nose as its view changes in a turn). Each point is given a depth from
the average face (:mod:`tracker_server.vision.head_model`), relative to the reference
beads' mean, on its calibration ray.

Points are image (x, y) px throughout.
"""

from __future__ import annotations

import cv2
import numpy as np

from tracker_server.vision.head_model import AVERAGE_SITES, HeadModel, average_depths

# The box, in face widths (the cheekbone beads' distance) about the inner brow beads'
# midpoint: its half width, how far below the inner brows it starts, how far below the
# cheekbone line it ends. The nose's width at the bridge is about a quarter of the
# cheekbone width on adult faces; the nasal tip sits a tenth to a fifth of it below the
# cheekbone line, and the nostril wings lower still.
BOX_HALF_WIDTH = 0.12
BOX_TOP = 0.05
BOX_BOTTOM = 0.1
MAX_POINTS = 12
MIN_POINTS = 4  # fewer: no texture cue (a plain or shaded nose, too small a face)
# Lucas-Kanade: a 15 px window over two pyramid levels follows a face 150-400 px wide
# through the turns tracking follows; a point whose match error is high or that strays
# more than this fraction of the face width from where the pose puts it is not used.
LK_WINDOW = 15
LK_LEVELS = 2
MAX_STRAY = 0.03


class RigidTexture:
    """Rigid texture points found at calibration and tracked against it.

    Parameters
    ----------
    image_bgr : ndarray, shape (h, w, 3), uint8
        The calibration frame.
    neutral : ndarray, shape (14, 2)
        The calibration's bead positions (x, y) px.
    model : HeadModel
        The head model fitted to the calibration (its camera and reference beads).

    Attributes
    ----------
    points : ndarray, shape (n, 3)
        The texture points in the head frame at calibration, mm.
    image_points : ndarray, shape (n, 2)
        Their calibration positions, px.
    usable : bool
        Enough texture was found (at least :data:`MIN_POINTS`).
    """

    def __init__(self, image_bgr: np.ndarray, neutral: np.ndarray, model: HeadModel):
        h, w = image_bgr.shape[:2]
        neutral = np.asarray(neutral, float)
        fw = float(np.linalg.norm(neutral[8] - neutral[9]))
        self.face_width = fw
        cx = 0.5 * (neutral[4, 0] + neutral[5, 0])
        y0 = 0.5 * (neutral[4, 1] + neutral[5, 1]) + BOX_TOP * fw
        y1 = 0.5 * (neutral[8, 1] + neutral[9, 1]) + BOX_BOTTOM * fw
        x0, x1 = cx - BOX_HALF_WIDTH * fw, cx + BOX_HALF_WIDTH * fw
        # the template: the box grown by the LK window and the turns it should follow
        m = int(LK_WINDOW * (1 << LK_LEVELS) // 2 + 0.15 * fw)
        self.origin = (max(0, int(x0) - m), max(0, int(y0) - m))
        self._end = (min(w, int(x1) + m + 1), min(h, int(y1) + m + 1))
        self.margin = m
        gray = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY)
        ox, oy = self.origin
        ex, ey = self._end
        self.template = np.ascontiguousarray(gray[oy:ey, ox:ex])
        mask = np.zeros_like(self.template)
        bx0, by0 = max(0, int(x0) - ox), max(0, int(y0) - oy)
        bx1, by1 = max(0, int(x1) - ox), max(0, int(y1) - oy)
        mask[by0:by1, bx0:bx1] = 255
        pts = None
        if mask.any() and self.template.size:
            pts = cv2.goodFeaturesToTrack(
                self.template, MAX_POINTS, 0.01, max(2.0, 0.04 * fw), mask=mask, blockSize=7
            )
        p = np.zeros((0, 2)) if pts is None else pts.reshape(-1, 2).astype(float) + self.origin
        self.image_points = p
        self.usable = len(p) >= MIN_POINTS
        self.points = self._depths(p, neutral, model)
        self.last = p.astype(np.float32).copy()
        self.alive = np.ones(len(p), bool)
        self._prev, self._prev_origin = self.template, self.origin
        self._criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)

    @staticmethod
    def _depths(p, neutral, model):
        """Head-frame points (n, 3) of image points ``p`` (n, 2) on the average face."""
        if not len(p):
            return np.zeros((0, 3))
        cam = model.camera
        und = cam.undistort(neutral)
        s = AVERAGE_SITES
        zc, sc = und - und.mean(axis=0), s - s.mean(axis=0)
        zp = zc[:, 0] + 1j * zc[:, 1]
        zs = sc[:, 0] + 1j * sc[:, 1]
        a = np.vdot(zp, zs) / float(np.vdot(zp, zp).real)  # px -> mm similarity

        def mm(q):
            z = a * ((q[:, 0] - und[:, 0].mean()) + 1j * (q[:, 1] - und[:, 1].mean())) + complex(
                *s.mean(axis=0)
            )
            return np.stack([z.real, z.imag], axis=1)

        ref = [0, 1, 8, 9]
        dz = average_depths(mm(cam.undistort(p)))[0]
        dz_ref = average_depths(mm(und[ref]))[0].mean()
        # the model's reference beads' mean depth, the texture in front of it as on the average face
        depth = float(model.points[ref, 2].mean()) + (dz - dz_ref)
        return cam.rays(cam.undistort(p)) * depth[:, None]

    def area(self, guess: np.ndarray) -> tuple[int, int, int, int]:
        """The image rectangle (x0, y0, x1, y1) px that :meth:`track` reads for ``guess``."""
        th, tw = self.template.shape
        shift = np.round((np.asarray(guess, float) - self.image_points).mean(axis=0))
        x0, y0 = int(self.origin[0] + shift[0]), int(self.origin[1] + shift[1])
        return x0, y0, x0 + tw, y0 + th

    def track(self, image_bgr: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Texture points in ``image_bgr`` (h, w, 3), starting from ``guess`` (n, 2) px
        (where the last pose puts them), matched against the last frame's view of them.
        Returns ``(points (n, 2), found (n,) bool)``; a point once lost stays lost until
        the next calibration."""
        n = len(self.image_points)
        g = np.asarray(guess, np.float32)
        if not n or not self.alive.any():
            return g.astype(float), np.zeros(n, bool)
        h, w = image_bgr.shape[:2]
        th, tw = self.template.shape
        x0, y0, _, _ = self.area(g)
        x0, y0 = min(max(x0, 0), w - tw), min(max(y0, 0), h - th)
        if x0 < 0 or y0 < 0:
            return g.astype(float), np.zeros(n, bool)
        crop = cv2.cvtColor(image_bgr[y0 : y0 + th, x0 : x0 + tw], cv2.COLOR_BGR2GRAY)
        # the last view and this frame's crop are matched in their own coordinates (optical
        # flow compares images of one size): the flow is the points' image motion
        px0, py0 = self._prev_origin
        prev = (self.last - np.array([px0, py0], np.float32)).reshape(-1, 1, 2)
        start = (g - np.array([x0, y0], np.float32)).reshape(-1, 1, 2)
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(
            self._prev,
            crop,
            prev,
            start,
            winSize=(LK_WINDOW, LK_WINDOW),
            maxLevel=LK_LEVELS,
            criteria=self._criteria,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
        )
        out = nxt.reshape(-1, 2).astype(float) + (x0, y0)
        found = self.alive & (st.ravel() == 1) & np.isfinite(out).all(axis=1)
        found &= np.hypot(*(out - g).T) <= MAX_STRAY * self.face_width + 1.0
        self.alive = found
        self.last = np.where(found[:, None], out, g).astype(np.float32)
        self._prev, self._prev_origin = crop, (x0, y0)
        return out, found
