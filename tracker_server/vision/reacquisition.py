"""Re-initialisation without the performer's help.

After a run of dropped frames (a hand over the face, a turn out of view) the
tracker finds the face with an OpenCV Haar cascade (shipped with OpenCV, no
download), searches for beads in and around it, and labels them against the
stored calibration (the same layout fit as calibration, with the performer's
own neutral face as the template). No face found means searching the whole
image. Tracking resumes once the reference markers and most of the others are
labelled; the rest start as predicted.
"""

from __future__ import annotations

import numpy as np

from protocol.layout import N_MARKERS, REFERENCE
from tracker_server.vision.calibration import Calibration, label_layout, search_image
from tracker_server.vision.face_presence import find_face
from tracker_server.vision.segmentation import ColourBounds


def reacquire(
    image, bounds: ColourBounds, cal: Calibration, window: int, step: int = 1, min_labelled=10
) -> tuple[np.ndarray | None, str]:
    """Find and label the markers again.

    Returns
    -------
    positions : ndarray, shape (14, 2) or None
        Labelled image positions (NaN where not found), None on failure.
    reason : str
        Why it failed ("" on success).
    """
    h, w = image.shape[:2]
    rects: list[tuple[int, int, int, int] | None] = []  # around the face found, then the whole image
    face = find_face(image)
    if face is not None:
        x0, y0, x1, y1 = face
        mx, my = (x1 - x0) // 2, (y1 - y0) // 2
        rects.append((max(0, x0 - mx), max(0, y0 - my), min(w, x1 + mx), min(h, y1 + my)))
    rects.append(None)
    reason = "no beads found"
    for rect in rects:
        cands = search_image(image, bounds, rect, window=window, step=step, want=N_MARKERS + 2)
        if len(cands) < 4:
            reason = f"searching: {len(cands)} bead-like blobs in view"
            continue
        lab = label_layout(cands.centre, cal.neutral, scale_range=(0.5, 2.0), tol=0.15)
        idx = lab.index
        n_ok = int((idx >= 0).sum())
        if (idx[list(REFERENCE)] >= 0).all() and n_ok >= min_labelled:
            pos = np.full((N_MARKERS, 2), np.nan)
            pos[idx >= 0] = cands.centre[idx[idx >= 0]]
            return pos, ""
        reason = "searching: " + lab.describe_missing()
    return None, reason
