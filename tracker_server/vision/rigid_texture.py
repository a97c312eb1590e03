"""The nose as a rigid cue for the head pose: a few patches along it, tracked against calibration.

Why the nose
------------
The four reference beads lie close to one plane, so a nod moves them almost as a
vertical shift does, and the cheekbone pair rises with every smile (the cheek
raiser) and the forehead pair with every brow raise (frontalis): from the beads
alone a broad smile reads as a nod. The nose stands 15-35 mm out of that plane
(the average face: bridge 16 mm, tip 35 mm in front of the reference beads' mean),
over bone and cartilage that no mimetic muscle moves much, so a nod of one degree
shifts it against the beads by about half a pixel on a face 200 px wide.

What is tracked
---------------
Five *anchors* placed from the beads, in face widths (``fw``, the outer brow beads'
distance) across and in fractions of the brow-to-top-lip height down: the bridge,
the middle of the nose and its tip on the midline, and the two sides of the tip
(:data:`ANCHORS`). Skin over a nose has little texture of its own that a corner
detector would find on every face, but a patch a fifth of a face width across holds
the nose's shading, its sides against the cheeks and the nostrils, and
Lucas-Kanade on a patch that size follows it to a fraction of a pixel. Each patch
is matched against its view in the calibration frame (no drift), starting where
it was found in the last frame, and kept only when matching back from this frame
lands where it started (forward-backward check) and it is where the last pose
puts it, give or take what a head moves between frames. Glasses change nothing:
their bridge and rims move with the head too.

Each anchor gets a depth from the average face (:mod:`tracker_server.vision.head_model`)
relative to the reference beads' mean, on its calibration ray. The pose weighs the
anchors mainly up and down (:data:`head_pose.TEXTURE_WEIGHTS`): for a turn the
brow beads, 15-25 mm deep from inner to outer end, are the better cue, and a smile
pulls the nostrils sideways.

Points are image (x, y) px throughout.
"""

from __future__ import annotations

import cv2
import numpy as np

from tracker_server.vision import kernels
from tracker_server.vision.head_model import AVERAGE_SITES, HeadModel, average_depths

# (across, down): across in face widths from the midline (the mean x of the inner brow
# beads and the top lip bead), down as a fraction of the way from the brows' middle beads
# to the top lip bead. The bridge sits about a sixth of the way down, the tip a little
# past half way, its sides two thirds of the way and a tenth of a face width out.
ANCHORS = ((0.0, 0.15), (0.0, 0.35), (0.0, 0.55), (-0.09, 0.68), (0.09, 0.68))
# The anchors whose patch holds parts of the eyes: the bridge's. On the development faces
# the inner eye corners lie 11-39 px below it and within a few px of its patch's sides (0.22
# face widths, 40-46 px across), so the lids' inner ends are in the patch (and wholly in its
# coarser level) and move it with every glance and blink; the pose counts it less while the
# eyes move (head_pose.EYES_MOVED).
NEAR_EYES = (True, False, False, False, False)
WINDOW = 0.22  # patch side, face widths
# Pyramid levels above the patch's own: one. Each search starts where the anchor was last
# found (or where the pose puts it), so it only has to cover one frame's motion; Lucas-Kanade
# captures about half a window at its coarsest level, here 0.22 face widths (30-40 px on a face
# 150 px wide, a face crossing the image in a second), and a second level, twice that, only
# grew the crop that is converted to grey and the pyramid built each frame.
LEVELS = kernels.LK_LEVELS
HALF = True  # matched at half resolution: a patch of 40+ px loses nothing by it, and costs a quarter
BACK_CHECK = 0.015  # forward-backward mismatch allowed, face widths
STRAY = 0.12  # how far from where the last pose puts it an anchor may be, face widths
MIN_ANCHORS = 3  # fewer: no nose cue this frame
MAX_ITER, EPS = 20, 0.03  # Lucas-Kanade steps at most per level, and the step that ends it (px)
MIN_EIG = 1e-4  # OpenCV's flat-patch test (minEigThreshold)


class RigidTexture:
    """Anchors on the nose found at calibration and tracked against it.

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
        The anchors in the head frame at calibration, mm.
    near_eyes : ndarray of bool, shape (n,)
        The anchors whose patch holds parts of the eyes (:data:`NEAR_EYES`).
    image_points : ndarray, shape (n, 2)
        Their calibration positions, px.
    usable : bool
        Whether the nose can be tracked (the anchors and their patches are in the frame,
        and the patches are not flat).
    compiled : bool
        Track with the compiled Lucas-Kanade (:func:`kernels.lk_anchors`: the calibration's
        pyramid and windows made once, this frame's pyramid once for both directions);
        False: OpenCV's ``calcOpticalFlowPyrLK`` (the array version, without numba).
    """

    def __init__(
        self, image_bgr: np.ndarray, neutral: np.ndarray, model: HeadModel, compiled: bool | None = None
    ):
        self.compiled = kernels.AVAILABLE if compiled is None else bool(compiled and kernels.AVAILABLE)
        h, w = image_bgr.shape[:2]
        neutral = np.asarray(neutral, float)
        fw = float(abs(neutral[2, 0] - neutral[7, 0]))
        self.face_width = fw
        mx = (neutral[4, 0] + neutral[5, 0] + neutral[12, 0]) / 3.0
        brow = 0.5 * (neutral[3, 1] + neutral[6, 1])
        lip = float(neutral[12, 1])
        p = np.array([[mx + a * fw, brow + d * (lip - brow)] for a, d in ANCHORS], float)
        self.image_points = p
        self.near_eyes = np.array(NEAR_EYES, bool)
        self._centre = tuple(p.mean(axis=0).tolist())  # the anchors' mean at calibration, px
        self.scale = 0.5 if HALF else 1.0
        win = max(7, int(WINDOW * fw * self.scale)) | 1
        self.win = (win, win)
        # the template: the anchors' box grown by a patch and the reach of the pyramid
        m = int(win / self.scale * (1 << LEVELS) // 2 + 0.1 * fw)
        self.margin = m
        x0, y0 = np.floor(p.min(axis=0)).astype(int) - m
        x1, y1 = np.ceil(p.max(axis=0)).astype(int) + m + 1
        self.usable = bool(x0 >= 0 and y0 >= 0 and x1 <= w and y1 <= h and fw > 20 and lip > brow)
        self.origin = (int(x0), int(y0))
        self.size = (int(x1 - x0), int(y1 - y0))
        self.points = self._depths(p, neutral, model)
        self.last = p.copy()  # where each anchor was last found (else put), px
        self._criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, MAX_ITER, EPS)
        self._tmpl_pts = (self.image_points - np.array(self.origin, float)) * self.scale
        if self.usable:
            crop = image_bgr[y0:y1, x0:x1]
            self.template = self._gray(crop)
            # a flat patch (a face lit from the front with no shading at all) gives nothing
            self.usable = float(self.template.std()) > 2.0
        else:
            self.template = np.zeros((1, 1), np.uint8)
        if self.usable and self.compiled:
            # the calibration's side of every frame's match, made once
            self._levels, self._nl = self._levels_of(self.template)
            self._patches = kernels.lk_patches(self._levels, self._tmpl_pts, win, MIN_EIG)
            self._work = tuple(np.zeros_like(a) for a in self._patches) + (np.empty((win + 2, win + 2)),)
            self._track_by = np.array([win, MIN_EIG, MAX_ITER, EPS, BACK_CHECK * fw, STRAY * fw], np.float64)

    def _pyramid(self, g: np.ndarray) -> tuple:
        """``g`` and up to :data:`LEVELS` halvings (cv2.pyrDown), while a level stays wider
        and taller than the window (as calcOpticalFlowPyrLK builds its pyramids)."""
        levels = [g]
        for _ in range(LEVELS):
            h, w = levels[-1].shape
            if (w + 1) // 2 <= self.win[0] or (h + 1) // 2 <= self.win[1]:
                break
            levels.append(cv2.pyrDown(levels[-1]))
        return tuple(levels)

    def _levels_of(self, g: np.ndarray) -> tuple[tuple, int]:
        """:meth:`_pyramid` of ``g`` as the compiled tracker takes it: always LEVELS + 1
        images (the last repeated; one compiled version for every face size), and how many
        are real."""
        levels = self._pyramid(g)
        return levels + (levels[-1],) * (LEVELS + 1 - len(levels)), len(levels)

    def _gray(self, crop: np.ndarray) -> np.ndarray:
        g = cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY)
        if self.scale != 1.0:
            g = cv2.resize(g, None, fx=self.scale, fy=self.scale, interpolation=cv2.INTER_AREA)
        return g

    @staticmethod
    def _depths(p, neutral, model):
        """Head-frame points (n, 3) of image points ``p`` (n, 2) on the average face."""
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
        # the model's reference beads' mean depth, the nose in front of it as on the average face
        depth = float(model.points[ref, 2].mean()) + (dz - dz_ref)
        return cam.rays(cam.undistort(p)) * depth[:, None]

    def area(self, guess: np.ndarray) -> tuple[int, int, int, int]:
        """The image rectangle (x0, y0, x1, y1) px that :meth:`track` reads for ``guess``."""
        # (two numbers: plain floats, once per frame for the decoder and once to track)
        mx, my = np.asarray(guess, float).mean(axis=0).tolist()
        x0 = self.origin[0] + round(mx - self._centre[0])
        y0 = self.origin[1] + round(my - self._centre[1])
        return x0, y0, x0 + self.size[0], y0 + self.size[1]

    def track(self, image_bgr: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The anchors in ``image_bgr`` (h, w, 3), near ``guess`` (n, 2) px (where the last
        pose puts them). Returns ``(points (n, 2), found (n,) bool)``."""
        g = np.asarray(guess, float)
        if not self.usable:
            return g, np.zeros(len(g), bool)
        h, w = image_bgr.shape[:2]
        x0, y0, x1, y1 = self.area(g)
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, w), min(y1, h)
        if x1 - x0 < self.size[0] // 2 or y1 - y0 < self.size[1] // 2:
            return g, np.zeros(len(g), bool)
        crop = self._gray(image_bgr[y0:y1, x0:x1])
        s = self.scale
        if self.compiled:
            levels, nl = self._levels_of(crop)
            nl = min(nl, self._nl)
            return kernels.lk_anchors(
                self._levels, levels, nl, self._tmpl_pts, self._patches, self._work, g, self.last,
                np.array([x0, y0], np.float64), s, self._track_by,
            )  # fmt: skip
        o_c = np.array([x0, y0], float)
        tmpl = self._tmpl_pts.astype(np.float32).reshape(-1, 1, 2)
        # start where each anchor was last found, unless the pose now puts it far from there
        start = np.where((np.hypot(*(self.last - g).T) < STRAY * self.face_width)[:, None], self.last, g)
        st0 = ((start - o_c) * s).astype(np.float32).reshape(-1, 1, 2)
        fwd, ok1, _ = cv2.calcOpticalFlowPyrLK(
            self.template,
            crop,
            tmpl,
            st0,
            winSize=self.win,
            maxLevel=LEVELS,
            criteria=self._criteria,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
        )
        back, ok2, _ = cv2.calcOpticalFlowPyrLK(
            crop,
            self.template,
            fwd,
            tmpl.copy(),
            winSize=self.win,
            maxLevel=LEVELS,
            criteria=self._criteria,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
        )
        out = fwd.reshape(-1, 2).astype(float) / s + o_c
        found = (ok1.ravel() == 1) & (ok2.ravel() == 1) & np.isfinite(out).all(axis=1)
        found &= np.hypot(*((back.reshape(-1, 2) - self._tmpl_pts) / s).T) <= BACK_CHECK * self.face_width
        found &= np.hypot(*(out - g).T) <= STRAY * self.face_width
        self.last = np.where(found[:, None], out, g)
        return out, found
