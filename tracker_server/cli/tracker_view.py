"""What the tracker sees, drawn for a person: the preview window and the debug video.

One pure function over arrays: the camera image with the search regions, the
beads found (labelled by number, predicted ones hollow), the calibration state
and the sentence that says what the tracker is waiting for. Left and right in
that sentence are the performer's own (see :data:`protocol.layout.PERFORMER_NAMES`).
"""

from __future__ import annotations

import textwrap

import cv2
import numpy as np

from protocol.layout import REFERENCE

FONT = cv2.FONT_HERSHEY_SIMPLEX
REGION_BGR = (255, 200, 0)
FOUND_BGR = (0, 230, 255)
PREDICTED_BGR = (0, 80, 255)
STATUS_BGR = {"tracked": (80, 220, 80), "calibrated": (255, 255, 0)}
WAIT_BGR = (0, 170, 255)
STATE_WORDS = {
    "tracked": "tracking",
    "calibrated": "calibrated",
    "dropped": "lost this frame",
    "searching": "looking for beads",
}


def _panel(img, lines, top: bool, colour, scale: float):
    """Text lines on a dark backing band at the top or bottom of ``img`` (in place)."""
    if not lines:
        return
    h, w = img.shape[:2]
    (_, th), base = cv2.getTextSize("Ag", FONT, scale, 1)
    step = th + base + 4
    band = step * len(lines) + 6
    y0 = 0 if top else h - band
    roi = img[y0 : y0 + band]
    roi[:] = (roi * 0.35).astype(np.uint8)
    for k, line in enumerate(lines):
        cv2.putText(img, line, (6, y0 + 4 + th + k * step), FONT, scale, colour, 1, cv2.LINE_AA)


def draw_tracker_view(
    image, result, *, countdown: str = "", keys: str = "", frame_number: bool = False
) -> np.ndarray:
    """A copy of ``image`` showing what the tracker made of it.

    Parameters
    ----------
    image : ndarray, shape (h, w, 3), uint8, or a camera frame
        The BGR camera frame; a frame of :mod:`tracker_server.capture.frames`
        (a webcam's or a video file's Motion JPEG) is decoded whole.
    result : tracker_server.pipeline.FrameResult
        The pipeline's output for that frame (markers ``(14, 2)`` as ``(x, y)``
        px with NaN where unknown, ``predicted``, ``regions``, ``status``, ``reason``).
    countdown : str
        A recalibration countdown to show large in the middle ("" for none).
    keys : str
        A line listing the keys the viewer answers to ("" for none).
    frame_number : bool
        Start the status line with the frame number (the debug video).

    Returns
    -------
    ndarray, shape (h, w, 3), uint8
    """
    if not isinstance(image, np.ndarray):
        image = image.full()  # the pipeline decoded only around the beads
    out = np.array(image, dtype=np.uint8, copy=True)
    h, w = out.shape[:2]
    scale = max(0.35, min(0.7, w / 1400))
    ring = max(4, int(round(w / 110)))
    for rect in result.regions:
        x0, y0, x1, y1 = (int(v) for v in rect)
        cv2.rectangle(out, (x0, y0), (x1 - 1, y1 - 1), REGION_BGR, 1)
    for i, p in enumerate(result.markers):
        if not np.isfinite(p).all():
            continue
        c = (int(round(p[0])), int(round(p[1])))
        pred = bool(result.predicted[i])
        colour = PREDICTED_BGR if pred else FOUND_BGR
        r = ring + (2 if i in REFERENCE else 0)
        cv2.circle(out, c, r, colour, 1 if pred else 2, cv2.LINE_AA)
        cv2.putText(out, str(i), (c[0] + r + 1, c[1] - r), FONT, scale * 0.8, colour, 1, cv2.LINE_AA)
    state = STATE_WORDS.get(result.status, result.status)
    head = f"{result.index} " if frame_number else ""
    reason = result.reason
    # The reasons come worded for a log line ("searching: ...", "looking for beads: ..."):
    # the state word already heads the band, so it is not said twice.
    for prefix in ("calibration: ", "searching: ", f"{state}: "):
        if reason.startswith(prefix):
            reason = reason[len(prefix) :]
    text = f"{head}{state}" + (f": {reason}" if reason else "")
    width_chars = max(30, int(w / (scale * 19)))
    lines = textwrap.wrap(text, width_chars)[:3]
    colour = STATUS_BGR.get(result.status, WAIT_BGR)
    _panel(out, lines, top=True, colour=colour, scale=scale)
    if keys:
        _panel(out, [keys], top=False, colour=(230, 230, 230), scale=scale * 0.9)
    if countdown:
        # Big, but in the lower third: the performer still sees their own face.
        big = scale * 1.5
        wrapped = textwrap.wrap(countdown, max(12, int(w / (big * 19))))
        for k, line in enumerate(wrapped):
            (tw, th), _ = cv2.getTextSize(line, FONT, big, 2)
            y = int(h * 0.78) + (k - len(wrapped) + 1) * int(th * 1.7)
            x = max(4, (w - tw) // 2)
            cv2.rectangle(out, (x - 6, y - th - 8), (x + tw + 6, y + 8), (0, 0, 0), -1)
            cv2.putText(out, line, (x, y), FONT, big, (255, 255, 255), 2, cv2.LINE_AA)
    return out
