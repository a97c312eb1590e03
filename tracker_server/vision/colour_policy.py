"""Which bead colour a calibration uses: the configured one, tightened, or one learned.

:func:`find_calibration` labels the 14 beads of a calibration frame and picks
the colour bounds tracking will use, or refuses with the reason. Two ways,
by how near the colour is to skin:

- **Colours far from skin** (green, blue): label under the configured bounds,
  narrowed to the beads labelled while something hides some; with
  ``auto_colour``, learn the bounds from the beads found (or, if none fit, from
  the frame's saturated hues, each guess narrowed the same way); then tighten
  the colour to the labelled beads' own
  (:func:`tracker_server.vision.colour_calibration.tighten`) and label again with it.
- **Colours near skin** (red, orange, pink, yellow:
  :func:`tracker_server.vision.colour_learning.near_skin`): the careful way of
  :mod:`tracker_server.vision.colour_learning` (candidates at every saturation
  and chroma that stand out from what surrounds them, one colour, labelled; the
  box learned from the labelled beads against what surrounds them and the skin
  between them, the tightest under which every bead is still found whole in
  its own region, as tracking will look for it; every bead checked). With
  ``auto_colour`` the hues of the frame's small saturated spots are tried the
  same way.

A colour that cannot be told from this performer's skin or lips is refused
with :class:`ColourRefused`, whose message recommends green or blue beads.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from protocol.layout import N_MARKERS, PERFORMER_NAMES
from tracker_server.vision import colour_calibration, colour_learning
from tracker_server.vision.calibration import (
    Calibration,
    CalibrationFailed,
    calibrate,
    label_blobs,
    search_image,
)
from tracker_server.vision.face_presence import patch_centres
from tracker_server.vision.segmentation import Blobs, ColourBounds, bead_radii

# label(image, bounds, blobs): calibrate with ``bounds`` (blobs None: search the whole image
# for them) or label the given candidates; raises CalibrationFailed.
Labeller = Callable[[np.ndarray, ColourBounds, "Blobs | None"], Calibration]
# Fractions of the skin and lips around the beads that learned bounds may pass, tightest
# first (the first whose beads are all confirmed is taken).
LOOSER = (colour_calibration.MAX_SKIN_PASS, 0.005, 0.01)
MIN_SAT = 120  # the lowest saturation floor of learned bounds (the default bounds' own), unless
# the beads themselves are duller (0.6 of their median: dim light through JPEG)
WARM_HINT = (
    "red and orange beads are hard to tell from skin and lips: if this goes on, use green or blue beads"
)


class ColourRefused(CalibrationFailed):
    """The bead colour cannot be told from this performer's skin or lips; ``str()`` says so
    and recommends green or blue beads (worth saying once, not every frame)."""


@dataclass(frozen=True)
class Found:
    """A calibration and the colour it was made with.

    Attributes
    ----------
    calibration : Calibration
    bounds : ColourBounds
        What tracking uses from now on.
    learned : bool
        The bounds are not the configured ones (learned or tightened: worth telling
        the user, who may keep them in a config).
    """

    calibration: Calibration
    bounds: ColourBounds
    learned: bool


def default_label(image, bounds: ColourBounds, blobs: Blobs | None = None) -> Calibration:
    """Calibrate under ``bounds`` (:func:`calibrate`), or label the given candidates."""
    if blobs is None:
        return calibrate(image, bounds)
    return label_blobs(image, blobs)


def _labelled(e: CalibrationFailed) -> int:
    """How many beads a refused calibration did label."""
    return 0 if e.partial is None else len(e.partial[0])


def find_calibration(
    image, bounds: ColourBounds, *, auto_colour: bool = False, label: Labeller = default_label
) -> Found:
    """Label the beads of a calibration frame and choose the colour to track them with.

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8 BGR
    bounds : ColourBounds
        The configured colour (the default green when none is configured).
    auto_colour : bool
        Learn the colour from the frame when the configured one does not calibrate.
    label : callable, optional
        ``label(image, bounds, blobs)`` (see :data:`Labeller`; tests and tools give
        their own).

    Raises
    ------
    ColourRefused
        The colour cannot be told from the skin or lips.
    CalibrationFailed
        Anything else, with what is missing.
    """
    if colour_learning.near_skin(bounds):
        try:
            return warm_calibration(image, colour_learning.hue_centre(bounds), label)
        except CalibrationFailed as e:
            if not auto_colour:
                raise _hinted(e) from None
            first = e
        return _learn_colour(image, bounds, first, label)
    if not auto_colour:
        cal, narrowed = _label_narrowing(image, bounds, label)
        return _tightened(image, cal, narrowed, bounds, label)
    try:
        cal = label(image, bounds, None)
    except CalibrationFailed as e:
        return _learn_colour(image, bounds, e, label)
    return _relearned(image, cal, bounds, bounds, label)


def _relearned(image, cal: Calibration, found_with: ColourBounds, configured: ColourBounds, label: Labeller):
    """Learn the colour from the labelled beads and label again with it (kept when that
    labels too), then tighten (:func:`_tightened`)."""
    learned = colour_calibration.learn_bounds(image, cal.neutral, cal.extent)
    try:
        again = label(image, learned, None)
    except CalibrationFailed:
        return _tightened(image, cal, found_with, configured, label)
    return _tightened(image, again, learned, configured, label)


def _tightened(
    image,
    cal: Calibration,
    found_with: ColourBounds,
    configured: ColourBounds,
    label: Labeller = default_label,
) -> Found:
    """Tighten the colour to the labelled beads' own and label again with it (kept when
    that labels too); refuse a colour that cannot be told from the skin or lips."""
    try:
        tight = colour_calibration.tighten(image, cal.neutral, bead_radii(cal.extent), found_with)
    except colour_calibration.IndistinctColour as e:
        raise ColourRefused(str(e)) from None
    if tight != found_with:
        try:
            return Found(label(image, tight, None), tight, True)
        except CalibrationFailed:
            pass
    same = (found_with.low, found_with.high) == (configured.low, configured.high)
    return Found(cal, found_with, not same)


def _learn_colour(image, bounds: ColourBounds, first: CalibrationFailed, label: Labeller) -> Found:
    """With auto_colour, when the configured colour does not calibrate: learn the colour
    from the beads it did label (eight or more), else from the frame's saturated hues
    (far from skin: each narrowed to the beads it labels; near skin: the careful way);
    ``first`` (or the attempt that labelled most) is raised when none calibrates."""
    if not colour_learning.near_skin(bounds) and first.partial is not None and len(first.partial[0]) >= 8:
        learned = colour_calibration.learn_bounds(image, *first.partial)
        try:
            cal = label(image, learned, None)
        except CalibrationFailed:
            pass
        else:
            return _tightened(image, cal, learned, bounds, label)
    best = first  # what to tell the user: the attempt that labelled the most beads
    for guess in colour_calibration.guess_bounds(image):
        if colour_learning.near_skin(guess):
            continue  # the careful way, below
        # A guess from the frame's hues is wide: narrowed to the beads it did label, it
        # often labels all 14.
        try:
            cal, guess = _label_narrowing(image, guess, label)
        except CalibrationFailed as e:
            if _labelled(e) > _labelled(best):
                best = e
            continue
        return _relearned(image, cal, guess, bounds, label)
    refused: ColourRefused | None = first if isinstance(first, ColourRefused) else None
    tried = [colour_learning.hue_centre(bounds)] if colour_learning.near_skin(bounds) else []
    warm = bool(tried) and best is first  # the refusal to tell is one of a colour near skin
    small, _ = colour_learning.working_copy(image)
    for hue in colour_learning.bead_hues(cv2.cvtColor(small, cv2.COLOR_BGR2HSV)):
        probe = ColourBounds(((hue - 8) % 180, 120, 60), ((hue + 8) % 180, 255, 255))
        if not colour_learning.near_skin(probe) or any(
            colour_learning.hue_distance(hue, t) <= 8 for t in tried
        ):
            continue
        tried.append(hue)
        try:
            return warm_calibration(image, hue, label)
        except ColourRefused as e:
            refused = refused or e
        except CalibrationFailed as e:
            if _labelled(e) > _labelled(best):
                best, warm = e, True
    if refused is not None and _labelled(best) < N_MARKERS:
        raise refused
    # the advice to change colour only where the reason is about beads of a colour near skin
    raise _hinted(best) if warm else best


def _label_narrowing(image, bounds: ColourBounds, label: Labeller) -> tuple[Calibration, ColourBounds]:
    """Label under ``bounds``, narrowed to the beads labelled while the skin or lips hide
    some (each narrowing may uncover more); the first refusal is raised when none passes."""
    err: CalibrationFailed | None = None
    for attempt in range(3):
        try:
            return label(image, bounds, None), bounds
        except CalibrationFailed as e:
            err = err or e
            if attempt == 2 or e.partial is None or len(e.partial[0]) < 8:
                raise err from None
            try:
                tight = colour_calibration.tighten(
                    image,
                    e.partial[0],
                    bead_radii(e.partial[1]),
                    bounds,
                    missing=N_MARKERS - len(e.partial[0]),
                )
            except colour_calibration.IndistinctColour:
                # a partial labelling may hold wrong beads: only a complete one
                # may say the colour cannot be told from skin
                raise err from None
            if tight == bounds:
                raise err from None
            bounds = tight
    raise AssertionError("unreachable")  # the loop returns or raises on its last attempt


def _hinted(e: CalibrationFailed) -> CalibrationFailed:
    """A refusal of a colour near skin, with the advice to change colour if it persists
    (a refusal that already says to use green or blue is left as it is)."""
    if isinstance(e, ColourRefused) or "green or blue" in str(e):
        return e
    out = CalibrationFailed(f"{e}; {WARM_HINT}")
    out.partial = e.partial
    return out


def skin_between(image, neutral) -> np.ndarray:
    """HSV pixels (m, 3) of the skin measured between the beads: the forehead, glabella,
    cheeks and nose bridge patches of :func:`face_presence.patch_centres`."""
    m = np.asarray(neutral, float)
    h, w = image.shape[:2]
    r = int(max(1, round(0.03 * abs(m[7, 0] - m[2, 0]))))
    out = []
    for x, y in patch_centres(m):
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        x0, x1 = int(max(0, x - r)), int(min(w, x + r + 1))
        y0, y1 = int(max(0, y - r)), int(min(h, y + r + 1))
        if x1 > x0 and y1 > y0:
            out.append(np.ascontiguousarray(image[y0:y1, x0:x1]).reshape(-1, 3))
    if not out:
        return np.zeros((0, 3), int)
    px = np.concatenate(out).reshape(1, -1, 3)
    return cv2.cvtColor(px, cv2.COLOR_BGR2HSV)[0].astype(int)


def warm_calibration(image, hue: int, label: Labeller = default_label) -> Found:
    """Calibrate beads of ``hue``, a colour near skin, the careful way
    (:mod:`tracker_server.vision.colour_learning`, steps 2-7).

    Raises
    ------
    ColourRefused
        The beads were labelled but no colour bounds tell them from the skin or lips,
        or one of them does not stand out from what surrounds it.
    CalibrationFailed
        Otherwise (beads missing, no face, ambiguous).
    """
    small, k = colour_learning.working_copy(image)
    hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
    beads = colour_learning.warm_candidates(hsv, hue)
    if k > 1:
        beads = Blobs(beads.centre * k + (k - 1) / 2, beads.area * k * k, beads.box * k, beads.clipped)
    if len(beads) < 3:
        raise CalibrationFailed(
            f"found {len(beads)} of {N_MARKERS} markers; no beads of hue {hue} stand out from the "
            "skin around them; check the lighting"
        )
    first = label(image, ColourBounds(((hue - 12) % 180, 90, 40), ((hue + 12) % 180, 255, 255)), beads)
    radii = bead_radii(first.extent)
    # the saturation floor starts no lower than the beads need: tracking with a floor far
    # below the beads' own takes in their rims where they blend into the skin, unevenly
    sat = float(np.median(colour_learning.bead_colours(image, first.neutral, radii)[:, 1]))
    s_min = int(max(colour_learning.LEVELS[0], min(MIN_SAT, 0.6 * sat)))
    base = ColourBounds(
        ((hue - colour_learning.HUE_WINDOW) % 180, s_min, colour_learning.MIN_V),
        ((hue + colour_learning.HUE_WINDOW) % 180, 255, 255),
    )
    skin = skin_between(image, first.neutral)
    # the tightest bounds under which tracking still sees every bead whole: JPEG's
    # half-resolution colour smears small beads into the lips, and bounds that pass
    # none of the lips may keep only fragments of them
    tight: ColourBounds | None = None
    cal: Calibration | None = None
    failure: CalibrationFailed | None = None
    for max_pass in LOOSER:
        try:
            box = colour_calibration.tighten(image, first.neutral, radii, base, extra=skin, max_pass=max_pass)
        except colour_calibration.IndistinctColour as e:
            failure = failure or ColourRefused(str(e))
            continue
        if box == tight:
            continue
        tight = box
        try:
            cal = confirm(image, first, tight)
            break
        except ColourRefused as e:
            failure = failure or e
    if cal is None or tight is None:
        raise failure or ColourRefused(
            "the bead colour cannot be told from the skin; use green or blue beads"
        )
    doubt = colour_learning.check_beads(image, cal.neutral, bead_radii(cal.extent))
    if doubt:
        err = ColourRefused(doubt) if "green or blue" in doubt else CalibrationFailed(doubt)
        err.partial = (cal.neutral, cal.extent)  # all 14 labelled: the reason worth telling
        raise err
    return Found(cal, tight, True)


def confirm(image, first: Calibration, bounds: ColourBounds) -> Calibration:
    """The labelled beads as tracking will see them under ``bounds``: each searched for
    around its place as a tracking region would be; each must be found there, one
    round blob of about its size (not merged with the lips or skin around it).

    Returns
    -------
    Calibration
        The same beads with the centres, areas and sizes measured under ``bounds``.

    Raises
    ------
    ColourRefused
        A bead is not found, or found merged with what surrounds it.
    """
    h, w = image.shape[:2]
    radii = bead_radii(first.extent)
    window = int(max(15, round(min(w, h) * 0.12))) | 1
    rows = []
    for k, ((x, y), r) in enumerate(zip(first.neutral, radii)):
        m = 3 * r + 4
        rect = (int(max(0, x - m)), int(max(0, y - m)), int(min(w, x + m + 1)), int(min(h, y + m + 1)))
        blobs = search_image(image, bounds, rect, window=window, want=N_MARKERS, consistent=False)
        d = np.linalg.norm(blobs.centre - (x, y), axis=1) if len(blobs) else np.zeros(0)
        near = np.flatnonzero(d <= 0.5 * r + 1.0)
        if len(near) == 0:
            raise ColourRefused(
                f"with the colour learned from your beads (hsv_low {list(bounds.low)}, hsv_high "
                f"{list(bounds.high)}) the bead at {PERFORMER_NAMES[k]} is lost in the skin or lips "
                "around it; use green or blue beads"
            )
        j = int(near[np.argmin(d[near])])
        if not 0.15 <= blobs.area[j] / max(first.area[k], 1.0) <= 4.0:
            raise ColourRefused(
                f"with the colour learned from your beads the bead at {PERFORMER_NAMES[k]} merges with "
                "the skin or lips around it; use green or blue beads"
            )
        rows.append(blobs.take([j]))
    return Calibration.of_blobs(Blobs.concat(rows))
