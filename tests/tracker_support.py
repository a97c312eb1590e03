"""Small drawn faces for tracker tests: beads on a skin-coloured ellipse, exact ground truth."""

from __future__ import annotations

import cv2
import numpy as np

from tracker_server.vision.calibration import TEMPLATE

GREEN_BGR = (40, 200, 40)  # H ~60 in OpenCV HSV: inside the default bounds
SKIN_BGR = (120, 150, 200)
SHIFT = 4  # cv2 drawing with 1/16 px precision


def face_points(size=(320, 240), roll=0.0, shift=(0.0, 0.0), scale=1.0, neutral=None):
    """Neutral bead centres (14, 2) for a face centred in an image of ``size``."""
    w, h = size
    t = TEMPLATE if neutral is None else np.asarray(neutral, float)
    c = t.mean(axis=0)
    k = scale * (w / 640.0) if neutral is None else scale
    a = np.radians(roll)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    centre = np.array([w / 2, h / 2]) if neutral is None else c
    return (t - c) @ R.T * k + centre + np.asarray(shift)


def draw(
    points,
    size=(320, 240),
    radius=None,
    colour=GREEN_BGR,
    visible=None,
    noise=0.0,
    highlight=False,
    seed=0,
    extra=(),
    lips=None,
):
    """Image (h, w, 3) uint8 with anti-aliased beads at sub-pixel ``points``; ``lips`` (BGR):
    lips of that colour from corner to corner and from the top-lip bead to the bottom one."""
    w, h = size
    img = np.full((h, w, 3), (90, 90, 90), np.uint8)
    p = np.asarray(points, float)
    c = p.mean(axis=0)
    ax = (int(0.55 * (p[:, 0].max() - p[:, 0].min()) + 10), int(0.75 * (p[:, 1].max() - p[:, 1].min()) + 10))
    cv2.ellipse(img, (int(c[0]), int(c[1])), ax, 0, 0, 360, SKIN_BGR, -1, cv2.LINE_AA)
    if lips is not None:
        mouth = p[[10, 11, 12, 13]]
        mc = mouth.mean(axis=0)
        half = (int(0.5 * np.ptp(mouth[:, 0]) + 1), int(0.5 * np.ptp(mouth[2:, 1]) + 1))
        cv2.ellipse(img, (int(mc[0]), int(mc[1])), half, 0, 0, 360, lips, -1, cv2.LINE_AA)
    if radius is None:
        radius = max(1.5, 2.6 * w / 320)
    rad = np.broadcast_to(np.asarray(radius, float), (len(p),))
    for i, (x, y) in enumerate(p):
        if visible is not None and not visible[i]:
            continue
        r = rad[i] * (1.3 if i in (0, 1, 8, 9) else 1.0)
        cv2.circle(
            img, (int(round(x * 16)), int(round(y * 16))), int(round(r * 16)), colour, -1, cv2.LINE_AA, SHIFT
        )
        if highlight:
            cv2.circle(
                img,
                (int(round((x + r * 0.3) * 16)), int(round((y - r * 0.3) * 16))),
                int(round(r * 0.3 * 16)),
                (255, 255, 255),
                -1,
                cv2.LINE_AA,
                SHIFT,
            )
    for x, y, r, col in extra:
        cv2.circle(
            img, (int(round(x * 16)), int(round(y * 16))), int(round(r * 16)), col, -1, cv2.LINE_AA, SHIFT
        )
    if noise:
        rng = np.random.default_rng(seed)
        img = np.clip(img + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)
    return img


def posed(neutral, params=None, roll=0.0, shift=(0.0, 0.0), scale=1.0):
    """Marker positions: ``neutral`` (14, 2) with expression ``params`` (design.md maxima)
    applied in the face, then the face rolled, shifted and scaled about its centre."""
    from protocol.layout import FaceMetrics, denormalise

    n = np.asarray(neutral, float)
    pts = n if params is None else denormalise(params, n, FaceMetrics.from_neutral(n).maxima())
    c = n.mean(axis=0)
    a = np.radians(roll)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return (pts - c) @ R.T * scale + c + np.asarray(shift, float)


def zero_params():
    p = np.zeros((14, 2))
    p[[0, 1, 8, 9]] = np.nan
    return p


def read_video(path) -> list:
    """Every frame (h, w, 3) uint8 BGR of the video file ``path``."""
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    cap.release()
    return frames
