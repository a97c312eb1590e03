"""Drawing the synthetic performer: skin texture, shaded head, beads, hand, degradations.

Everything here turns geometry from :mod:`tracker_server.synthetic.face` into
BGR pixels. Speed matters (a live 30 fps source): the skin texture and the
background are drawn once, the head is ray-cast on a coarse grid (every
``GRID`` px) and the texture is resampled with ``cv2.remap`` inside the head's
bounding box only; beads are drawn in their own small boxes.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from tracker_server.synthetic import face as sf

GRID = 10  # coarse ray-casting step, px
TEX_PPM = 2.0  # texture pixels per mm
# Palette: every surface but the beads stays below S ~ 75 (OpenCV HSV), so even
# red beads (hue next to skin's) separate by saturation with a margin for a
# tracker's looser region-growing bounds.
SKIN_BGR = (158, 183, 222)  # H 12, S 74
HAIR_BGR = (36, 40, 50)  # S 71
BROW_BGR = (44, 49, 62)  # S 74
LIP_BGR = (128, 124, 176)  # S 75
MOUTH_BGR = (40, 38, 52)  # S 69
HAND_BGR = (150, 172, 212)  # H 11, S 74
SHIRT_BGR = (120, 100, 88)


def _hsv_to_bgr(hsv) -> np.ndarray:
    px = np.array([[list(hsv)]], np.uint8)
    return cv2.cvtColor(px, cv2.COLOR_HSV2BGR)[0, 0].astype(np.float32)


@lru_cache(maxsize=2)
def skin_texture() -> np.ndarray:
    """The face's albedo in head-frame ``(x, y)``: pixel ``(row, col) = ((y + b), (x + a)) * TEX_PPM``.

    Static features only (eye sockets, nostrils, hairline, cheeks); brows and lips
    follow the beads and the eyes move, and they are drawn per frame.
    """
    a, b = sf.HEAD_A, sf.HEAD_B
    w, h = int(2 * a * TEX_PPM), int(2 * b * TEX_PPM)
    tex = np.empty((h, w, 3), np.float32)
    tex[:] = SKIN_BGR
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    x = xs / TEX_PPM - a
    y = ys / TEX_PPM - b

    def blend(mask, colour):
        tex[:] = tex * (1 - mask[..., None]) + np.float32(colour) * mask[..., None]

    def soft(mask_u8, sigma_mm):
        k = sigma_mm * TEX_PPM
        return cv2.GaussianBlur(mask_u8.astype(np.float32), (0, 0), k)

    def pt(xm, ym):
        return (int(round((xm + a) * TEX_PPM * 16)), int(round((ym + b) * TEX_PPM * 16)))

    def axes(am, bm):
        return (int(round(am * TEX_PPM * 16)), int(round(bm * TEX_PPM * 16)))

    # Rosy cheeks.
    cheeks = np.exp(-0.5 * (((np.abs(x) - 40) / 14) ** 2 + ((y - 20) / 12) ** 2))
    blend(0.25 * cheeks, (140, 150, 215))
    # Eye sockets: a soft shadow (the eyes themselves, lids and irises, move: they are
    # drawn per frame, synthetic/eyes.py).
    for s in (-1, 1):
        m = np.zeros((h, w), np.uint8)
        cv2.ellipse(m, pt(30 * s, -18), axes(20, 10), 0, 0, 360, 1, -1, cv2.LINE_AA, 4)
        blend(0.4 * soft(m, 3.0), (105, 115, 145))
        # Nostrils and the shadowed sides of the nose.
        m[:] = 0
        cv2.ellipse(m, pt(7 * s, 26), axes(4.0, 2.2), 20 * s, 0, 360, 1, -1, cv2.LINE_AA, 4)
        blend(0.85 * soft(m, 0.6), (48, 50, 66))
        side = np.exp(-0.5 * (((x - 10 * s) / 3.0) ** 2 + ((y - 8) / 14) ** 2))
        blend(0.18 * side, (110, 120, 150))
    # Philtrum and chin shadow, subtle.
    blend(0.15 * np.exp(-0.5 * ((x / 4.0) ** 2 + ((y - 35) / 4.0) ** 2)), (110, 130, 180))
    blend(0.2 * np.exp(-0.5 * ((x / 14.0) ** 2 + ((y - 68) / 4.0) ** 2)), (110, 130, 180))
    # Hair: a cap above a curved hairline and down the sides of the head.
    # The sideburns narrow smoothly towards the ears instead of ending in a step.
    hairline = -80 + 26 * (x / a) ** 2
    side = 64 + 14 * np.clip((y + 35) / 40, 0, 1) ** 1.5
    hair = ((y < hairline) | ((np.abs(x) > side) & (y < 5))).astype(np.uint8)
    blend(soft(hair, 2.5), HAIR_BGR)
    return np.clip(tex, 0, 255).astype(np.uint8)


@lru_cache(maxsize=8)
def background(size) -> np.ndarray:
    """Plain wall with a gentle vertical gradient and a soft vignette, (h, w, 3) uint8."""
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    g = 1.0 - 0.25 * (yy / h) - 0.15 * (((xx - w / 2) / (w / 2)) ** 2)
    base = np.array([150, 140, 128], np.float32)
    img = base * g[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def _draw_body(img, model: sf.FaceModel, pose: sf.Pose):
    """Neck and shoulders below the head (they follow the head's translation, not its rotation)."""
    cam = model.camera
    t = pose.t
    pts = np.array([[-38, 40, 20], [38, 40, 20], [42, 150, 20], [-42, 150, 20]], float) + t
    neck = cam.project(pts)
    sh = (
        np.array(
            [[-60, 125, 30], [60, 125, 30], [200, 185, 30], [200, 600, 30], [-200, 600, 30], [-200, 185, 30]],
            float,
        )
        + t
    )
    sh_px = cam.project(sh)
    cv2.fillPoly(
        img, [np.round(neck * 16).astype(np.int32)], tuple(int(c * 0.8) for c in SKIN_BGR), cv2.LINE_AA, 4
    )
    cv2.fillPoly(img, [np.round(sh_px * 16).astype(np.int32)], SHIRT_BGR, cv2.LINE_AA, 4)


def _shade(normals_cam, ambient=0.55, diffuse=0.55):
    lam = np.maximum(normals_cam @ sf.LIGHT_DIR, 0.0)
    return ambient + diffuse * lam


def render_head(img, model: sf.FaceModel, pose: sf.Pose):
    """Composite the textured, shaded head onto ``img`` in place.

    Returns
    -------
    dist : ndarray, shape (bh, bw) float32
        Signed distance (px, positive inside) to the head's silhouette inside
        ``box``; the head's coverage is ``clip(dist + 0.5, 0, 1)``.
    box : (x0, y0, x1, y1)
        Bounding box of the head in the image (half-open).
    """
    cam = model.camera
    w, h = cam.size
    # Silhouette bounds: the rotated ellipsoid's extents, magnified as if at its nearest depth.
    ext = np.sqrt(((pose.R * [sf.HEAD_A, sf.HEAD_B, sf.HEAD_C]) ** 2).sum(1)) * 1.08
    zn = max(pose.t[2] - ext[2], 1.0)
    cu, cv = cam.project(pose.t)
    hw, hh = cam.f * ext[0] / zn + 2, cam.f * ext[1] / zn + 2
    x0 = int(max(0, np.floor((cu - hw) / GRID) * GRID))
    y0 = int(max(0, np.floor((cv - hh) / GRID) * GRID))
    x1 = int(min(w, np.ceil(cu + hw) + 1))
    y1 = int(min(h, np.ceil(cv + hh) + 1))
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 0), np.float32), (0, 0, 0, 0)
    gx = np.arange(x0, x1 + GRID, GRID, dtype=float)
    gy = np.arange(y0, y1 + GRID, GRID, dtype=float)
    U, V = np.meshgrid(gx, gy)
    hit, s, normal = sf.ray_hits(cam, pose, U, V)
    # Signed distance to the silhouette in px from the normalised ray distance.
    gsy, gsx = np.gradient(s, GRID)
    dist = s / np.maximum(np.hypot(gsx, gsy), 1e-6)
    shade = _shade(normal @ pose.R.T)
    bw, bh = x1 - x0, y1 - y0
    # Upsample exactly: coarse node k sits at pixel x0 + k*GRID, so output pixel
    # m samples the coarse grid at m / GRID (resize's half-pixel convention would
    # shift it). One plane at a time: OpenCV's single-channel paths are the fast ones.
    M = np.array([[1.0 / GRID, 0, 0], [0, 1.0 / GRID, 0]], np.float32)

    def up(a):
        return cv2.warpAffine(
            np.ascontiguousarray(a, np.float32),
            M,
            (bw, bh),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )

    texture = skin_texture()
    th, tw = texture.shape[:2]
    # Clamped into the texture (out-of-range lookups take OpenCV's slow border path),
    # then fixed-point maps (faster remap than float maps).
    mx = up(np.clip((hit[..., 0] + sf.HEAD_A) * TEX_PPM, 0, tw - 1))
    my = up(np.clip((hit[..., 1] + sf.HEAD_B) * TEX_PPM, 0, th - 1))
    m1, m2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
    dist, sh = up(dist), up(shade)
    tex = cv2.remap(texture, m1, m2, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
    face = cv2.multiply(tex, cv2.cvtColor(sh, cv2.COLOR_GRAY2BGR), dtype=cv2.CV_8U)
    roi = img[y0:y1, x0:x1]
    # Interior pixels are copied; only the anti-aliased rim (|dist| < 0.5 px) is blended.
    inner = cv2.compare(dist, 0.5, cv2.CMP_GE)  # type: ignore[call-overload]  # a scalar operand, which OpenCV takes and its stubs do not list
    cv2.copyTo(face, inner, roi)
    rim = cv2.findNonZero(cv2.inRange(dist, -0.5, 0.5))
    if rim is not None:
        rim = rim.reshape(-1, 2)
        rx, ry = rim[:, 0], rim[:, 1]
        a = (dist[ry, rx] + 0.5)[:, None]
        roi[ry, rx] = (roi[ry, rx] * (1 - a) + face[ry, rx] * a + 0.5).astype(np.uint8)
    # Coverage is dist + 0.5 clipped to [0, 1]; callers clip it when they need it.
    return dist, (x0, y0, x1, y1)


@lru_cache(maxsize=8)
def _curve_weights(n):
    s = np.linspace(0, 1, n)[:, None]
    return 2 * (s - 0.5) * (s - 1), -4 * s * (s - 1), 2 * s * (s - 0.5)


def _curve(p0, pm, p1, n=9):
    """Quadratic through p0 (s=0), pm (s=0.5), p1 (s=1); (n, 2)."""
    l0, lm, l1 = _curve_weights(n)
    return l0 * p0 + lm * pm + l1 * p1


def _project_skin(model, pose, xy):
    return model.camera.project(pose.to_camera(sf.skin_points(xy)))


def _poly(img, pts_px, colour):
    cv2.fillPoly(img, [np.round(pts_px * 16).astype(np.int32)], colour, cv2.LINE_AA, 4)


def draw_features(img, model: sf.FaceModel, pose: sf.Pose, skin_xy, brow_offset=0.0, brow_tone=1.0):
    """Brows and lips, which follow the (displaced) beads' skin points ``skin_xy`` (14, 2) mm.

    ``brow_offset`` (mm) draws the brows that much below the brow beads (beads stuck
    on a brow's upper edge, half over skin and half over hair); ``brow_tone``
    scales the brows' colour (below 1: darker hair).
    """
    xy = np.asarray(skin_xy, float)
    polys = []
    for idx in ((2, 3, 4), (7, 6, 5)):
        o, m, i = xy[list(idx)] + [0.0, brow_offset]
        tail = o + (o - m) * 0.45 + np.array([0, 2.0])
        head = i + (i - m) * 0.35
        arc = _curve(o, m, i, 7)
        top = np.concatenate([[tail], arc + [0, -2.4], [head + [0, -1.5]]])
        bot = np.concatenate([[tail], arc + [0, 2.2], [head + [0, 1.8]]])
        polys.append(np.concatenate([top, bot[::-1]]))
    ml, mr, up, lo = xy[10], xy[11], xy[12], xy[13]
    upper_inner = _curve(ml, up + [0, 3.0], mr)
    lower_inner = _curve(ml, lo + [0, -3.0], mr)
    polys.append(np.concatenate([_curve(ml, up + [0, -4.0], mr), _curve(ml, lo + [0, 4.5], mr)[::-1]]))
    is_open = lower_inner[4, 1] - upper_inner[4, 1] > 0.6
    polys.append(
        np.concatenate([upper_inner, lower_inner[::-1]]) if is_open else (upper_inner + lower_inner) / 2
    )
    # One projection for every outline point, and one Lambert value per feature
    # (shaded like the skin under it).
    sizes = [len(q) for q in polys]
    px = model.camera.project(pose.to_camera(sf.skin_points(np.concatenate(polys))))
    px = np.split(np.round(px * 16).astype(np.int32), np.cumsum(sizes)[:-1])
    n = sf.surface_normal(sf.skin_points(xy[[3, 6, 12]])) @ pose.R.T
    k = _shade(n)
    cv2.fillPoly(img, [px[0]], tuple(float(c * k[0] * brow_tone) for c in BROW_BGR), cv2.LINE_AA, 4)
    cv2.fillPoly(img, [px[1]], tuple(float(c * k[1] * brow_tone) for c in BROW_BGR), cv2.LINE_AA, 4)
    cv2.fillPoly(img, [px[2]], tuple(float(c * k[2]) for c in LIP_BGR), cv2.LINE_AA, 4)
    if is_open:
        cv2.fillPoly(img, [px[3]], MOUTH_BGR, cv2.LINE_AA, 4)
    else:
        cv2.polylines(img, [px[3]], False, tuple(float(c * k[2] * 0.6) for c in LIP_BGR), 1, cv2.LINE_AA, 4)


def _sphere_patch(dx, dy, r, base_bgr):
    """Colour (..., 3) and coverage (...) of a shaded sphere at offsets ``dx, dy`` from its centre.

    ``r`` broadcasts against ``dx``. Lambert shading under :data:`LIGHT_DIR` plus a
    tight Phong highlight (near-white, low saturation).
    """
    d = np.sqrt(dx * dx + dy * dy)
    # A linear coverage ramp over the rim pixel: symmetric about the centre,
    # which is what keeps the blob centroid unbiased.
    cov = np.clip(r + 0.5 - d, 0.0, 1.0)
    nx, ny = dx / r, dy / r
    nn = nx * nx + ny * ny
    scale = np.where(nn > 1, 1 / np.sqrt(np.maximum(nn, 1e-12)), 1.0)
    nx, ny = nx * scale, ny * scale
    nz = -np.sqrt(np.maximum(0.0, 1.0 - nx * nx - ny * ny))
    L = sf.LIGHT_DIR.astype(np.float32)
    lam = np.maximum(nx * L[0] + ny * L[1] + nz * L[2], 0.0)
    H = L + np.array([0, 0, -1], np.float32)
    H = H / np.linalg.norm(H)
    c = np.maximum(nx * H[0] + ny * H[1] + nz * H[2], 0.0)
    c4 = (c * c) ** 2
    c8 = c4 * c4
    c16 = c8 * c8
    spec = c16 * c16 * c16 * c8 * c4  # cos^60: a tight Phong lobe (pow() is slow)
    col = np.asarray(base_bgr, np.float32) * (0.62 + 0.38 * lam)[..., None] + (255.0 * 0.85 * spec)[..., None]
    return np.minimum(col, 255.0), cov


def draw_spheres(img, centres, radii, base_bgr):
    """Draw several beads at once (vectorised); returns (n,) bool: disk wholly inside the image.

    Beads never overlap, so patches are blended independently. Beads near the
    image border fall back to :func:`draw_sphere`.
    """
    hgt, wid = img.shape[:2]
    c = np.asarray(centres, np.float64)
    r = np.asarray(radii, np.float64)
    inside = (c[:, 0] - r >= 0) & (c[:, 1] - r >= 0) & (c[:, 0] + r <= wid - 1) & (c[:, 1] + r <= hgt - 1)
    S = 2 * int(np.ceil(r.max() + 1.5)) + 1 if len(r) else 0
    o = np.floor(c).astype(int) - S // 2  # patch origins (x, y)
    fits = (o[:, 0] >= 0) & (o[:, 1] >= 0) & (o[:, 0] + S <= wid) & (o[:, 1] + S <= hgt)
    for i in np.nonzero(~fits)[0]:
        draw_sphere(img, c[i], r[i], base_bgr)
    k = np.nonzero(fits)[0]
    if len(k):
        j = np.arange(S)
        dx = (o[k, 0, None] + j - c[k, 0, None]).astype(np.float32)[:, None, :]  # (n, 1, S)
        dy = (o[k, 1, None] + j - c[k, 1, None]).astype(np.float32)[:, :, None]  # (n, S, 1)
        col, cov = _sphere_patch(dx, dy, r[k].astype(np.float32)[:, None, None], base_bgr)
        rows = o[k, 1, None, None] + j[None, :, None]  # (n, S, 1)
        cols = o[k, 0, None, None] + j[None, None, :]  # (n, 1, S)
        bg = img[rows, cols].astype(np.float32)
        img[rows, cols] = (bg + (col - bg) * cov[..., None] + 0.5).astype(np.uint8)
    return inside


def draw_sphere(img, centre, radius, base_bgr):
    """Anti-aliased shaded sphere with a specular highlight, drawn in its bounding box.

    Parameters
    ----------
    centre : (x, y) px
        Centre of the projected sphere (pixel centres at integer coordinates).
    radius : float
        Projected radius, px.
    base_bgr : array_like (3,)
        Albedo colour.

    Returns
    -------
    bool
        True if the whole disk lies inside the image.
    """
    hgt, wid = img.shape[:2]
    cx, cy = float(centre[0]), float(centre[1])
    r = float(radius)
    x0, x1 = int(np.floor(cx - r - 1.5)), int(np.ceil(cx + r + 1.5)) + 1
    y0, y1 = int(np.floor(cy - r - 1.5)), int(np.ceil(cy + r + 1.5)) + 1
    inside = cx - r >= 0 and cy - r >= 0 and cx + r <= wid - 1 and cy + r <= hgt - 1
    x0c, y0c, x1c, y1c = max(x0, 0), max(y0, 0), min(x1, wid), min(y1, hgt)
    if x1c <= x0c or y1c <= y0c:
        return False
    xs = np.arange(x0c, x1c, dtype=np.float32) - cx
    ys = np.arange(y0c, y1c, dtype=np.float32) - cy
    col, cov = _sphere_patch(xs[None, :], ys[:, None], np.float32(r), base_bgr)
    roi = img[y0c:y1c, x0c:x1c].astype(np.float32)
    out = roi + (np.minimum(col, 255.0) - roi) * cov[..., None]
    img[y0c:y1c, x0c:x1c] = np.clip(out + 0.5, 0, 255).astype(np.uint8)
    return inside


def hand_mask(size, centre, span, angle_deg=0.0) -> np.ndarray:
    """Coverage (h, w) float32 of a hand: palm, four fingers and a thumb.

    ``centre`` is the palm centre px, ``span`` the palm width px.
    """
    w, h = size
    m = np.zeros((h, w), np.uint8)
    cx, cy = centre
    ca, sa = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))

    def at(u, v):  # palm-local (u right, v down) in palm widths -> image 1/16 px
        x = cx + span * (u * ca - v * sa)
        y = cy + span * (u * sa + v * ca)
        return (int(round(x * 16)), int(round(y * 16)))

    def ax(u, v):
        return (max(1, int(round(span * u * 16))), max(1, int(round(span * v * 16))))

    cv2.ellipse(m, at(0, 0), ax(0.5, 0.58), angle_deg, 0, 360, 255, -1, cv2.LINE_AA, 4)
    for k, (u, length) in enumerate(((-0.36, 0.5), (-0.12, 0.6), (0.12, 0.58), (0.34, 0.48))):
        cv2.ellipse(
            m,
            at(u, -0.55 - length / 2),
            ax(0.11, length / 2 + 0.1),
            angle_deg + (k - 1.5) * 4,
            0,
            360,
            255,
            -1,
            cv2.LINE_AA,
            4,
        )
    cv2.ellipse(m, at(-0.6, 0.05), ax(0.13, 0.34), angle_deg - 40, 0, 360, 255, -1, cv2.LINE_AA, 4)
    return m.astype(np.float32) / 255.0


def draw_hand(img, cover):
    """Composite a skin-toned hand with coverage ``cover`` (h, w) onto ``img``; shaded top to bottom."""
    ys, xs = np.nonzero(cover > 0)
    if len(ys) == 0:
        return
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    c = cover[y0:y1, x0:x1, None]
    g = np.linspace(1.05, 0.8, y1 - y0, dtype=np.float32)[:, None, None]
    col = np.array(HAND_BGR, np.float32) * g
    roi = img[y0:y1, x0:x1].astype(np.float32)
    img[y0:y1, x0:x1] = np.clip(roi + (col - roi) * c, 0, 255).astype(np.uint8)


def motion_blur(img, velocity, exposure=0.6):
    """Blur along ``velocity`` (px/frame) with a centred line kernel (keeps blob centroids)."""
    vx, vy = float(velocity[0]) * exposure, float(velocity[1]) * exposure
    length = float(np.hypot(vx, vy))
    if length < 0.75:
        return img
    k = int(np.ceil(length)) | 1
    k += 2
    ker = np.zeros((k, k), np.float32)
    c = (k - 1) / 2
    n = max(3, int(length * 4))
    for s in np.linspace(-0.5, 0.5, n):  # splat samples bilinearly: symmetric about the centre
        x, y = c + s * vx, c + s * vy
        ix, iy = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - ix, y - iy
        ker[iy, ix] += (1 - fx) * (1 - fy)
        ker[iy, ix + 1] += fx * (1 - fy)
        ker[iy + 1, ix] += (1 - fx) * fy
        ker[iy + 1, ix + 1] += fx * fy
    ker /= ker.sum()
    return cv2.filter2D(img, -1, ker, borderType=cv2.BORDER_REFLECT)


@lru_cache(maxsize=4)
def noise_bank(size, sigma: float, seed: int, n: int = 3, pad: int = 64):
    """``n`` fields of Gaussian noise, uint8 centred on 128, each (h + pad, w + pad, 3)."""
    w, h = size
    rng = np.random.default_rng([seed, 0x5EED])
    return tuple(
        np.clip(128 + sigma * rng.standard_normal((h + pad, w + pad, 3), np.float32), 0, 255).astype(np.uint8)
        for _ in range(n)
    )


def light_and_noise(img, gain, bank, rng, pad=64):
    """``img * gain + noise`` with saturation, one OpenCV pass; ``rng`` picks the noise window."""
    h, w = img.shape[:2]
    if bank is None:
        if abs(gain - 1.0) < 1e-9:
            return img
        return cv2.convertScaleAbs(img, alpha=gain)
    field = bank[int(rng.integers(len(bank)))]
    ox, oy = int(rng.integers(pad)), int(rng.integers(pad))
    return cv2.addWeighted(img, gain, field[oy : oy + h, ox : ox + w], 1.0, -128.0)


def jpeg_round_trip(img, quality: int):
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)
