"""The default morph face: a 512x512 face painted by this module, and its conformation points.

The painting is deterministic, so the shipped PNG and points JSON can be
regenerated (``python -m animation_client.faces.texture``) and a test checks that
the shipped files match. The mouth slit between the lips is transparent
(alpha 0): when the lips part, the morph stretches the slit and the mouth
interior layer drawn behind the grid shows through, instead of stretched lips.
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
        RGBA, row 0 at the top; alpha 0 only in the mouth slit.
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
    # The slit is cut at the final size, as the morph face expects it (morph_face.py).
    from animation_client.faces.morph_face import mouth_slit_edges

    top, bot = mouth_slit_edges(POINTS, 33)
    slit = np.concatenate([top, bot[::-1]])
    alpha = np.ascontiguousarray(rgba[..., 3])
    _poly(alpha, slit, 0)
    rgba[..., 3] = alpha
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


MAX_HEADER_SEGMENTS = 4096  # JPEG segments before the frame header; real files have a dozen


def image_header(f) -> tuple[int, int, int, str]:
    """``(w, h, bytes_per_pixel, kind)`` from an image file's header, without decoding it.

    ``f`` is a binary file object (read and seeked: a JPEG's frame header may lie after
    megabytes of metadata segments, which are skipped, not read). Formats: PNG, JPEG
    (every SOF type), BMP and WebP. ``bytes_per_pixel`` is what OpenCV decodes the image
    into (16-bit samples take two bytes). Anything else, or a header that ends or lies,
    is a :class:`TextureError`: an image whose size cannot be read before decoding is not
    decoded, so that no small file can make the decoder allocate gigabytes.
    """
    head = f.read(32)
    if head[:8] == b"\x89PNG\r\n\x1a\n":
        if len(head) < 26 or head[12:16] != b"IHDR":
            raise TextureError("a PNG whose first chunk is not its header (IHDR)")
        depth, colour = head[24], head[25]
        channels = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}.get(colour, 4)
        per = 2 if depth == 16 else 1
        return _u32be(head, 16), _u32be(head, 20), max(channels, 3 if colour == 3 else channels) * per, "PNG"
    if head[:2] == b"\xff\xd8":
        return _jpeg_header(f)
    if head[:2] == b"BM" and len(head) >= 30:
        w = int.from_bytes(head[18:22], "little", signed=True)
        h = int.from_bytes(head[22:26], "little", signed=True)
        return abs(w), abs(h), 4, "BMP"
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP" and len(head) >= 30:
        chunk = head[12:16]
        if chunk == b"VP8X":
            return (
                1 + int.from_bytes(head[24:27], "little"),
                1 + int.from_bytes(head[27:30], "little"),
                4,
                "WebP",
            )
        if chunk == b"VP8L":
            b = int.from_bytes(head[21:25], "little")
            return 1 + (b & 0x3FFF), 1 + ((b >> 14) & 0x3FFF), 4, "WebP"
        if chunk == b"VP8 ":
            return (
                int.from_bytes(head[26:28], "little") & 0x3FFF,
                int.from_bytes(head[28:30], "little") & 0x3FFF,
                4,
                "WebP",
            )
    raise TextureError(
        "not a PNG, JPEG, BMP or WebP image (the formats whose size is checked before decoding)"
    )


def _u32be(b: bytes, at: int) -> int:
    return int.from_bytes(b[at : at + 4], "big")


def _jpeg_header(f) -> tuple[int, int, int, str]:
    f.seek(2)
    for _ in range(MAX_HEADER_SEGMENTS):
        m = f.read(2)
        while len(m) == 2 and m[0] == 0xFF and m[1] == 0xFF:  # fill bytes
            m = m[1:] + f.read(1)
        if len(m) < 2 or m[0] != 0xFF:
            raise TextureError("a JPEG whose header is damaged or ends before its frame header")
        marker = m[1]
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:
            continue  # markers without a length
        if marker in (0xD9, 0xDA):
            raise TextureError("a JPEG without a frame header (SOF) before its image data")
        seg = f.read(2)
        if len(seg) < 2 or int.from_bytes(seg, "big") < 2:
            raise TextureError("a JPEG whose header is damaged or ends before its frame header")
        length = int.from_bytes(seg, "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            sof = f.read(6)
            if len(sof) < 6:
                raise TextureError("a JPEG whose frame header is cut short")
            precision, h, w, nc = (
                sof[0],
                int.from_bytes(sof[1:3], "big"),
                int.from_bytes(sof[3:5], "big"),
                sof[5],
            )
            if h == 0:
                raise TextureError("a JPEG whose height is given after its image data (DNL)")
            return w, h, max(3, nc) * (2 if precision > 8 else 1), "JPEG"
        f.seek(length - 2, 1)
    raise TextureError(f"a JPEG with more than {MAX_HEADER_SEGMENTS} segments before its frame header")


def image_header_size(head: bytes) -> tuple[int, int] | None:
    """``(w, h)`` from the bytes of a PNG, JPEG, BMP or WebP file, or None when they do not say."""
    import io

    try:
        w, h, _, _ = image_header(io.BytesIO(head))
    except TextureError:
        return None
    return w, h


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
        if size > MAX_TEXTURE_BYTES:
            raise TextureError(
                f"texture image {p} is {size >> 20} MiB; use an image under {MAX_TEXTURE_BYTES >> 20} MiB"
            )
        with open(p, "rb") as f:
            w, h, per_pixel, kind = image_header(f)
    except OSError as e:
        raise TextureError(f"cannot read texture image {p}: {e.strerror}") from None
    except TextureError as e:
        if str(e).startswith("texture image"):
            raise
        raise TextureError(f"texture image {p}: {e}; use a PNG or JPEG") from None
    # The decoder's buffer is w x h x per_pixel bytes (then RGBA, one byte a sample): both
    # stay within MAX_TEXTURE_PIXELS x 4 bytes.
    if w * h > MAX_TEXTURE_PIXELS or w * h * per_pixel > 4 * MAX_TEXTURE_PIXELS or w == 0 or h == 0:
        raise TextureError(
            f"texture image {p} is a {kind} of {w}x{h} pixels; use one of at "
            f"most {MAX_TEXTURE_PIXELS >> 20} megapixels (a face needs ~1)"
        )
    try:
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    except cv2.error:  # a header OpenCV refuses (e.g. a side beyond its own limit)
        img = None
    if img is None:
        raise TextureError(f"texture image {p} is not an image OpenCV can read (use PNG or JPEG)")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGRA)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2BGRA)
    if img.dtype != np.uint8:
        img = (img.astype(np.uint16, copy=False) >> 8).astype(np.uint8)  # 16-bit: no float copy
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
