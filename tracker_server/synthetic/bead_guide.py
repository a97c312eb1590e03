"""The bead guide picture: where the 14 beads go, named in the performer's terms.

The face is the synthetic performer's neutral, frontal frame (the same head,
bead sites and bead sizes the tracker is tested on), rendered large, with each
bead circled and labelled. The camera sees the performer as another person
does, so beads on the performer's *right* appear on the *left* of the image:
the labels say "your right ..." there. Reference beads (forehead, cheekbones)
are drawn with a double ring: they are the larger ones.

``python scripts/make_bead_guide.py`` writes it to docs/beads.png.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from protocol.layout import REFERENCE, performer_name
from tracker_server.synthetic import face as sf
from tracker_server.synthetic.performer import SCENARIOS, SyntheticPerformer

MARGIN = 300  # px of label column on each side of the face
LABEL_BGR = (40, 40, 40)
RING_BGR = (30, 30, 200)
PAPER_BGR = (250, 250, 250)
HEADER, FOOTER = 48, 36


def _label_slots(markers, side, top, bottom):
    """Vertical positions for one column of labels, spread out.

    Labels are ordered by the bead's direction from the face's centre, top to
    bottom, so that the leader lines fan out and never cross.
    """
    centre = markers.mean(axis=0)
    order = sorted(
        side, key=lambda m: np.arctan2(markers[m][1] - centre[1], abs(markers[m][0] - centre[0]) + 1e-9)
    )
    ys = np.linspace(top, bottom, len(order))
    return dict(zip(order, ys))


def render_guide(size: int = 560) -> np.ndarray:
    """The guide picture, ``(size + HEADER + FOOTER, size + 2 * MARGIN, 3)`` uint8 BGR.

    Parameters
    ----------
    size : int
        Height (and width) of the face panel in pixels, at least 240.
    """
    if size < 240:
        raise ValueError(f"size {size} is too small for a readable guide; use at least 240")
    clean = dataclasses.replace(SCENARIOS["calm"], noise=0.0)  # no sensor noise on paper
    frame = SyntheticPerformer(clean, seed=0, size=(size, size), n_frames=1).frame(0)
    face = frame.image.copy()
    markers = frame.markers
    radii = frame.radii
    assert radii is not None, "the synthetic performer renders every bead with its radius"
    h, w = face.shape[:2]
    img = np.full((h + HEADER + FOOTER, w + 2 * MARGIN, 3), PAPER_BGR, np.uint8)
    img[HEADER : HEADER + h, MARGIN : MARGIN + w] = face
    pts = markers + (MARGIN, HEADER)
    image_left = [m for m in range(len(markers)) if markers[m][0] < w / 2 - 1]
    image_right = [m for m in range(len(markers)) if markers[m][0] > w / 2 + 1]
    middle = [m for m in range(len(markers)) if m not in image_left and m not in image_right]
    # The lip beads sit on the midline: their labels go in the right column's lower part.
    slots = {
        **_label_slots(markers, image_left, HEADER + 0.1 * h, HEADER + 0.9 * h),
        **_label_slots(markers, image_right + middle, HEADER + 0.1 * h, HEADER + 0.9 * h),
    }
    font = cv2.FONT_HERSHEY_SIMPLEX
    for m in range(len(markers)):
        x, y = pts[m]
        r = float(radii[m]) + 4
        cv2.circle(img, (int(round(x)), int(round(y))), int(round(r)), RING_BGR, 2, cv2.LINE_AA)
        if m in REFERENCE:
            cv2.circle(img, (int(round(x)), int(round(y))), int(round(r + 5)), RING_BGR, 1, cv2.LINE_AA)
        text = f"m{m} {performer_name(m)}" + (" (large)" if m in REFERENCE else "")
        on_left = m in image_left
        ty = int(slots[m])
        (tw, th), _ = cv2.getTextSize(text, font, 0.45, 1)
        tx = MARGIN - 14 - tw if on_left else MARGIN + w + 14
        anchor = (MARGIN - 8, ty - th // 2) if on_left else (MARGIN + w + 8, ty - th // 2)
        cv2.line(
            img, anchor, (int(round(x - r if on_left else x + r)), int(round(y))), RING_BGR, 1, cv2.LINE_AA
        )
        cv2.putText(img, text, (tx, ty), font, 0.45, LABEL_BGR, 1, cv2.LINE_AA)
    title = "facecast beads, as the camera sees you (not mirrored)"
    (tw, _), _ = cv2.getTextSize(title, font, 0.7, 2)
    cv2.putText(img, title, ((img.shape[1] - tw) // 2, 30), font, 0.7, LABEL_BGR, 2, cv2.LINE_AA)
    note = (
        f"small beads {2 * sf.EXPRESSION_BEAD_RADIUS:.0f} mm, large (double ring) beads "
        f"{2 * sf.REFERENCE_BEAD_RADIUS:.0f} mm across; m0..m13 are the tracker's numbers"
    )
    (tw, _), _ = cv2.getTextSize(note, font, 0.5, 1)
    cv2.putText(img, note, ((img.shape[1] - tw) // 2, HEADER + h + 24), font, 0.5, LABEL_BGR, 1, cv2.LINE_AA)
    cv2.putText(img, "YOUR RIGHT side", (MARGIN // 2 - 70, HEADER + 20), font, 0.6, RING_BGR, 2, cv2.LINE_AA)
    cv2.putText(
        img,
        "YOUR LEFT side",
        (MARGIN + w + MARGIN // 2 - 70, HEADER + 20),
        font,
        0.6,
        RING_BGR,
        2,
        cv2.LINE_AA,
    )
    return img
