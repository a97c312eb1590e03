"""The grid morph against a direct per-pixel Beier-Neely (1992) implementation."""

import numpy as np
import pytest

from animation_client.faces import morph
from animation_client.faces.morph import BeierNeelyWarp, DegenerateLine, WarpParams, grid_nodes
from animation_client.faces.points import load_points
from protocol.layout import FaceMetrics, denormalise

SIZE = 512


def lip_cut(X, src, side):
    """1 where a lip line may act, 0 on the wrong side of the mouth, fading in from the corners."""
    L, R = src[10], src[11]
    M = (src[12] + src[13]) / 2
    C = 2 * M - (L + R) / 2  # quadratic through the corners and M
    # Solve x(t) = X.x for t on the quadratic (monotonic in x), then compare y.
    a = L[0] - 2 * C[0] + R[0]
    b = 2 * (C[0] - L[0])
    c = L[0] - X[:, 0]
    if abs(a) < 1e-12:
        t = -c / b
    else:
        t = (-b + np.sqrt(np.maximum(b * b - 4 * a * c, 0))) / (2 * a)
    t = np.clip(t, 0, 1)
    y_line = (1 - t) ** 2 * L[1] + 2 * (1 - t) * t * C[1] + t * t * R[1]
    width = R[0] - L[0]
    f = np.clip(np.minimum(X[:, 0] - L[0], R[0] - X[:, 0]) / (0.15 * width), 0, 1)
    f = (1 - np.cos(np.pi * f)) / 2
    wrong = (X[:, 1] > y_line) if side < 0 else (X[:, 1] <= y_line)
    return 1 - f * wrong


def reference_warp(X, src, dst, lines, scale, prm, sides=morph.LIP_SIDES):
    """Beier & Neely 1992, evaluated independently at every point X, shape (N, 2).

    For each line: u along the source segment, v its signed distance, the point
    mapped into the destination line's frame; weights (len^p / (a + dist))^b,
    tapered to zero at the line's radius, plus a background weight of no motion;
    lip lines confined to their side of the mouth line.
    """
    X = np.asarray(X, float)
    num = np.zeros_like(X)
    den = np.full(len(X), prm.w0)
    for i, j, radius in lines:
        P, Q = src[i], src[j]
        P2, Q2 = dst[i], dst[j]
        PQ = Q - P
        L = np.sqrt(PQ @ PQ)
        PQ2 = Q2 - P2
        L2 = np.sqrt(PQ2 @ PQ2)
        n = np.array([-PQ[1], PQ[0]]) / L
        n2 = np.array([-PQ2[1], PQ2[0]]) / L2
        rel = X - P
        u = rel @ PQ / (L * L)
        v = rel @ n
        Xs = P2 + u[:, None] * PQ2 + v[:, None] * n2
        dist = np.abs(v).copy()
        before, after = u < 0, u > 1
        dist[before] = np.linalg.norm(X[before] - P, axis=1)
        dist[after] = np.linalg.norm(X[after] - Q, axis=1)
        dn = dist / scale
        w = ((L / scale) ** prm.p / (prm.a + dn)) ** prm.b
        t = np.clip(dn / radius, 0, 1)
        w = w * (1 - t * t) ** 2
        if (i, j) in sides:
            w = w * lip_cut(X, src, sides[(i, j)])
        num += w[:, None] * (Xs - X)
        den += w
    return num / den[:, None]


def bilinear(field, cells, size, px):
    """Bilinear interpolation of node values (cells+1)^2 x 2 at pixel positions px (N, 2)."""
    f = field.reshape(cells + 1, cells + 1, 2)
    g = px / size * cells
    i0 = np.clip(np.floor(g).astype(int), 0, cells - 1)
    t = g - i0
    x0, y0 = i0[:, 0], i0[:, 1]
    tx, ty = t[:, :1], t[:, 1:]
    return (
        (1 - tx) * (1 - ty) * f[y0, x0]
        + tx * (1 - ty) * f[y0, x0 + 1]
        + (1 - tx) * ty * f[y0 + 1, x0]
        + tx * ty * f[y0 + 1, x0 + 1]
    )


def expression_points(src, rng, strength):
    """Destination points: the source conformation moved by random parameters."""
    m = FaceMetrics.from_neutral(src).maxima()
    params = rng.uniform(-strength, strength, (14, 2))
    params[[0, 1, 8, 9]] = np.nan
    params[13, 1] = strength  # bottom lip well down: the jaw opens
    return denormalise(params, src, m)


@pytest.fixture(scope="module")
def src():
    return load_points(None).points


def test_nodes_match_the_reference_exactly(src):
    nodes = grid_nodes((SIZE, SIZE), 80)
    dst = expression_points(src, np.random.default_rng(1), 0.8)
    scale = FaceMetrics.from_neutral(src).face_width
    warp = BeierNeelyWarp(nodes, src, scale=scale)
    ref = reference_warp(
        nodes,
        morph.extend_points(src),
        morph.extend_points(src, dst),
        morph.DEFAULT_LINES,
        scale,
        WarpParams(),
    )
    # The quadratic is sampled as a polyline by the client: sub-pixel differences only at the cut.
    err = np.linalg.norm(warp.displacement(dst) - ref, axis=1)
    assert np.median(err) < 1e-9 and (err > 1e-6).mean() < 0.002


@pytest.mark.parametrize("seed", [2, 3])
def test_80x80_grid_within_half_a_pixel_of_per_pixel_reference(src, seed):
    cells = 80
    scale = FaceMetrics.from_neutral(src).face_width
    dst = expression_points(src, np.random.default_rng(seed), 1.0)
    warp = BeierNeelyWarp(grid_nodes((SIZE, SIZE), cells), src, scale=scale)
    node_disp = warp.displacement(dst)
    # Every pixel centre of the 512x512 texture.
    ys, xs = np.mgrid[0:SIZE, 0:SIZE] + 0.5
    px = np.stack([xs.ravel(), ys.ravel()], 1)
    ref = reference_warp(
        px, morph.extend_points(src), morph.extend_points(src, dst), morph.DEFAULT_LINES, scale, WarpParams()
    )
    got = bilinear(node_disp, cells, SIZE, px)
    err = np.linalg.norm(got - ref, axis=1)
    moving = np.linalg.norm(ref, axis=1)
    assert moving.max() > 20, "the expression must actually move the face"
    assert err.mean() <= 0.5, f"mean error {err.mean():.3f} px"
    # A coarse grid is measurably worse: the measurement can fail.
    coarse = BeierNeelyWarp(grid_nodes((SIZE, SIZE), 8), src, scale=scale)
    err8 = np.linalg.norm(bilinear(coarse.displacement(dst), 8, SIZE, px) - ref, axis=1)
    assert err8.mean() > err.mean() * 3


def test_neutral_destination_moves_nothing(src):
    warp = BeierNeelyWarp(grid_nodes((SIZE, SIZE), 20), src)
    assert np.abs(warp.displacement(src)).max() < 1e-9


def test_the_lips_part_rather_than_stretch(src):
    """Points just above and below the mouth line separate with the lips."""
    line = morph.mouth_line(src, 5)[2]
    pts = np.array([line - (0, 2), line + (0, 2)])
    warp = BeierNeelyWarp(pts, src)
    dst = src.copy()
    dst[13, 1] += 40
    moved = warp.warp(dst)
    assert moved[1, 1] - moved[0, 1] > 25
    plain = BeierNeelyWarp(pts, src, sides={}).warp(dst)
    assert plain[1, 1] - plain[0, 1] < 15


def test_lines_act_only_within_their_radius(src):
    nodes = grid_nodes((SIZE, SIZE), 40)
    warp = BeierNeelyWarp(nodes, src, lines=[(2, 3, 0.2), (0, 8, 0.2)])
    dst = src.copy()
    dst[[2, 3], 1] -= 30  # the left brow goes up
    disp = np.linalg.norm(warp.displacement(dst), axis=1)
    # distance from each node to the moved segment
    P, Q = src[2], src[3]
    t = np.clip((nodes - P) @ (Q - P) / ((Q - P) @ (Q - P)), 0, 1)
    d = np.linalg.norm(nodes - (P + t[:, None] * (Q - P)), axis=1)
    r = 0.2 * warp.scale
    assert disp[d > r].max() < 1e-9
    assert disp[d < 0.05 * r].min() > 20


def test_degenerate_line_is_reported(src):
    bad = src.copy()
    bad[3] = bad[2]
    with pytest.raises(DegenerateLine, match="2-3"):
        BeierNeelyWarp(grid_nodes((SIZE, SIZE), 4), bad)


def mesh_displacement(face, node_disp, px):
    """Node displacements interpolated at points px (N, 2) as the face's mesh draws them."""
    idx, w = face.mesh.locate(px)
    return (node_disp[idx] * w[..., None]).sum(axis=1)


@pytest.mark.parametrize("seed", [2, 3])
def test_the_face_mesh_within_half_a_pixel_of_per_pixel_reference(src, seed):
    from animation_client.faces.morph_face import MorphFace

    conf = load_points(None)
    scale = FaceMetrics.from_neutral(src).face_width
    dst = expression_points(src, np.random.default_rng(seed), 1.0)
    ys, xs = np.mgrid[0:SIZE, 0:SIZE] + 0.5
    px = np.stack([xs.ravel(), ys.ravel()], 1)
    ref = reference_warp(
        px, morph.extend_points(src), morph.extend_points(src, dst), morph.DEFAULT_LINES, scale, WarpParams()
    )
    face = MorphFace(conf)
    got = mesh_displacement(face, face.warp_grid.displacement(dst), px)
    err = np.linalg.norm(got - ref, axis=1)
    assert np.linalg.norm(ref, axis=1).max() > 20, "the expression must actually move the face"
    assert err.mean() <= 0.5, f"mean error {err.mean():.3f} px"
    # A coarser mesh is measurably worse: the measurement can fail.
    coarse = MorphFace(conf, cells=20)
    err20 = np.linalg.norm(mesh_displacement(coarse, coarse.warp_grid.displacement(dst), px) - ref, axis=1)
    assert err20.mean() > err.mean() * 3


def test_the_face_mesh_covers_the_picture_with_few_triangles_fine_at_the_mouth(src):
    from animation_client.faces.fold import signed_areas
    from animation_client.faces.morph_face import MorphFace

    face = MorphFace(load_points(None))
    mesh = face.mesh
    area = signed_areas(mesh.nodes, mesh.triangles)
    assert (area > 0).all()
    assert area.sum() == pytest.approx(SIZE * SIZE)  # every texel, once
    # Far fewer triangles than the 80 x 80 grid (12 800) that a software rasteriser pays for.
    assert 800 < len(mesh.triangles) < 2000
    # The slit's edges are rows of nodes joined edge to edge: the opening is bounded by them.
    indptr, nb = mesh.neighbours
    for row in mesh.slit:
        for a, b in zip(row[:-1], row[1:]):
            assert b in nb[indptr[a] : indptr[a + 1]]
    # Triangles are smaller at the mouth than over the background.
    cent = mesh.nodes[mesh.triangles].mean(axis=1)
    mouth = np.hypot(*(cent - src[[12, 13]].mean(axis=0)).T) < 30
    far = cent[:, 1] < 40
    assert np.median(area[mouth]) * 8 < np.median(area[far])
    # A point anywhere in the picture is found in its triangle, with weights summing to 1.
    pts = np.random.default_rng(0).uniform(0, SIZE, (200, 2))
    idx, w = mesh.locate(pts)
    np.testing.assert_allclose((mesh.nodes[idx] * w[..., None]).sum(axis=1), pts, atol=1e-6)
