"""Files that lie about themselves, for the tests and the attack benchmarks."""

from __future__ import annotations

import numpy as np


def jpeg_declaring(w: int, h: int, padding: int) -> bytes:
    """A small JPEG whose frame header, after ``padding`` bytes of APP1 segments, says w x h."""
    import cv2

    data = bytearray(cv2.imencode(".jpg", np.full((16, 16, 3), 128, np.uint8))[1].tobytes())
    sof = data.find(b"\xff\xc0")
    data[sof + 5 : sof + 9] = h.to_bytes(2, "big") + w.to_bytes(2, "big")
    app = b""
    while len(app) < padding:
        n = min(65533, padding - len(app))
        app += b"\xff\xe1" + (n + 2).to_bytes(2, "big") + b"\0" * n
    return bytes(data[:2]) + app + bytes(data[2:])
