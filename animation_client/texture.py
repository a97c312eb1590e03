"""The default morph face: a 512x512 face painted by this module, and its conformation points.

The painting is deterministic, so the shipped PNG and points JSON can be
regenerated (``python -m animation_client.texture``) and a test checks that
the shipped files match. The mouth slit between the lips is transparent
(alpha 0): when the lips part, the morph stretches the slit and the mouth
interior layer drawn behind the grid shows through, instead of stretched lips.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .points import ASSETS, Conformation, save_points

SIZE = 512
DEFAULT_TEXTURE = ASSETS / "default_face.png"

# Marker positions on the painted face, texture pixels (x, y), marker order.
POINTS = np.array([
    [208, 142], [304, 142],                   # forehead L, R
    [142, 212], [182, 197], [224, 207],       # left brow outer, middle, inner
    [288, 207], [330, 197], [370, 212],       # right brow inner, middle, outer
    [166, 300], [346, 300],                   # cheekbones
    [212, 388], [300, 388],                   # mouth corners
    [256, 377], [256, 403],                   # top lip centre, bottom lip centre
], dtype=float)

SKIN = (222, 184, 160)    # RGB
BROW = (70, 45, 30)
LIP = (178, 70, 78)
BACKDROP = (86, 110, 140)
HAIR = (60, 40, 28)


def _poly(img, pts, colour, aa=True):
    cv2.fillPoly(img, [np.round(np.asarray(pts) * 16).astype(np.int32)], colour,
                 cv2.LINE_AA if aa else cv2.LINE_8, shift=4)


def _curve(p0, p1, p2, n=24):
    """Quadratic Bezier from p0 to p2 pulled towards p1, shape (n, 2)."""
    t = np.linspace(0, 1, n)[:, None]
    p0, p1, p2 = (np.asarray(p, float) for p in (p0, p1, p2))
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * p1 + t * t * p2


def paint_face(size: int = SIZE) -> np.ndarray:
    """Paint the default face.

    Returns
    -------
    ndarray, shape (size, size, 4), uint8
        RGBA, row 0 at the top; alpha 0 only in the mouth slit.
    """
    s = size / SIZE
    yy, xx = np.mgrid[0:SIZE, 0:SIZE].astype(float)
    img = np.empty((SIZE, SIZE, 3), float)
    # Backdrop: a soft vertical gradient.
    g = (yy / SIZE)[..., None]
    img[:] = np.array(BACKDROP) * (1.1 - 0.3 * g)
    # Head: an egg shape with shading towards the rim.
    cx, cy = 256.0, 282.0
    rx = np.where(yy < cy, 158.0, 158.0 - 40.0 * ((yy - cy) / 205.0) ** 2)
    r = np.sqrt(((xx - cx) / rx) ** 2 + ((yy - cy) / 205.0) ** 2)
    head = r < 1.0
    shade = np.clip(1.06 - 0.28 * r ** 3 - 0.05 * (xx - cx) / 160.0, 0.6, 1.1)[..., None]
    img = np.where(head[..., None], np.array(SKIN) * shade, img)
    out = np.clip(img, 0, 255).astype(np.uint8)
    # Hair cap over the top of the head.
    hair = np.concatenate([_curve((96, 230), (100, 40), (256, 62)),
                           _curve((256, 62), (412, 40), (416, 230)),
                           _curve((416, 230), (392, 120), (300, 112)),
                           _curve((300, 112), (256, 96), (212, 112)),
                           _curve((212, 112), (120, 120), (96, 230))])
    _poly(out, hair, HAIR)
    # Ears.
    for sx in (-1, 1):
        cv2.ellipse(out, (int(256 + sx * 160), 292), (16, 34), 0, 0, 360,
                    tuple(int(c * 0.92) for c in SKIN), -1, cv2.LINE_AA)
    # Eyes: whites, iris, pupil, upper lid line.
    for ex in (186, 326):
        cv2.ellipse(out, (ex, 250), (27, 13), 0, 0, 360, (245, 245, 240), -1, cv2.LINE_AA)
        cv2.circle(out, (ex, 250), 10, (80, 110, 70), -1, cv2.LINE_AA)
        cv2.circle(out, (ex, 250), 4, (20, 20, 20), -1, cv2.LINE_AA)
        cv2.ellipse(out, (ex, 250), (28, 14), 0, 180, 360, (90, 60, 50), 2, cv2.LINE_AA)
    # Brows: thick tapered strokes through the brow points.
    for a, b, c in ((2, 3, 4), (7, 6, 5)):
        top = _curve(POINTS[a] + (0, -3), POINTS[b] + (0, -9), POINTS[c] + (0, -6))
        bot = _curve(POINTS[c] + (0, 6), POINTS[b] + (0, 5), POINTS[a] + (0, 2))
        _poly(out, np.concatenate([top, bot]), BROW)
    # Nose: shading and nostrils.
    nose = np.concatenate([_curve((244, 250), (238, 320), (226, 338)),
                           _curve((226, 338), (256, 352), (286, 338)),
                           _curve((286, 338), (274, 320), (268, 250))])
    _poly(out, nose, tuple(int(c * 0.9) for c in SKIN))
    for nx in (242, 270):
        cv2.ellipse(out, (nx, 340), (7, 4), 0, 0, 360, (120, 80, 70), -1, cv2.LINE_AA)
    # Lips: upper with a cupid's bow, lower fuller; a slit between them.
    L, R = POINTS[10], POINTS[11]
    slit_y = (POINTS[12, 1] + POINTS[13, 1]) / 2
    upper = np.concatenate([_curve(L, (228, 374), (246, 371)), _curve((246, 371), (256, 375), (266, 371)),
                            _curve((266, 371), (284, 374), R),
                            _curve(R, (256, slit_y + 2), L)])
    lower = np.concatenate([_curve(L, (256, slit_y - 2), R), _curve(R, (284, 410), (256, 411)),
                            _curve((256, 411), (228, 410), L)])
    _poly(out, upper, LIP)
    _poly(out, lower, tuple(int(c * 1.08) for c in LIP))
    alpha = np.full((SIZE, SIZE), 255, np.uint8)
    # Symmetric about the mouth line (morph.mouth_line), 8 px tall at the centre.
    c_y = 2 * slit_y - L[1]
    slit = np.concatenate([_curve(L + (3, 0), (256, c_y - 8), R - (3, 0)),
                           _curve(R - (3, 0), (256, c_y + 8), L + (3, 0))])
    _poly(alpha, slit, 0)
    # A darker line where the lips meet, so the closed mouth reads as closed.
    cv2.polylines(out, [np.round(_curve(L, (256, c_y), R)).astype(np.int32)], False,
                  (110, 40, 45), 2, cv2.LINE_AA)
    rgba = np.dstack([out, alpha])
    if size != SIZE:
        rgba = cv2.resize(rgba, (size, size), interpolation=cv2.INTER_AREA)
    return rgba


def write_assets(directory: Path = ASSETS) -> tuple[Path, Path]:
    """Write the default face PNG and its points JSON into ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    png, js = directory / DEFAULT_TEXTURE.name, directory / "default_face.json"
    rgba = paint_face()
    cv2.imwrite(str(png), cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    save_points(js, Conformation(POINTS.copy(), (SIZE, SIZE)))
    return png, js


class TextureError(ValueError):
    """A texture image that cannot be used."""


MAX_TEXTURE_PIXELS = 64 * 1024 * 1024   # 256 MiB as RGBA; a face texture needs far less
MAX_TEXTURE_BYTES = 256 << 20


def image_header_size(head: bytes) -> tuple[int, int] | None:
    """``(w, h)`` from a PNG or JPEG header, or None when the format is another one.

    Read before decoding, so an image that declares 50000x50000 pixels is refused
    without allocating gigabytes.
    """
    if head[:8] == b"\x89PNG\r\n\x1a\n" and len(head) >= 24 and head[12:16] == b"IHDR":
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if head[:2] == b"\xff\xd8":
        i = 2
        while i + 9 < len(head):
            if head[i] != 0xFF:
                return None
            marker = head[i + 1]
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                i += 2
                continue
            seg = int.from_bytes(head[i + 2:i + 4], "big")
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                return (int.from_bytes(head[i + 7:i + 9], "big"),
                        int.from_bytes(head[i + 5:i + 7], "big"))
            i += 2 + seg
    return None


def load_texture(path: str | Path | None) -> np.ndarray:
    """RGBA texture, shape (h, w, 4) uint8, row 0 at the top (None: the default face).

    The default face is painted when its PNG is missing (e.g. an installation
    without package data), so the client always has a face.
    """
    if path is None:
        if not DEFAULT_TEXTURE.exists():
            return paint_face()
        path = DEFAULT_TEXTURE
    p = Path(path)
    if not p.is_file():
        raise TextureError(f"texture image {p} does not exist")
    try:
        size = p.stat().st_size
        with open(p, "rb") as f:
            head = f.read(1 << 16)
    except OSError as e:
        raise TextureError(f"cannot read texture image {p}: {e.strerror}") from None
    if size > MAX_TEXTURE_BYTES:
        raise TextureError(f"texture image {p} is {size >> 20} MiB; use an image under "
                           f"{MAX_TEXTURE_BYTES >> 20} MiB")
    dims = image_header_size(head)
    if dims is not None and dims[0] * dims[1] > MAX_TEXTURE_PIXELS:
        raise TextureError(f"texture image {p} is {dims[0]}x{dims[1]} pixels; use one of at "
                           f"most {MAX_TEXTURE_PIXELS >> 20} megapixels (a face needs ~1)")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise TextureError(f"texture image {p} is not an image OpenCV can read (use PNG or JPEG)")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGRA)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2BGRA)
    if img.dtype != np.uint8:
        img = (img / 257).astype(np.uint8)
    return cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA)


def fit_texture(texture: np.ndarray, max_side: int) -> tuple[np.ndarray, str | None]:
    """Scale ``texture`` down (aspect kept) so neither side exceeds ``max_side`` pixels.

    Parameters
    ----------
    texture : ndarray, shape (h, w, 4), uint8
    max_side : int
        The GPU's limit (GL_MAX_TEXTURE_SIZE of the context that will hold it).

    Returns
    -------
    texture : ndarray, shape (h', w', 4)
        The input itself when it fits.
    note : str or None
        What was done, for a warning; None when nothing was.
    """
    h, w = texture.shape[:2]
    if max_side <= 0 or (w <= max_side and h <= max_side):
        return texture, None
    f = max_side / max(w, h)
    nw, nh = max(1, min(max_side, int(w * f))), max(1, min(max_side, int(h * f)))
    small = cv2.resize(texture, (nw, nh), interpolation=cv2.INTER_AREA)
    return small, (f"texture {w}x{h} exceeds this GPU's limit of {max_side} pixels per side; "
                   f"drawn scaled down to {nw}x{nh}")


if __name__ == "__main__":
    for f in write_assets():
        print(f, f.stat().st_size, "bytes")
