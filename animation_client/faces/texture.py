"""The default morph face: a 512x512 face painted by this module, and its conformation points.

The painting is deterministic, so the shipped PNG and points JSON can be
regenerated (``python -m animation_client.faces.texture``) and a test checks that
the shipped files match. The lips meet along a dark line, as a photographed
mouth does; when they part, the morph draws the mouth's inside there
(morph_face.py).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from animation_client.faces.points import ASSETS, Conformation, save_points

SIZE = 512
DEFAULT_TEXTURE = ASSETS / "default_face.png"
# The face is painted on a DESIGN x DESIGN canvas, the head at OFFSET, then scaled to
# SIZE: room around the head for it to move in, a neck and shoulders below it.
DESIGN = 656
OFFSET = np.array([72.0, 24.0])

# Marker positions on the painted face, design pixels (x, y) before OFFSET, marker order.
_DESIGN_POINTS = np.array(
    [
        [208, 142],
        [304, 142],  # forehead L, R
        [142, 212],
        [182, 197],
        [224, 207],  # left brow outer, middle, inner
        [288, 207],
        [330, 197],
        [370, 212],  # right brow inner, middle, outer
        [166, 300],
        [346, 300],  # cheekbones
        [212, 388],
        [300, 388],  # mouth corners
        [256, 377],
        [256, 403],  # top lip centre, bottom lip centre
    ],
    dtype=float,
)
POINTS = (_DESIGN_POINTS + OFFSET) * (SIZE / DESIGN)  # texture pixels
SHIRT = (44, 58, 78)

SKIN = (222, 184, 160)  # RGB
BROW = (70, 45, 30)
LIP = (178, 70, 78)
BACKDROP = (86, 110, 140)
HAIR = (96, 62, 38)


def _poly(img, pts, colour, aa=True):
    cv2.fillPoly(
        img,
        [np.round(np.asarray(pts) * 16).astype(np.int32)],
        colour,
        cv2.LINE_AA if aa else cv2.LINE_8,
        shift=4,
    )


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
        RGBA, row 0 at the top, opaque.
    """
    D = DESIGN
    ox, oy = OFFSET
    P = _DESIGN_POINTS + OFFSET

    def o(*xy):
        return (xy[0] + ox, xy[1] + oy)

    def oi(x, y):
        return (int(round(x + ox)), int(round(y + oy)))

    yy, xx = np.mgrid[0:D, 0:D].astype(float)
    img = np.empty((D, D, 3), float)
    # Backdrop: a soft vertical gradient with a light halo behind the head.
    g = (yy / D)[..., None]
    halo = np.exp(-(((xx - 256 - ox) / 330) ** 2 + ((yy - 282 - oy) / 330) ** 2))[..., None]
    img[:] = np.array(BACKDROP) * (1.1 - 0.3 * g) * (0.9 + 0.2 * halo)
    out = np.clip(img, 0, 255).astype(np.uint8)
    # Shoulders and a shirt below the head, then the neck (shaded under the jaw).
    shoulders = np.concatenate(
        [
            _curve(o(-72, D), o(-40, 560), o(110, 540)),
            _curve(o(110, 540), o(256, 500), o(402, 540)),
            _curve(o(402, 540), o(552, 560), o(584, D)),
            [o(584, D + 10), o(-72, D + 10)],
        ]
    )
    _poly(out, shoulders, SHIRT)
    neck = np.concatenate(
        [
            _curve(o(196, 400), o(200, 500), o(184, 556)),
            _curve(o(184, 556), o(256, 590), o(328, 556)),
            _curve(o(328, 556), o(312, 500), o(316, 400)),
        ]
    )
    _poly(out, neck, tuple(int(c * 0.86) for c in SKIN))
    yy_ = yy - oy
    xx_ = xx - ox
    # Hair behind the head, down to the ears: no backdrop shows between head and hair.
    back = (((xx_ - 256) / 166) ** 2 + ((yy_ - 205) / 165) ** 2 < 1) & (yy_ < 300)
    out[back] = tuple(int(c * 0.8) for c in HAIR)
    # Head: an egg shape with shading towards the rim.
    cx, cy = 256.0, 282.0
    rx = np.where(yy_ < cy, 158.0, 158.0 - 40.0 * ((yy_ - cy) / 205.0) ** 2)
    r = np.sqrt(((xx_ - cx) / rx) ** 2 + ((yy_ - cy) / 205.0) ** 2)
    head = r < 1.0
    shade = np.clip(1.06 - 0.28 * r**3 - 0.05 * (xx_ - cx) / 160.0, 0.6, 1.1)[..., None]
    out = np.where(head[..., None], np.clip(np.array(SKIN) * shade, 0, 255), out).astype(np.uint8)
    # Hair over the top of the head, with volume above it and at the temples.
    hair = np.concatenate(
        [
            _curve(o(92, 240), o(80, 30), o(256, 44)),
            _curve(o(256, 44), o(432, 30), o(420, 240)),
            _curve(o(420, 240), o(400, 120), o(300, 112)),
            _curve(o(300, 112), o(256, 96), o(212, 112)),
            _curve(o(212, 112), o(112, 120), o(92, 240)),
        ]
    )
    _poly(out, hair, HAIR)
    # Ears.
    for sx in (-1, 1):
        cv2.ellipse(
            out,
            oi(256 + sx * 160, 292),
            (16, 34),
            0,
            0,
            360,
            tuple(int(c * 0.92) for c in SKIN),
            -1,
            cv2.LINE_AA,
        )
    # Eyes: whites, iris, pupil, upper lid line.
    for ex in (186, 326):
        cv2.ellipse(out, oi(ex, 250), (27, 13), 0, 0, 360, (245, 245, 240), -1, cv2.LINE_AA)
        cv2.circle(out, oi(ex, 250), 10, (80, 110, 70), -1, cv2.LINE_AA)
        cv2.circle(out, oi(ex, 250), 4, (20, 20, 20), -1, cv2.LINE_AA)
        cv2.ellipse(out, oi(ex, 250), (28, 14), 0, 180, 360, (90, 60, 50), 2, cv2.LINE_AA)
    # Brows: thick tapered strokes through the brow points.
    for a, b, c in ((2, 3, 4), (7, 6, 5)):
        top = _curve(P[a] + (0, -3), P[b] + (0, -9), P[c] + (0, -6))
        bot = _curve(P[c] + (0, 6), P[b] + (0, 5), P[a] + (0, 2))
        _poly(out, np.concatenate([top, bot]), BROW)
    # Nose: shading and nostrils.
    nose = np.concatenate(
        [
            _curve(o(244, 250), o(238, 320), o(226, 338)),
            _curve(o(226, 338), o(256, 352), o(286, 338)),
            _curve(o(286, 338), o(274, 320), o(268, 250)),
        ]
    )
    _poly(out, nose, tuple(int(c * 0.9) for c in SKIN))
    for nx in (242, 270):
        cv2.ellipse(out, oi(nx, 340), (7, 4), 0, 0, 360, (120, 80, 70), -1, cv2.LINE_AA)
    # Lips: upper with a cupid's bow, lower fuller; a slit between them.
    L, R = P[10], P[11]
    slit_y = (P[12, 1] + P[13, 1]) / 2
    upper = np.concatenate(
        [
            _curve(L, o(228, 374), o(246, 371)),
            _curve(o(246, 371), o(256, 375), o(266, 371)),
            _curve(o(266, 371), o(284, 374), R),
            _curve(R, (256 + ox, slit_y + 2), L),
        ]
    )
    lower = np.concatenate(
        [
            _curve(L, (256 + ox, slit_y - 2), R),
            _curve(R, o(284, 410), o(256, 411)),
            _curve(o(256, 411), o(228, 410), L),
        ]
    )
    _poly(out, upper, LIP)
    _poly(out, lower, tuple(int(c * 1.08) for c in LIP))
    # A darker line where the lips meet, so the closed mouth reads as closed.
    c_y = 2 * slit_y - L[1]
    cv2.polylines(
        out, [np.round(_curve(L, (256 + ox, c_y), R)).astype(np.int32)], False, (110, 40, 45), 2, cv2.LINE_AA
    )
    rgba = cv2.resize(
        np.dstack([out, np.full((D, D), 255, np.uint8)]), (SIZE, SIZE), interpolation=cv2.INTER_AREA
    )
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


MAX_TEXTURE_PIXELS = 64 * 1024 * 1024  # 256 MiB as RGBA; a face texture needs far less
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
            seg = int.from_bytes(head[i + 2 : i + 4], "big")
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                return (
                    int.from_bytes(head[i + 7 : i + 9], "big"),
                    int.from_bytes(head[i + 5 : i + 7], "big"),
                )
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
        raise TextureError(
            f"texture image {p} is {size >> 20} MiB; use an image under {MAX_TEXTURE_BYTES >> 20} MiB"
        )
    dims = image_header_size(head)
    if dims is not None and dims[0] * dims[1] > MAX_TEXTURE_PIXELS:
        raise TextureError(
            f"texture image {p} is {dims[0]}x{dims[1]} pixels; use one of at "
            f"most {MAX_TEXTURE_PIXELS >> 20} megapixels (a face needs ~1)"
        )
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
    return small, (
        f"texture {w}x{h} exceeds this GPU's limit of {max_side} pixels per side; "
        f"drawn scaled down to {nw}x{nh}"
    )


if __name__ == "__main__":
    for f in write_assets():
        print(f, f.stat().st_size, "bytes")


def opaque_triangles(texture: np.ndarray, texcoords: np.ndarray, triangles: np.ndarray, margin: int = 2):
    """Which triangles of a textured mesh sample only fully opaque texels, shape (T,) bool.

    Those can be drawn without blending and look exactly the same (an opaque
    fragment replaces what is under it either way), which saves a software
    rasteriser reading back every pixel it covers. Each triangle's texel bounding
    box, grown by ``margin`` texels for the linear filter's reach, must hold no
    texel with alpha below 255.

    Parameters
    ----------
    texture : ndarray, shape (h, w, 4), uint8
        RGBA, row 0 at the top.
    texcoords : ndarray, shape (N, 2)
        Per-node (u, v) in [0, 1], v down (row 0 at v = 0).
    triangles : ndarray, shape (T, 3)
        Node indices.
    """
    h, w = texture.shape[:2]
    clear = (texture[..., 3] < 255).astype(np.int32)
    # summed-area table: clear texels in any box at four look-ups
    sat = np.zeros((h + 1, w + 1), np.int64)
    sat[1:, 1:] = clear.cumsum(axis=0).cumsum(axis=1)
    uv = np.asarray(texcoords, float)[np.asarray(triangles)]  # (T, 3, 2)
    x0 = np.clip(np.floor(uv[..., 0].min(axis=1) * w).astype(int) - margin, 0, w)
    x1 = np.clip(np.ceil(uv[..., 0].max(axis=1) * w).astype(int) + margin, 0, w)
    y0 = np.clip(np.floor(uv[..., 1].min(axis=1) * h).astype(int) - margin, 0, h)
    y1 = np.clip(np.ceil(uv[..., 1].max(axis=1) * h).astype(int) + margin, 0, h)
    n_clear = sat[y1, x1] - sat[y0, x1] - sat[y1, x0] + sat[y0, x0]
    return n_clear == 0
