"""Pictures for the demo: side-by-side rows, a contact sheet, a video file, display detection.

Pure image functions over numpy arrays (BGR uint8, OpenCV's order) plus the
two I/O edges the demo needs: writing a video and asking whether a display is
there to open a window on.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import cv2
import numpy as np


def read_frames(path: Path) -> list[np.ndarray]:
    """Every frame of a video file, decoded (empty when it cannot be read)."""
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    return frames


def fit(image: np.ndarray, height: int) -> np.ndarray:
    """Scale ``image`` (h, w, 3) to ``height`` rows keeping its aspect ratio."""
    h, w = image.shape[:2]
    if h == height:
        return image
    return cv2.resize(
        image,
        (max(1, round(w * height / h)), height),
        interpolation=cv2.INTER_AREA if h > height else cv2.INTER_LINEAR,
    )


def label(image: np.ndarray, text: str, corner: str = "top") -> np.ndarray:
    """Write ``text`` on a dark strip at the top (or bottom) of a copy of ``image``."""
    out = image.copy()
    h = out.shape[0]
    y0 = 0 if corner == "top" else h - 22
    out[y0 : y0 + 22] = (out[y0 : y0 + 22] * 0.35).astype(np.uint8)
    cv2.putText(out, text, (6, y0 + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out


STRIP = 22  # height of a title or caption strip, pixels


def strip(text: str, width: int) -> np.ndarray:
    """A dark strip ``STRIP`` pixels tall with ``text`` on it (for titles and captions)."""
    out = np.full((STRIP, width, 3), 30, np.uint8)
    cv2.putText(out, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def side_by_side(panels: list[np.ndarray], titles: list[str], height: int = 360, gap: int = 4) -> np.ndarray:
    """Panels scaled to one height, joined left to right with a dark gap, each with its title
    in a strip above it (not over the picture), shape (STRIP + height, ..., 3)."""
    if not panels:
        raise ValueError("side_by_side needs at least one panel")
    parts = []
    for i, (p, t) in enumerate(zip(panels, titles)):
        if p.ndim == 2:
            p = cv2.cvtColor(p, cv2.COLOR_GRAY2BGR)
        elif p.shape[2] == 4:
            p = cv2.cvtColor(p, cv2.COLOR_BGRA2BGR)
        p = fit(p, height)
        parts.append(np.vstack([strip(t, p.shape[1]), p]))
        if i < len(panels) - 1:
            parts.append(np.full((height + STRIP, gap, 3), 30, np.uint8))
    return np.hstack(parts)


def pick_expressive(activity, k: int, rest: float = 0.3) -> list[int]:
    """``k`` frames worth looking at: the session after its opening neutral hold (up to
    the first frame whose activity exceeds ``rest`` times the session's 95th percentile:
    tracking noise is not an expression) cut into ``k`` equal stretches, and in each the
    frame with the most activity (expression and head motion) in its middle half.

    Parameters
    ----------
    activity : array_like, shape (n,)
        How far each frame is from neutral (any non-negative measure).
    """
    a = np.nan_to_num(np.asarray(activity, float))
    n = len(a)
    if n <= k:
        return list(range(n))
    moving = np.flatnonzero(a > rest * np.percentile(a, 95))
    start = int(moving[0]) if moving.size else 0
    if n - start < k:
        start = n - k
    edges = np.linspace(start, n, k + 1)
    picks = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        # The middle half of each stretch: picks stay apart, never two neighbours.
        a0 = int(round(lo + (hi - lo) / 4))
        a1 = max(int(round(hi - (hi - lo) / 4)), a0 + 1)
        picks.append(int(a0 + np.argmax(a[a0:a1])))
    return picks


def contact_sheet(
    frames: list[np.ndarray], captions: list[str], columns: int = 3, width: int = 1200
) -> np.ndarray:
    """A grid of frames (each scaled to ``width / columns``), each captioned in a strip
    below it (not over the picture)."""
    if not frames:
        raise ValueError("contact_sheet needs at least one frame")
    cell_w = width // columns
    cells = []
    for f, c in zip(frames, captions):
        h, w = f.shape[:2]
        cell = cv2.resize(f, (cell_w, max(1, round(h * cell_w / w))), interpolation=cv2.INTER_AREA)
        cells.append(np.vstack([cell, strip(c, cell_w)]))
    cell_h = max(c.shape[0] for c in cells)
    rows = []
    for r in range(0, len(cells), columns):
        row = [np.pad(c, ((0, cell_h - c.shape[0]), (0, 0), (0, 0))) for c in cells[r : r + columns]]
        row += [np.zeros((cell_h, cell_w, 3), np.uint8)] * (columns - len(row))
        rows.append(np.hstack(row))
    sheet = np.vstack(rows)
    return np.pad(sheet, ((2, 2), (2, 2), (0, 0)), constant_values=30)


def pick_evenly(n: int, k: int) -> list[int]:
    """``k`` indices spread evenly over ``range(n)`` (all of them when n <= k)."""
    if n <= k:
        return list(range(n))
    return [round(i * (n - 1) / (k - 1)) for i in range(k)]


class VideoOut:
    """An AVI (Motion-JPEG: every OpenCV build has it) opened on the first frame's size."""

    def __init__(self, path: Path, fps: float):
        self.path, self.fps = Path(path), fps
        self._w: cv2.VideoWriter | None = None
        self.frames = 0

    def write(self, frame: np.ndarray) -> None:
        if self._w is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            h, w = frame.shape[:2]
            self._w = cv2.VideoWriter(
                str(self.path), cv2.VideoWriter.fourcc(*"MJPG"), self.fps, (w - w % 2, h - h % 2)
            )
            if not self._w.isOpened():
                raise OSError(f"OpenCV cannot write {self.path} (MJPG/AVI)")
            self._size = (w - w % 2, h - h % 2)
        self._w.write(np.ascontiguousarray(frame[: self._size[1], : self._size[0]]))
        self.frames += 1

    def close(self) -> None:
        if self._w is not None:
            self._w.release()
            self._w = None


def display_available(env=None) -> bool:
    """True when DISPLAY (X11) or WAYLAND_DISPLAY names a display that accepts connections."""
    env = os.environ if env is None else env
    wl = env.get("WAYLAND_DISPLAY")
    if wl:
        path = wl if wl.startswith("/") else os.path.join(env.get("XDG_RUNTIME_DIR", ""), wl)
        if _connects_unix(path):
            return True
    d = env.get("DISPLAY")
    if not d:
        return False
    host, _, rest = d.rpartition(":")
    num = rest.split(".")[0]
    if not num.isdigit():
        return False
    if host in ("", "unix"):
        return _connects_unix(f"/tmp/.X11-unix/X{num}")
    try:
        with socket.create_connection((host, 6000 + int(num)), 0.5):
            return True
    except OSError:
        return False


def _connects_unix(path: str) -> bool:
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(0.5)
            s.connect(path)
            return True
    except OSError:
        return False
