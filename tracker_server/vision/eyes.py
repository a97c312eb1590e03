"""The eyes, from the frames the beads are tracked in: openness, iris position and gaze.

No beads are added. Each eye lies between its brow's three beads and its
cheekbone bead, and the reference beads give the head's motion, so the eye's
place is known in every frame.

**Calibration** (:func:`calibrate_eyes`, the calibration frame: eyes open, facing
the camera). Each iris is the centre of the strongest ring of outward brightness
gradient (a dark disc in lighter surroundings) between its brow's ends and
between the brow and the cheekbone, beads left out; of the three best of each
eye, the pair that sits as a face's eyes do and looks most alike mirrored wins
(an eyeliner's wing or a glasses hinge beside one eye has no twin beside the
other). The eye's frame follows from the irises and the population's
proportions: the corner axis along the line between the pupils, half its width
:data:`HALF_WIDTH_PER_IPD` of the pupils' distance, its middle where an iris
looking straight ahead sits. Each eye keeps its open appearance's references
and the skin at its two corners.

**Every frame** (:class:`EyeTracker`) each eye is resampled upright in its own
frame (N px per half width, a few hundred pixels) where the head's motion
(the reference beads' homography) puts it, found again up and down by the skin
at its corners (the beads sit on skin, which smiles and talk pull about; the
canthal tendons hold the corners to the bone), and measured there:

- **openness**: how many rows of the eye's middle carry the horizontal contrast
  of an open eye (the iris's edges against the sclera), counting only edges beside
  dark pixels, against the rows at calibration, scaled between the eye's usual
  closed and open readings (percentiles of its own past). A shut lid leaves skin
  and one lash line, both nearly horizontal, so eyeliner and lashes do not read as
  open; an iris looking aside keeps its edges, so a glance is not a blink; a lid
  lowered to look down, or a lower lid pushed up by a smile, covers rows, as
  they do on the face (the face mesh's eye aspect ratio, the truth of the
  development set, falls too, and stays above a blink's).
- **iris**: the strongest gradient ring inside the opening, to sub-pixel; not
  reported while the eye is shut or the ring is faint.
- **gaze**: the iris offset from where a straight-ahead iris sits, as eye-in-head
  angles: the frame moves and foreshortens with the head, so the offset is the
  eye's turn in the head.
- **both eyes**: a blink is both eyes' when one eye reads shut and the other's iris
  ring is no stronger than a shut eye's, with no glare to explain it (a lens or
  heavy lashes can leave a shut eye's rows half their contrast): :func:`binocular`.
- **quality**: 0..1 from the eye's size in pixels, glare and the iris's contrast;
  the eye is not measured (None) when it is outside the image, smaller than
  :data:`MIN_HALF_WIDTH_PX`, turned away (foreshortened below half its width) or
  covered by glare.

Coordinates: images are (x, y) px, x right, y down. An eye's own frame has its
origin midway between the corners, x along the corner axis towards the image
right (for both eyes), y perpendicular towards the image down, in half
corner-to-corner distances (a corner is at x = +-1): the units of the real-face
development set's eye truth. ``right`` and ``left`` are the performer's own eyes:
the right eye is on the image left.

Pure: arrays in, numbers out; the caller passes each frame's head motion. The
per-frame measurement and reading have a compiled version in
:mod:`tracker_server.vision.kernels` (``compiled=True``), the same arithmetic as the
array version here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from tracker_server.vision import kernels

SIDES = ("right", "left")
# The performer's right eye is on the image left: its brow's beads and its cheekbone's.
_BROW = {"right": (2, 3, 4), "left": (5, 6, 7)}
_CHEEK = {"right": 8, "left": 9}

# Population proportions (adult means; each use below allows for the spread).
# Half the corner-to-corner width of the eye opening, over the distance between the
# pupils (58-68 mm in adults): the fissure is about 30 mm from canthus to canthus,
# and the corner points a face mesh marks lie a little beyond them.
HALF_WIDTH_PER_IPD = 0.29
# The iris is about 11.7 mm across: its radius over the pupils' distance.
IRIS_RADIUS_PER_IPD = 0.093
# Where an iris looking straight ahead sits in its eye's frame: across within about
# +-0.1 of the middle either way, a little above the corner line.
STRAIGHT_IRIS = (0.0, -0.08)
# Eye-in-head angles from the iris offset: sin(angle) = GAZE_GAIN * offset; half the
# width of an adult eye opening (14.5 mm) over the radius the iris turns on (10.7 mm).
GAZE_GAIN = 1.35

# The resampled eye: N px per half width, x in [-X_SPAN, X_SPAN], y in [-Y_SPAN, Y_SPAN].
N = 12
X_SPAN = 1.4
Y_SPAN = 1.1
PW = int(round(2 * X_SPAN * N)) + 1
PH = int(round(2 * Y_SPAN * N)) + 1
X0 = (PW - 1) // 2  # patch column of x = 0
Y0 = (PH - 1) // 2  # patch row of y = 0
# Found again up and down within MARGIN px (half a half width); the patch is sampled
# that much larger.
MARGIN = int(round(0.5 * N))
CORNER_HALF = int(round(0.35 * N))  # the corner patches are 2 CORNER_HALF + 1 px square
CORNER_X = 0.95  # their centres, either side
MIN_MATCH = 0.6  # normalised correlation below which a corner is not trusted
SURE_MATCH = 0.8  # ... above which one corner alone is
# Openness reads the rows |y| <= OPEN_Y of the columns |x| <= OPEN_X (the middle of the
# eye, away from the corners where the lid lines slope). An edge counts when one of its
# two pixels is darker than the skin by DARK_SHARE of the iris's darkness (a glasses
# rim, bright, and the sclera's edge at a corner do not; the iris's edges do). A row is
# open from ROW_LOW to ROW_HIGH times the calibration's strongest row.
OPEN_X, OPEN_Y = 0.75, 0.9
DARK_SHARE = 0.3
ROW_LOW, ROW_HIGH = 0.18, 0.45
# Sclera: rows of the middle (|x| <= SCLERA_X) brighter than the skin by this share of it.
SCLERA_X, SCLERA_SHARE = 0.5, 0.08
# The iris's centre is looked for within |x| <= 1 - its radius, |y| <= IRIS_Y.
IRIS_Y = 0.7
IRIS_FAINT = 0.35  # of the calibration's iris contrast: below it the iris is not seen
IRIS_OPENNESS = 0.3  # below it the eye is shut and no iris is reported
# An iris ring weaker than this share of the eye's usual open one is no more than a shut
# eye's lid and lashes give (0.45-0.7 of it on the development set's shut eyes, half-open
# ones 0.6-0.85): such an eye cannot say it is open while the other is shut.
CLEAR_IRIS = 0.7
GLARE_FREE = 0.01  # share of the opening under glare from which glare may hide the iris
GLARE_LEVEL = 245  # grey level of reflections (glasses), not of any eye
MAX_GLARE = 0.25  # share of the opening under glare beyond which the eye is not measured
MIN_HALF_WIDTH_PX = 4.0  # an eye smaller than this cannot be measured
MIN_FORESHORTENING = 0.5  # width against calibration's below which the eye is turned away
# How far (half eye widths) an iris found at calibration may be from where its own frame's
# search finds it again: the real irises move by 0.01-0.08 with the sampling, a wrong
# pair by a third of a width or more.
MAX_CALIBRATION_SHIFT = 0.12
# The eye's usual open and closed readings: percentiles of its readings over the last
# HISTORY frames (a minute at 30 fps), recomputed every UPDATE frames once there are
# enough; the open one starts at the calibration frame's eye. Openness 1 is an eye as
# open as its widest fifth (a reading frame to frame noisier than an eye-aspect ratio
# puts its top tenth higher than the eye's), a blink's share of the frames is some 5 %.
HISTORY = 1800
UPDATE = 15
OPEN_PERCENTILE, CLOSED_PERCENTILE = 80.0, 2.0
MIN_OPEN_FRAMES, MIN_CLOSED_FRAMES = 30, 60
MAX_FLOOR = 0.3  # the closed reading is at most this share of the open one
# ... and, until the eye has been seen long enough to know, this share: a shut eye's
# lash line and lid keep some contrast (0.1-0.35 of the open eye's on the development set)
PRIOR_FLOOR = 0.15


class EyesUnavailable(ValueError):
    """The eyes could not be found at calibration; the message says why."""


@dataclass(frozen=True)
class EyeFrame:
    """One eye's frame in the calibration image.

    Attributes
    ----------
    centre : ndarray, shape (2,)
        Midway between the corners, (x, y) px.
    axis : ndarray, shape (2,)
        Unit vector along the corner axis, towards the image right.
    half_width : float
        Half the corner-to-corner distance, px.
    """

    centre: np.ndarray
    axis: np.ndarray
    half_width: float

    def points(self) -> np.ndarray:
        """(4, 2): the frame's origin, its x = +1 point, its y = +1 point and its x = -1 point."""
        u = self.axis * self.half_width
        v = np.array([-u[1], u[0]])
        c = self.centre
        return np.array([c, c + u, c + v, c - u])


@dataclass(frozen=True)
class EyeModel:
    """One eye of a calibration: its frame and its open appearance's references.

    Attributes
    ----------
    frame : EyeFrame
    corners : ndarray, shape (2, s, s) float32
        The skin around the eye's two corners (image-left first), grey.
    corner_at : ndarray, shape (2, 2) int
        Their top-left pixels (x, y) in a patch sampled with MARGIN.
    row_ref : float
        The strongest row's dark-edge contrast at calibration, per grey level of skin.
    dark : float
        How much darker than the skin the iris is, as a share of the skin's level.
    iris_contrast : float
        The iris's gradient ring at calibration, per grey level of skin.
    open_height : float
        The open rows at calibration (half widths).
    """

    frame: EyeFrame
    corners: np.ndarray
    corner_at: np.ndarray
    row_ref: float
    dark: float
    iris_contrast: float
    open_height: float


@dataclass(frozen=True)
class EyesCalibration:
    """Both eyes of a calibration, ``right`` (image left) and ``left``, and the iris
    radius in half widths."""

    right: EyeModel
    left: EyeModel
    iris_radius: float

    def eye(self, side: str) -> EyeModel:
        return self.right if side == "right" else self.left


class EyeReading(NamedTuple):
    """One eye measured in one frame.

    Attributes
    ----------
    openness : float
        0 shut .. 1 open (the eye's usual opening).
    iris : tuple of float or None
        ``(x, y)`` in the eye's frame (module docstring); None while the iris is not seen.
    gaze : tuple of float or None
        ``(yaw, pitch)`` degrees, eye in head: yaw > 0 towards the image right,
        pitch > 0 down; None with ``iris``.
    quality : float
        0..1: how far the measurement can be trusted (size, glare, the iris's contrast).
    """

    openness: float
    iris: tuple[float, float] | None
    gaze: tuple[float, float] | None
    quality: float


# ------------------------------------------------------------------------------ pieces


def face_axes(markers) -> tuple[np.ndarray, np.ndarray]:
    """The face's horizontal unit axis (image left to right) and its perpendicular
    (down), from the reference beads of ``markers`` (14, 2) (x, y) px."""
    m = np.asarray(markers, float)
    a = m[1] - m[0]
    b = m[9] - m[8]
    u = a / np.hypot(*a) + b / np.hypot(*b)
    u /= np.hypot(*u)
    return u, np.array([-u[1], u[0]])


def _sample(image, origin, ex, ey, width, height) -> np.ndarray:
    """``image`` resampled (bilinear) on the grid ``origin + i ex + j ey`` (i < width, j < height)."""
    M = np.array([[ex[0], ey[0], origin[0]], [ex[1], ey[1], origin[1]]], np.float64)
    return cv2.warpAffine(
        image,
        M,
        (width, height),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )


def _grey(patch) -> np.ndarray:
    return cv2.cvtColor(patch, cv2.COLOR_BGR2GRAY).astype(np.float32)


def _ring_kernels(radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit outward directions (x and y parts) on the ring 0.5-1.35 ``radius`` px, on every
    other pixel of it (a checkerboard: the gradients are smooth at this scale, and half
    the taps cost half), summing to one."""
    R = int(math.ceil(1.35 * radius)) + 1
    y, x = np.mgrid[-R : R + 1, -R : R + 1].astype(np.float32)
    d = np.hypot(x, y)
    on = (d >= 0.5 * radius) & (d <= 1.35 * radius) & ((x + y) % 2 == 0)
    d[~on] = 1.0
    n = float(on.sum())
    return (np.where(on, x / d, 0) / n).astype(np.float32), (np.where(on, y / d, 0) / n).astype(np.float32)


_KERNELS: dict[float, tuple[np.ndarray, np.ndarray]] = {}


def ring_kernels(radius: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_ring_kernels`, made once per radius."""
    key = round(float(radius), 3)
    if key not in _KERNELS:
        _KERNELS[key] = _ring_kernels(key)
    return _KERNELS[key]


def gradients(grey) -> tuple[np.ndarray, np.ndarray]:
    """Brightness gradients (x, y) of ``grey`` (h, w) float32 after a light blur (1-2-1),
    per pixel; the image's edge is replicated."""
    g = cv2.GaussianBlur(grey, (3, 3), 0, borderType=cv2.BORDER_REPLICATE)
    return (
        cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=0.125, borderType=cv2.BORDER_REPLICATE),
        cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=0.125, borderType=cv2.BORDER_REPLICATE),
    )


def iris_score(grey, radius) -> np.ndarray:
    """Where the centre of an iris of ``radius`` px is likely: the mean outward
    brightness gradient on a ring around each pixel.

    A dark disc in lighter surroundings (the iris against the sclera, the pupil in a
    light iris) gives outward gradient all round; a straight edge, a lid line or a
    row of lashes gives as much inward as outward and cancels.

    Parameters
    ----------
    grey : ndarray, shape (h, w), float32
    radius : float
        px.

    Returns
    -------
    ndarray, shape (h, w), float32
        Grey levels per px.
    """
    kx, ky = ring_kernels(radius)
    gx, gy = gradients(grey)
    return cv2.filter2D(gx, -1, kx, borderType=cv2.BORDER_REPLICATE) + cv2.filter2D(
        gy, -1, ky, borderType=cv2.BORDER_REPLICATE
    )


def _peak(score) -> tuple[float, float, float]:
    """Sub-pixel maximum (x, y) of ``score`` (a parabola through each axis's neighbours)
    and its value."""
    j, i = np.unravel_index(int(np.argmax(score)), score.shape)
    v = float(score[j, i])
    h, w = score.shape
    dx = dy = 0.0
    if 0 < i < w - 1:
        dx = _vertex(score[j, i - 1], v, score[j, i + 1])
    if 0 < j < h - 1:
        dy = _vertex(score[j - 1, i], v, score[j + 1, i])
    return i + dx, j + dy, v


def _vertex(a, b, c) -> float:
    d = a - 2 * b + c
    if not (np.isfinite(d) and d < 0):
        return 0.0
    return float(min(max(0.5 * (a - c) / d, -0.5), 0.5))


def _mirror_likeness(grey_r, xy_r, grey_l, xy_l, radius) -> float:
    """Normalised correlation of the surroundings of ``xy_r`` in ``grey_r``, mirrored
    left to right, with those of ``xy_l`` in ``grey_l`` (an iris and its sclera, lids
    and corners, 2.2 radii either way)."""
    hw, hh = int(2.2 * radius) + 1, int(1.2 * radius) + 1

    def cut(g, xy):
        x, y = int(round(xy[0])), int(round(xy[1]))
        p = cv2.copyMakeBorder(g, hh, hh, hw, hw, cv2.BORDER_REPLICATE)
        return p[y : y + 2 * hh + 1, x : x + 2 * hw + 1]

    a = cut(grey_r, xy_r)[:, ::-1]
    b = cut(grey_l, xy_l)
    a = a - a.mean()
    b = b - b.mean()
    n = float(np.sqrt((a * a).sum() * (b * b).sum()))
    return float((a * b).sum()) / n if n > 0 else -1.0


# ------------------------------------------------------------------------------ calibration


def find_irises(image, markers, radii) -> dict[str, np.ndarray]:
    """Both irises of a calibration frame (the performer facing the camera, eyes open).

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8 BGR
    markers : ndarray, shape (14, 2)
        The labelled bead centres, (x, y) px.
    radii : array_like, shape (14,)
        Bead radii px (bead pixels are left out of the search).

    Returns
    -------
    dict
        ``{"right": (x, y), "left": (x, y)}``: the iris centres, image px.

    Raises
    ------
    EyesUnavailable
        A face too small, an eye region outside the image, or no pair of irises.
    """
    m = np.asarray(markers, float)
    radii = np.asarray(radii, float)
    h, w = image.shape[:2]
    u, v = face_axes(m)
    width = float(abs(np.dot(m[7] - m[2], u)))
    # the pupils are about half the brow beads' outer span apart (0.45-0.55)
    ipd = 0.5 * width
    if HALF_WIDTH_PER_IPD * ipd < MIN_HALF_WIDTH_PX:
        raise EyesUnavailable(
            f"the face is too small to measure the eyes ({width:.0f} px between the brow ends)"
        )
    scale = max(ipd / 60.0, 0.25)  # image px per search px: the pupils about 60 px apart
    r = IRIS_RADIUS_PER_IPD * ipd / scale
    pad = int(3 * r) + 2  # sampled beyond the search area, so the score is whole at its edges
    cands: dict[str, list] = {}
    for side in SIDES:
        brow = m[list(_BROW[side])].mean(axis=0)
        drop = float(np.dot(m[_CHEEK[side]] - brow, v))
        if drop < 0.15 * width:
            raise EyesUnavailable(f"the {side} cheekbone bead is not below its brow")
        # between the brow and the cheekbone, and between the brow's two ends (the
        # pupil lies under the brow, never beyond its ends: hair there is no iris)
        along = [float(np.dot(m[k] - brow, u)) for k in _BROW[side]]
        lo, hi = min(along) - 0.05 * ipd, max(along) + 0.05 * ipd
        top = brow + v * 0.15 * drop + u * lo
        pw = int((hi - lo) / scale) + 1
        ph = int(0.75 * drop / scale) + 1
        origin = top - (u + v) * pad * scale
        W2, H2 = pw + 2 * pad, ph + 2 * pad
        # the search area itself must be in view (its padding may be the edge, replicated)
        ends = top + np.array([[0, 0], [pw, 0], [0, ph], [pw, ph]]) @ np.array([u, v]) * scale
        if ends.min() < 0 or (ends[:, 0] > w - 1).any() or (ends[:, 1] > h - 1).any():
            raise EyesUnavailable(f"the {side} eye is outside the image")
        grey = _grey(_sample(image, origin, u * scale, v * scale, W2, H2))
        # beads are dark in grey: painted over with the patch's median
        jj, ii = np.mgrid[0:H2, 0:W2]
        px = origin[0] + (ii * u[0] + jj * v[0]) * scale
        py = origin[1] + (ii * u[1] + jj * v[1]) * scale
        bead = np.zeros((H2, W2), bool)
        for k in range(len(m)):
            bead |= np.hypot(px - m[k, 0], py - m[k, 1]) <= radii[k] + 2.0
        if bead.all():
            raise EyesUnavailable(f"the {side} eye region is all beads")
        grey[bead] = np.median(grey[~bead])
        score = iris_score(grey, r)
        ok = np.zeros_like(bead)
        ok[pad : pad + ph, pad : pad + pw] = True
        ok &= ~cv2.dilate(bead.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        score = np.where(ok, score, -np.inf).astype(np.float32)
        cands[side] = []
        for _ in range(5):  # the three best, each apart from the others
            x, y, val = _peak(score)
            if not np.isfinite(val) or val <= 0 or len(cands[side]) == 3:
                break
            # A best score on the search area's edge is a ramp that goes on rising beyond
            # it (a shadow or an edge there), not a dark disc inside: an iris under the
            # brow peaks within the area, so that is no iris.
            inside = pad + 1 <= x <= pad + pw - 2 and pad + 1 <= y <= pad + ph - 2
            if inside:
                cands[side].append((origin + (x * u + y * v) * scale, val, grey, (x, y)))
            cv2.circle(score, (int(round(x)), int(round(y))), int(2 * r) + 1, -np.inf, -1)
        if not cands[side]:
            raise EyesUnavailable(f"no iris in the {side} eye region")
    # Of the pairs placed as a face's eyes are, among the candidates half as strong as
    # each eye's best, the one that looks most alike mirrored.
    best, found = -np.inf, {}
    top_r = max(c[1] for c in cands["right"])
    top_l = max(c[1] for c in cands["left"])
    for pr, cr, gr, xyr in cands["right"]:
        for pl, cl, gl, xyl in cands["left"]:
            d = pl - pr
            if not (0.6 * ipd <= float(np.dot(d, u)) <= 1.5 * ipd and abs(float(np.dot(d, v))) <= 0.25 * ipd):
                continue
            if cr < 0.5 * top_r or cl < 0.5 * top_l:
                continue
            alike = _mirror_likeness(gr, xyr, gl, xyl, r)
            if alike > best:
                best, found = alike, {"right": pr, "left": pl}
    if not found:
        raise EyesUnavailable("no two irises sit where a face's eyes do")
    return found


def calibrate_eyes(image, markers, radii) -> EyesCalibration:
    """The eyes' frames and open references from a calibration frame.

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8 BGR
        The calibration frame: the performer facing the camera, eyes open.
    markers : ndarray, shape (14, 2)
        The labelled bead centres, (x, y) px.
    radii : array_like, shape (14,)
        Bead radii px.

    Raises
    ------
    EyesUnavailable
        The eyes cannot be found or do not look open (the message says why).
    """
    irises = find_irises(image, markers, radii)
    u, _ = face_axes(markers)
    # The frames are built round the pair found; inside its frame each iris must be found
    # again where the frame put it. A pair that is not the irises (the outer corners of
    # wide eyes look alike mirrored too) has the real ones elsewhere in the frames: the
    # frames are built again round those (twice at most), and if they still disagree the
    # eyes are not measured (a wrong gaze is worse than none).
    for _ in range(3):
        models, found = _eye_models(image, irises["right"], irises["left"], u)
        off = max(float(np.hypot(*(found[s] - irises[s]))) / models[s].frame.half_width for s in SIDES)
        if off <= MAX_CALIBRATION_SHIFT:
            return EyesCalibration(models["right"], models["left"], IRIS_RADIUS_PER_IPD / HALF_WIDTH_PER_IPD)
        irises = found
    raise EyesUnavailable(
        f"the irises are not found again where they were looked for ({off:.2f} half eye widths apart)"
    )


def _eye_models(image, pr, pl, u) -> tuple[dict[str, EyeModel], dict[str, np.ndarray]]:
    """Both eyes' models round the irises ``pr``, ``pl`` (image px) looking straight ahead,
    and where each eye's own iris search puts its iris in the image."""
    ipd = float(np.hypot(*(pl - pr)))
    axis = (pl - pr) / ipd
    if float(np.dot(axis, u)) < 0.9:  # eyes turned unlike each other: the face's axis
        axis = u
    hw = HALF_WIDTH_PER_IPD * ipd
    down = np.array([-axis[1], axis[0]])
    iris_radius = IRIS_RADIUS_PER_IPD / HALF_WIDTH_PER_IPD
    models = {}
    found = {}
    for side, p in (("right", pr), ("left", pl)):
        # the iris looks straight ahead at calibration: the corners' middle is from there
        frame = EyeFrame(p - hw * (STRAIGHT_IRIS[0] * axis + STRAIGHT_IRIS[1] * down), axis, hw)
        big = eye_patch(image, frame.points(), MARGIN)
        if big is None:
            raise EyesUnavailable(f"the {side} eye is too near the image's edge")
        grey = big[MARGIN:-MARGIN]
        skin = skin_level(grey)
        x, y, contrast = find_iris(grey, iris_radius)
        core = _disc_mean(grey, x, y, 0.6 * iris_radius * N)
        dark = max((skin - core) / skin, 0.08)
        rows = open_rows(grey, skin, dark)
        row_ref = float(rows.max())
        if row_ref <= 1e-3 or contrast <= 0:
            raise EyesUnavailable(f"the {side} eye does not look open")
        height = open_height(rows, row_ref, bright_rows(grey, skin))
        corners, at = corner_templates(big)
        models[side] = EyeModel(frame, corners, at, row_ref, dark, contrast / skin, height)
        found[side] = frame.centre + hw * ((x - X0) / N * axis + (y - Y0) / N * down)
    return models, found


def _disc_mean(grey, x, y, radius) -> float:
    h, w = grey.shape
    jj, ii = np.ogrid[0:h, 0:w]
    inside = (ii - x) ** 2 + (jj - y) ** 2 <= max(radius, 1.0) ** 2
    return float(grey[inside].mean())


def corner_templates(big) -> tuple[np.ndarray, np.ndarray]:
    """The skin around both corners of a calibration eye patch sampled with MARGIN rows:
    (2, s, s) float32 grey and their top-left pixels (2, 2) (x, y) in that patch."""
    a = CORNER_HALF
    out, at = [], []
    for cx in (-CORNER_X, CORNER_X):
        x = int(round(X0 + cx * N))
        y = Y0 + MARGIN
        out.append(big[y - a : y + a + 1, x - a : x + a + 1])
        at.append((x - a, y - a))
    return np.ascontiguousarray(np.array(out, np.float32)), np.array(at, np.int64)


# ------------------------------------------------------------------------------ measurement


def eye_patch(image, points, margin: int = 0) -> np.ndarray | None:
    """The eye resampled upright in its frame, grey (PH + 2 margin, PW) float32.

    ``points`` (4, 2) are the frame's origin, x = +1, y = +1 and x = -1 points in this
    image (:meth:`EyeFrame.points` moved with the head), N px per half width;
    ``margin`` rows more above and below. None when the patch is not wholly inside
    the image.
    """
    A = patch_affine(points, margin)
    if not inside(A, PW, PH + 2 * margin, image.shape):
        return None
    return _grey(_sample(image, A[:, 2], A[:, 0], A[:, 1], PW, PH + 2 * margin))


def patch_affine(points, margin: int = 0) -> np.ndarray:
    """(2, 3): patch pixel (i, j, 1) -> image (x, y) of :func:`eye_patch`."""
    c, px, py, nx = points
    ex = (px - nx) / (2 * N)
    ey = (py - c) / N
    origin = c - ex * X0 - ey * (Y0 + margin)
    return np.array([[ex[0], ey[0], origin[0]], [ex[1], ey[1], origin[1]]])


def inside(A, width, height, shape) -> bool:
    """Do the pixels of a ``width`` x ``height`` patch sampled with affine ``A`` all lie
    within an image of ``shape``?"""
    h, w = shape[:2]
    for i, j in ((0, 0), (width - 1, 0), (0, height - 1), (width - 1, height - 1)):
        x = A[0, 0] * i + A[0, 1] * j + A[0, 2]
        y = A[1, 0] * i + A[1, 1] * j + A[1, 2]
        if not (0.0 <= x <= w - 1 and 0.0 <= y <= h - 1):
            return False
    return True


def skin_level(grey) -> float:
    """The skin's grey level around the eye: the median of the patch's top and bottom
    three rows (lid skin below the brow, the cheek)."""
    return max(float(np.median(np.concatenate([grey[:3].ravel(), grey[-3:].ravel()]))), 8.0)


_RY0, _RY1 = int(round(Y0 - OPEN_Y * N)), int(round(Y0 + OPEN_Y * N)) + 1
_RX0, _RX1 = int(round(X0 - OPEN_X * N)), int(round(X0 + OPEN_X * N)) + 1


def open_rows(grey, skin, dark) -> np.ndarray:
    """Per row of the eye's middle, the mean size of its horizontal edges that have a
    dark pixel beside them, per grey level of ``skin`` (_RY1 - _RY0,)."""
    g = grey[_RY0:_RY1, _RX0:_RX1]
    d = np.abs(np.diff(g, axis=1))
    dark_px = np.minimum(g[:, 1:], g[:, :-1]) < skin * (1.0 - DARK_SHARE * dark)
    return (d * dark_px).mean(axis=1) / skin


def open_height(rows, ref, bright=None) -> float:
    """How many rows (half widths) the opening spans: each row counts from ROW_LOW
    (nothing) to ROW_HIGH (whole) times the calibration's strongest ``ref``; with
    ``bright`` (:func:`bright_rows`), the sclera's rows above and below those that
    count whole are added whole (an iris turned up or down leaves sclera alone in rows
    of the opening: white, without edges)."""
    t = np.clip((rows / ref - ROW_LOW) / (ROW_HIGH - ROW_LOW), 0.0, 1.0)
    if bright is not None:
        whole = np.flatnonzero(t >= 1.0)
        if whole.size:
            for j in range(int(whole[0]) - 1, -1, -1):
                if not bright[j]:
                    break
                t[j] = 1.0
            for j in range(int(whole[-1]) + 1, t.size):
                if not bright[j]:
                    break
                t[j] = 1.0
    return float(t.sum()) / N


_BX0, _BX1 = int(round(X0 - SCLERA_X * N)), int(round(X0 + SCLERA_X * N)) + 1


def bright_rows(grey, skin) -> np.ndarray:
    """Per row of the eye's middle (as :func:`open_rows`), whether it is sclera: brighter
    on average than the skin by SCLERA_SHARE of the skin's level (_RY1 - _RY0,) bool."""
    return grey[_RY0:_RY1, _BX0:_BX1].mean(axis=1) > skin * (1.0 + SCLERA_SHARE)


_IY0, _IY1 = int(round(Y0 - IRIS_Y * N)), int(round(Y0 + IRIS_Y * N)) + 1


def find_iris(grey, iris_radius) -> tuple[float, float, float]:
    """The iris in an eye patch: its centre (x, y) patch px and its ring's strength
    (grey levels per px), looked for inside the opening."""
    score = iris_score(grey, iris_radius * N)
    r = int(round(iris_radius * N))
    x0, x1 = X0 - N + r, X0 + N - r + 1
    s = score[_IY0:_IY1, x0:x1]
    # every other position first, then the best one's neighbours (as the compiled version
    # does; the score is smooth over the ring's size, several px)
    coarse = s[::2, ::2]
    cw = coarse.shape[1]
    k = int(np.argmax(coarse))
    j, i = 2 * (k // cw), 2 * (k % cw)
    j0, i0 = max(j - 1, 0), max(i - 1, 0)
    near = s[j0 : j + 2, i0 : i + 2]
    k = int(np.argmax(near))
    j, i = j0 + k // near.shape[1], i0 + k % near.shape[1]
    v = float(s[j, i])
    h, w = s.shape
    dx = _vertex(s[j, i - 1], v, s[j, i + 1]) if 0 < i < w - 1 else 0.0
    dy = _vertex(s[j - 1, i], v, s[j + 1, i]) if 0 < j < h - 1 else 0.0
    return i + dx + x0, j + dy + _IY0, v


def register(big, corners, corner_at) -> tuple[float, float] | None:
    """How far down (patch px) the eye in ``big`` (a patch with MARGIN) lies from where
    the beads put it, from the skin at its corners, and how sure that is (the weaker
    corner's correlation); None when neither corner is found.

    Only the vertical is taken: across, the skin pulls little and a corner's match
    is no better than the beads' frame.
    """
    found = []
    s = corners.shape[1]
    for k in range(2):
        x0, y0 = corner_at[k]
        win = big[y0 - MARGIN : y0 + s + MARGIN, x0 : x0 + s]
        R = cv2.matchTemplate(win, corners[k], cv2.TM_CCOEFF_NORMED)[:, 0]
        j = int(np.argmax(R))
        score = float(R[j])
        if score >= MIN_MATCH:
            dy = _vertex(R[j - 1], R[j], R[j + 1]) if 0 < j < R.shape[0] - 1 else 0.0
            found.append((j + dy - MARGIN, score))
    if len(found) == 2:
        (a, sa), (b, sb) = found
        if abs(a - b) <= 0.25 * N:
            return 0.5 * (a + b), min(sa, sb)
        found = [max(found, key=lambda f: f[1])]
    if len(found) == 1 and found[0][1] >= SURE_MATCH:
        return found[0]
    return None


def gaze_angles(iris) -> tuple[float, float]:
    """Eye-in-head (yaw, pitch) degrees of an iris position in its eye's frame."""
    dx = GAZE_GAIN * (iris[0] - STRAIGHT_IRIS[0])
    dy = GAZE_GAIN * (iris[1] - STRAIGHT_IRIS[1])
    return (
        math.degrees(math.asin(max(-1.0, min(1.0, dx)))),
        math.degrees(math.asin(max(-1.0, min(1.0, dy)))),
    )


def binocular(
    right: EyeReading | None, left: EyeReading | None, weak_right: bool, weak_left: bool
) -> tuple[EyeReading | None, EyeReading | None]:
    """Both eyes' readings, a blink made both eyes' where one eye is shut and the other
    does not clearly show its iris.

    Real blinks are nearly always both eyes at once; a wink is one eye shut while the
    other is clearly open. An eye behind a lens or heavy lashes can read half open
    while it is shut (its rows keep the rim's and the lashes' contrast), but its iris
    ring then stays as weak as a shut eye's (``weak_*``: below :data:`CLEAR_IRIS` of
    the eye's usual open ring, with no glare on it to explain it). When the other eye
    reads shut (below :data:`IRIS_OPENNESS`), such an eye takes the shut eye's
    openness, no iris, and the weaker quality of the two: a receiver shows a blink, not
    a wink. An eye whose iris is clearly seen, or hidden by glare, keeps its own
    reading, so a wink stays a wink.

    Parameters
    ----------
    right, left : EyeReading or None
    weak_right, weak_left : bool
        Whether each eye's iris ring is no stronger than a shut eye's.
    """
    if right is None or left is None:
        return right, left
    if weak_left and right.openness < IRIS_OPENNESS < left.openness:
        return right, _as_shut(left, right)
    if weak_right and left.openness < IRIS_OPENNESS < right.openness:
        return _as_shut(right, left), left
    return right, left


def _as_shut(eye: EyeReading, shut: EyeReading) -> EyeReading:
    return EyeReading(shut.openness, None, None, min(eye.quality, shut.quality))


def measure_patch(
    big, model: EyeModel, iris_radius, offset
) -> tuple[float, float, float, float, float, float]:
    """The raw measurements of one eye patch (sampled with MARGIN): the array version.

    Parameters
    ----------
    big : ndarray, shape (PH + 2 MARGIN, PW), float32
    model : EyeModel
    iris_radius : float
        Half widths.
    offset : float
        The eye's vertical offset (patch px) so far.

    Returns
    -------
    tuple
        ``(offset, height, iris x, iris y, iris strength, glare)``: the eased new
        offset, the open rows (half widths), the iris centre in the eye's frame (half
        widths), its ring's strength against calibration, the share of the opening
        under glare.
    """
    found = register(big, model.corners, model.corner_at)
    if found is not None:
        offset += 0.5 * (found[0] - offset)  # eased: one frame's match moves it half way
    offset = min(max(offset, -MARGIN + 0.5), MARGIN - 0.5)
    iy = int(round(offset))
    grey = big[MARGIN + iy : MARGIN + iy + PH]
    glare = grey >= GLARE_LEVEL
    glare_share = float(glare[_RY0:_RY1, _RX0:_RX1].mean())
    skin = skin_level(grey)
    if glare.any():
        grey = np.where(glare, np.float32(skin), grey)
    height = open_height(open_rows(grey, skin, model.dark), model.row_ref, bright_rows(grey, skin))
    x, y, v = find_iris(grey, iris_radius)
    strength = v / skin / model.iris_contrast
    return offset, height, (x - X0) / N, (y + offset - iy - Y0) / N, strength, glare_share


class EyeTracker:
    """Both eyes, frame after frame, for one calibration.

    Each eye's openness is its open-rows reading between its usual closed and open
    readings: the 2nd and 80th percentiles of its own past minute (open starting at
    the calibration frame's eye, closed at a share of it), so a calibration with slightly
    narrowed eyes does not make every later frame wide open, and lashes or eyeliner
    that leave a shut eye some contrast still read shut once it has blinked.

    Parameters
    ----------
    cal : EyesCalibration
    compiled : bool, optional
        Use the compiled kernel (default: whenever numba is there).
    """

    def __init__(self, cal: EyesCalibration, compiled: bool | None = None):
        self.cal = cal
        self.compiled = kernels.AVAILABLE if compiled is None else compiled and kernels.AVAILABLE
        self._points = np.concatenate([cal.right.frame.points(), cal.left.frame.points()])  # (8, 2)
        self._widths = np.array([cal.right.frame.half_width, cal.left.frame.half_width])
        # each eye's open-rows readings and its iris ring's strengths (against the
        # calibration's): the last HISTORY measured, in a ring
        self._history = np.zeros((2, 2, HISTORY))
        self._count = np.zeros(2, np.int64)
        self._n = 0
        # per eye its usual closed and open readings and its usual open ring's strength
        # (a lens or glare weakens an eye's ring for the whole session)
        self.levels = np.array(
            [[PRIOR_FLOOR * m.open_height, m.open_height, 1.0] for m in (cal.right, cal.left)], np.float64
        )
        self._offsets = np.zeros(2)
        self._out = np.zeros((2, 12))
        self._kernel_args = self._constants()
        # kernels.eyes_measure's arguments after ``out`` (arrays it updates in place)
        self._reading_state = (self.levels, self._history, self._count, _READING_LIMITS)

    def _constants(self) -> tuple:
        """kernels.eyes_measure's arguments after the image, homography, points, widths and offsets."""
        kx, ky = ring_kernels(self.cal.iris_radius * N)
        R = kx.shape[0] // 2
        jj, ii = np.nonzero((kx != 0) | (ky != 0))
        taps = np.stack([ii - R, jj - R, kx[jj, ii], ky[jj, ii]], axis=1).astype(np.float32)
        r = int(round(self.cal.iris_radius * N))
        geo = (
            PW,
            PH,
            MARGIN,
            N,
            X0,
            Y0,
            _RY0,
            _RY1,
            _RX0,
            _RX1,
            _IY0,
            _IY1,
            X0 - N + r,
            X0 + N - r + 1,
            _BX0,
            _BX1,
        )
        limits = (DARK_SHARE, ROW_LOW, ROW_HIGH, float(GLARE_LEVEL), MIN_MATCH, SURE_MATCH, SCLERA_SHARE)
        eyes = (self.cal.right, self.cal.left)
        corners = np.ascontiguousarray(np.stack([m.corners for m in eyes]))
        corner_at = np.ascontiguousarray(np.stack([m.corner_at for m in eyes]))
        refs = np.array([[m.row_ref, m.dark, m.iris_contrast] for m in eyes], np.float64)
        gauss = np.array([0.25, 0.5, 0.25], np.float32)  # GaussianBlur's 3-tap kernel
        limits2 = (MIN_HALF_WIDTH_PX, MIN_FORESHORTENING)
        return (corners, corner_at, refs, taps, gauss, geo, limits, limits2)

    def measure(self, image, Hinv) -> tuple[EyeReading | None, EyeReading | None]:
        """Both eyes of one frame.

        Parameters
        ----------
        image : ndarray, shape (h, w, 3), uint8 BGR
        Hinv : ndarray, shape (3, 3)
            Calibration image -> this image: the head's motion.

        Returns
        -------
        (right, left)
            An :class:`EyeReading` each, or None for an eye that cannot be measured
            this frame.
        """
        out = self._out
        if self.compiled:
            kernels.eyes_measure(
                image,
                np.asarray(Hinv, np.float64),
                self._points,
                self._widths,
                self._offsets,
                *self._kernel_args,
                out,
                *self._reading_state,
            )
        else:
            self._measure_arrays(image, Hinv, out)
            for k in range(2):
                self._read_arrays(out[k], k)
        right, left = out.tolist()
        readings = binocular(_reading(right), _reading(left), right[11] >= 2.0, left[11] >= 2.0)
        self._n += 1
        if self._n % UPDATE == 0:
            self._levels()
        return readings

    def _measure_arrays(self, image, Hinv, out) -> None:
        """What kernels.eyes_measure does, with the array version of each step."""
        P = self.frame_points(Hinv)
        out[:] = 0.0
        for k in range(2):
            points = P[4 * k : 4 * k + 4]
            half = 0.5 * float(np.hypot(*(points[1] - points[3])))
            fore = half / self._widths[k]
            out[k, 7:9] = half, fore
            if half < MIN_HALF_WIDTH_PX or fore < MIN_FORESHORTENING:
                continue
            big = eye_patch(image, points, MARGIN)
            if big is None:
                continue
            model = (self.cal.right, self.cal.left)[k]
            offset, *rest = measure_patch(big, model, self.cal.iris_radius, float(self._offsets[k]))
            self._offsets[k] = offset
            out[k, :7] = (1.0, offset, *rest)

    def frame_points(self, Hinv) -> np.ndarray:
        """(8, 2): both eyes' frame points (:meth:`EyeFrame.points`, right eye first) in the
        image the head's motion ``Hinv`` (calibration -> image) maps to."""
        H = np.asarray(Hinv, float)
        x, y = self._points[:, 0], self._points[:, 1]
        z = H[2, 0] * x + H[2, 1] * y + H[2, 2]  # (no BLAS call for eight points)
        return np.stack(
            [(H[0, 0] * x + H[0, 1] * y + H[0, 2]) / z, (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / z], axis=1
        )

    def boxes(self, Hinv, grow: float = 2.0) -> list[tuple[int, int, int, int]]:
        """The image rectangles (x0, y0, x1, y1) px the eyes are read from under the head's
        motion ``Hinv``, grown by ``grow`` px (a camera frame decodes only these)."""
        out = []
        P = self.frame_points(Hinv)
        for k in range(2):
            A = patch_affine(P[4 * k : 4 * k + 4], MARGIN)
            xs = [A[0, 0] * i + A[0, 1] * j + A[0, 2] for i in (0, PW - 1) for j in (0, PH + 2 * MARGIN - 1)]
            ys = [A[1, 0] * i + A[1, 1] * j + A[1, 2] for i in (0, PW - 1) for j in (0, PH + 2 * MARGIN - 1)]
            out.append(
                (
                    int(math.floor(min(xs) - grow)),
                    int(math.floor(min(ys) - grow)),
                    int(math.ceil(max(xs) + grow)) + 1,
                    int(math.ceil(max(ys) + grow)) + 1,
                )
            )
        return out

    def _levels(self) -> None:
        for k in range(2):
            n = min(int(self._count[k]), HISTORY)
            if n < MIN_OPEN_FRAMES:
                continue
            heights, rings = self._history[k, 0, :n], self._history[k, 1, :n]
            # the two order statistics at once (a partition, not two sorts)
            lo, hi = int(CLOSED_PERCENTILE / 100 * (n - 1)), int(OPEN_PERCENTILE / 100 * (n - 1))
            part = np.partition(heights, (lo, hi))
            start = (self.cal.right, self.cal.left)[k].open_height
            opened = max(float(part[hi]), 0.5 * start)
            self.levels[k, 1] = opened
            if n >= MIN_CLOSED_FRAMES:
                self.levels[k, 0] = min(float(part[lo]), MAX_FLOOR * opened)
            # the ring's usual open strength, as the open reading's (never below a shut eye's)
            self.levels[k, 2] = max(float(np.partition(rings, hi)[hi]), CLEAR_IRIS)

    def _read_arrays(self, row, k) -> None:
        """kernels.eye_reading's arithmetic: eye ``k``'s reading from its measurements in
        ``row`` (12,) (the first 9 filled), into its last 3: openness, quality, flags (1 iris
        seen, 2 iris ring no stronger than a shut eye's with no glare to explain it)."""
        measured, _, height, ix, iy, strength, glare, width, fore = row[:9].tolist()
        closed, opened, ring = self.levels[k].tolist()
        flags = 2.0 if measured and strength < CLEAR_IRIS * ring and glare < GLARE_FREE else 0.0
        row[9:] = 0.0, 0.0, flags
        if not measured or glare > MAX_GLARE:
            return
        n = int(self._count[k])
        self._history[k, :, n % HISTORY] = height, strength
        self._count[k] = n + 1
        span = opened - closed
        openness = min(max((height - closed) / (span if span > 1e-6 else 1e-6), 0.0), 1.0)
        quality = (
            min(1.0, width / (2 * MIN_HALF_WIDTH_PX)) * (1.0 - glare / MAX_GLARE) * min(1.0, 2 * fore - 1)
        )
        if openness >= IRIS_OPENNESS and strength >= IRIS_FAINT:
            flags += 1.0
            quality *= min(1.0, strength)
        row[9:] = openness, max(quality, 0.0), flags


_READING_LIMITS = (MAX_GLARE, MIN_HALF_WIDTH_PX, IRIS_OPENNESS, IRIS_FAINT, CLEAR_IRIS, GLARE_FREE)


def _reading(row) -> EyeReading | None:
    """One eye's :class:`EyeReading` from its row of eyes_measure's ``out`` (a list of 12)."""
    if not row[0] or row[6] > MAX_GLARE:
        return None
    iris = gaze = None
    if row[11] % 2.0 >= 1.0:
        iris = (round(row[3], 4), round(row[4], 4))
        gaze = gaze_angles(iris)
    return EyeReading(round(row[9], 4), iris, gaze, round(row[10], 3))
