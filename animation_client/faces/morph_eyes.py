"""The morph face's eyes: lids that close over a photographed eye and an iris that looks around. Pure.

A face texture is one picture, its eyes open and looking ahead. Two small
textured patches per eye, drawn over the warped mesh and carried by it, make
them blink and look:

* the **iris patch** covers the eye's opening (an ellipse, :func:`eye_regions`)
  as a polar mesh; its texture coordinates remap the opening onto itself, each
  row and column with its ends fixed and its middle moved by the gaze
  (``x_src = x - g_x (w / rx) (1 - (x / w)^2)``, ``w`` the row's half chord, and
  likewise up and down), so the iris and pupil slide across the white, which
  narrows ahead of them and widens behind, nothing is sampled from outside the
  eye and nothing outside it moves;
* the **lid patch** covers the lid's skin above the eye, from a line a lid's
  height above the eye down to the eye's upper edge; as the lid closes its lower
  edge comes down to the eye's lower edge, stretching that skin over the eye,
  and a lash line in the eye's own lash colour follows it. Open, both patches
  show the picture exactly as it is (invisible).

Where the eyes are on the picture comes from the conformation points (between
each brow's middle bead and its cheekbone bead, sized by the face width) and,
when the picture is given, from the picture itself: the darkest spot of the
iris and pupil near that guess (:func:`eye_regions`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["EyePatch", "EyeRegion", "eye_regions", "lid_patch", "iris_patch"]

RINGS = (0.0, 0.3, 0.6, 0.85, 1.0, 1.18)  # the iris patch's rings, in eye radii
SPOKES = 16
COLUMNS, ROWS = 15, 4  # the lid patch
HALF_WIDTH, HALF_HEIGHT = 0.122, 0.06  # an eye's opening in face widths (the default face's)
LID_BAND = 1.0  # the lid's skin above the eye, in eye half-heights
LID_OVER = 0.15  # a shut lid reaches this far (half-heights) past the eye's lower edge


@dataclass(frozen=True)
class EyeRegion:
    """An eye's opening on the texture: centre (x, y) and half sizes (rx, ry), texture pixels;
    ``lash`` the colour (RGBA) of its lash line."""

    centre: tuple[float, float]
    radii: tuple[float, float]
    lash: tuple[int, int, int, int] = (70, 45, 38, 255)


@dataclass(frozen=True)
class EyePatch:
    """A textured patch at rest: vertices (V, 2) in texture pixels, triangles (T, 3)."""

    rest: np.ndarray
    triangles: np.ndarray


def eye_regions(points: np.ndarray, image: np.ndarray | None = None) -> tuple[EyeRegion, EyeRegion]:
    """The two eyes' openings on a texture (the panel's left eye first: the performer's right).

    Parameters
    ----------
    points : ndarray, shape (14, 2)
        Conformation points, texture pixels.
    image : ndarray, shape (h, w, 3 or 4), uint8, optional
        The texture (RGB or RGBA): refines each eye's centre to its iris.
    """
    p = np.asarray(points, float)
    fw = float(abs(p[2, 0] - p[7, 0]))
    rx, ry = HALF_WIDTH * fw, HALF_HEIGHT * fw
    out = []
    for brow, cheek in ((3, 8), (6, 9)):
        c = np.array(
            [p[brow, 0] + 0.2 * (p[cheek, 0] - p[brow, 0]), p[brow, 1] + 0.5 * (p[cheek, 1] - p[brow, 1])]
        )
        lash = (70, 45, 38, 255)
        if image is not None:
            c, lash = _refine(image, c, rx, ry, lash)
        out.append(EyeRegion((float(c[0]), float(c[1])), (rx, ry), lash))
    return out[0], out[1]


def _refine(image: np.ndarray, guess: np.ndarray, rx: float, ry: float, lash) -> tuple[np.ndarray, tuple]:
    """The guess moved to the iris: the darkest spot (blurred to an iris's size) near it."""
    h, w = image.shape[:2]
    x0, x1 = int(max(0, guess[0] - 1.3 * rx)), int(min(w, guess[0] + 1.3 * rx))
    y0, y1 = int(max(0, guess[1] - 2.0 * ry)), int(min(h, guess[1] + 1.6 * ry))
    if x1 - x0 < 6 or y1 - y0 < 6:
        return guess, lash
    patch = np.ascontiguousarray(image[y0:y1, x0:x1, :3])
    grey = cv2.cvtColor(patch, cv2.COLOR_RGB2GRAY).astype(np.float32)
    sigma = max(1.0, 0.45 * ry)
    blur = cv2.GaussianBlur(grey, (0, 0), sigma)
    # Prefer the middle of the search window: a brow's corner or a shadow at its edge is no eye.
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    far = ((xx - guess[0]) / (1.3 * rx)) ** 2 + ((yy - guess[1]) / (2.0 * ry)) ** 2
    score = blur + 40.0 * far
    iy, ix = np.unravel_index(int(np.argmin(score)), score.shape)
    iris = np.array([x0 + ix, y0 + iy], float)
    if blur[iy, ix] > np.median(blur) - 12:  # no dark spot stands out: keep the guess
        return guess, lash
    # The lash colour: the darkest of the upper edge beside the iris.
    ys = slice(int(max(0, iris[1] - 1.2 * ry - y0)), int(max(1, iris[1] - 0.8 * ry - y0 + 1)))
    side = np.abs(xx[ys] - iris[0]) > 0.45 * rx
    band = patch[ys][side & (np.abs(xx[ys] - iris[0]) < 0.9 * rx)].reshape(-1, 3)
    if len(band) >= 4:
        lum = band.astype(np.float32).sum(axis=1)
        dark = band[lum <= np.percentile(lum, 30)].mean(axis=0)
        lash = (int(dark[0]), int(dark[1]), int(dark[2]), 255)
    return iris, lash


def iris_patch(region: EyeRegion) -> EyePatch:
    """A polar mesh over the eye's opening and a little beyond (its rim does not move)."""
    (cx, cy), (rx, ry) = region.centre, region.radii
    t = np.linspace(0, 2 * np.pi, SPOKES, endpoint=False)
    verts = [np.array([[cx, cy]])]
    for r in RINGS[1:]:
        verts.append(np.stack([cx + r * rx * np.cos(t), cy + r * ry * np.sin(t)], 1))
    rest = np.concatenate(verts)
    tris = [(0, 1 + (k + 1) % SPOKES, 1 + k) for k in range(SPOKES)]
    for ring in range(len(RINGS) - 2):
        a0, b0 = 1 + ring * SPOKES, 1 + (ring + 1) * SPOKES
        for k in range(SPOKES):
            k1 = (k + 1) % SPOKES
            tris += [(a0 + k, a0 + k1, b0 + k1), (a0 + k, b0 + k1, b0 + k)]
    return EyePatch(rest, _positive(rest, np.asarray(tris, np.int64)))


def gaze_shift(region: EyeRegion, gaze: tuple[float, float]) -> tuple[float, float]:
    """How far (texture px) the iris's middle moves for a gaze (yaw, pitch degrees): 0.45 of the
    eye's half width at 30 degrees of yaw, 0.4 of its half height at 30 of pitch, never more."""
    rx, ry = region.radii
    yaw, pitch = (float(np.clip(g, -30.0, 30.0)) for g in gaze)
    k = 1.0 / np.sin(np.radians(30))
    return 0.45 * rx * np.sin(np.radians(yaw)) * k, 0.4 * ry * np.sin(np.radians(pitch)) * k


def iris_texcoords(patch: EyePatch, region: EyeRegion, gaze: tuple[float, float]) -> np.ndarray:
    """Texture positions (V, 2) the iris patch samples for a gaze (yaw, pitch degrees): the eye's
    opening mapped onto itself with its middle moved against the gaze (so the iris shows
    towards it), its rim fixed, nothing outside it sampled (module docstring)."""
    (cx, cy), (rx, ry) = region.centre, region.radii
    gx, gy = gaze_shift(region, gaze)
    x, y = patch.rest[:, 0] - cx, patch.rest[:, 1] - cy
    inside = (x / rx) ** 2 + (y / ry) ** 2 < 1.0
    w = rx * np.sqrt(np.clip(1.0 - (y / ry) ** 2, 0.0, 1.0))  # each row's half chord
    h = ry * np.sqrt(np.clip(1.0 - (x / rx) ** 2, 0.0, 1.0))  # each column's
    with np.errstate(divide="ignore", invalid="ignore"):
        sx = np.where(inside, gx * (w / rx) * (1.0 - (x / np.maximum(w, 1e-9)) ** 2), 0.0)
        sy = np.where(inside, gy * (h / ry) * (1.0 - (y / np.maximum(h, 1e-9)) ** 2), 0.0)
    return patch.rest - np.stack([sx, sy], 1)


def lid_patch(region: EyeRegion) -> EyePatch:
    """The lid's skin above the eye as a grid of COLUMNS x ROWS cells (rows top to bottom)."""
    x, top, edge, _ = _lid_lines(region)
    rows = np.linspace(0.0, 1.0, ROWS + 1)[:, None]
    ys = top[None, :] + rows * (edge - top)[None, :]
    rest = np.stack([np.broadcast_to(x, ys.shape), ys], -1).reshape(-1, 2)
    n = COLUMNS + 1
    tris = []
    for r in range(ROWS):
        for c in range(COLUMNS):
            a = r * n + c
            tris += [(a, a + 1, a + n + 1), (a, a + n + 1, a + n)]
    return EyePatch(rest, _positive(rest, np.asarray(tris, np.int64)))


def _lid_lines(region: EyeRegion):
    """x across the lid, the band's top, the eye's upper edge and its lower edge (texture px)."""
    (cx, cy), (rx, ry) = region.centre, region.radii
    x = cx + np.linspace(-1.15, 1.15, COLUMNS + 1) * rx
    s = np.sqrt(np.clip(1.0 - ((x - cx) / rx) ** 2, 0.0, 1.0))
    edge = cy - ry * s
    lower = cy + ry * s
    top = cy - ry - LID_BAND * ry - 0.25 * ry * (1 - s)
    return x, top, edge, lower


def lid_positions(patch: EyePatch, region: EyeRegion, closure: float) -> np.ndarray:
    """Where the lid patch's vertices are (texture px, before the warp) for a closure in [0, 1]:
    the band's top stays, its lower edge comes down from the eye's upper edge to the lower."""
    _, top, edge, lower = _lid_lines(region)
    c = float(np.clip(closure, 0.0, 1.0))
    bottom = edge + c * (lower + LID_OVER * region.radii[1] - edge)
    rows = np.linspace(0.0, 1.0, ROWS + 1)[:, None]
    ys = top[None, :] + rows * (bottom - top)[None, :]
    out = patch.rest.copy()
    out[:, 1] = ys.ravel()
    return out


def lash_line(region: EyeRegion, closure: float) -> np.ndarray:
    """The lid's lower edge for a closure (texture px), shape (COLUMNS + 1, 2)."""
    x, _, edge, lower = _lid_lines(region)
    c = float(np.clip(closure, 0.0, 1.0))
    return np.stack([x, edge + c * (lower + LID_OVER * region.radii[1] - edge)], 1)


def _positive(rest: np.ndarray, tris: np.ndarray) -> np.ndarray:
    q = rest[tris]
    area = (q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1]) - (q[:, 1, 1] - q[:, 0, 1]) * (
        q[:, 2, 0] - q[:, 0, 0]
    )
    out = tris.copy()
    out[area < 0] = out[area < 0][:, [0, 2, 1]]
    return out[np.abs(area) > 1e-9]
