"""Head motion and a fold-free morph: the pose moves the faces, the grid never folds.

Pure checks of head.py and fold.py, the fold sweep over the parameter range
(scripts/fold_check.py enumerates it), the warp's agreement with the per-pixel
Beier-Neely reference where the grid does not fold, and headless screenshots:
a rolled head pose rolls both faces' eyes by that angle, --no-head-motion
keeps them level, and the overlay covers no face.
"""

import math

import numpy as np
import pytest
from client_support import (
    colour_mask,
    gradient_mask,
    jaw,
    load_png,
    neutral_params,
    run_client,
    write_stream,
)
from test_client_morph import reference_warp

from animation_client.faces import cartoon, morph
from animation_client.faces import fold_sweep as fold_check
from animation_client.faces.fold import FoldGuard, grid_areas, signed_areas
from animation_client.faces.head import HeadGeometry, HeadMotion, Limits, Pose
from animation_client.faces.morph_face import MorphFace, plausible
from animation_client.faces.points import load_points
from animation_client.playback.timeline import pose_rows
from protocol.frame import HeadPose

IRIS = (80, 110, 70)  # the default face's irises (texture.py)


# -- head.py -------------------------------------------------------------------


def test_head_motion_limits_softly_and_smooths_the_coarse_angles():
    m = HeadMotion(Limits(tau_s=0.1))
    p = m.update(pose_rows(5.0, 1.02, 0.05, 0.0, 4.0, 0.0), 0.0)
    assert p.roll == pytest.approx(5.0, rel=0.02) and p.x == pytest.approx(0.05, rel=0.02)
    far = m.update(pose_rows(500.0, 3.0, 9.0, -9.0, 0.0, 0.0), 0.0)
    L = m.limits
    assert abs(far.roll) <= L.roll and far.scale <= 1 + L.scale and abs(far.x) <= L.x
    assert abs(far.y) <= L.y and far.roll > 0.9 * L.roll
    # Yaw follows a step with a time constant: not at once, nearly after 5 tau.
    m = HeadMotion(Limits(tau_s=0.1))
    m.update(pose_rows(0, 1, 0, 0, 0.0, 0.0), 0.0)
    assert 0 < m.update(pose_rows(0, 1, 0, 0, 20.0, 0.0), 0.05).yaw < 10
    assert m.update(pose_rows(0, 1, 0, 0, 20.0, 0.0), 0.5).yaw == pytest.approx(
        L.yaw * math.tanh(20 / L.yaw), rel=0.02
    )
    assert HeadMotion(enabled=False).update(pose_rows(30, 1.1, 0.2, 0.1, 20, 10), 0.0).is_neutral()


def test_a_turn_moves_the_face_front_as_one_and_narrows_the_far_side():
    geo = HeadGeometry((0.0, 0.0), (100.0, 120.0), (0.0, 60.0), 150.0)
    pts = np.array([[-90.0, 0.0], [-40.0, 0.0], [0.0, 0.0], [40.0, 0.0], [90.0, 0.0]])
    out = geo.apply(pts, Pose(yaw=25.0))
    shift = out[:, 0] - pts[:, 0]
    assert (shift > 0).all()
    assert out[4, 0] - out[3, 0] < 0.8 * (pts[4, 0] - pts[3, 0])  # far side narrows
    assert out[1, 0] - out[0, 0] > 1.1 * (pts[1, 0] - pts[0, 0])  # near side widens
    # The front of the face turns as one piece, the chin with the nose (no rubbery bend):
    # the brow, the nose and the chin on the middle line and the midpoint of the eyes
    # (each foreshortened towards it) all move within a tenth of each other.
    front = np.array([[0.0, -50.0], [0.0, 10.0], [0.0, 85.0], [-25.0, -20.0], [25.0, -20.0]])
    moved = geo.apply(front, Pose(yaw=25.0))[:, 0] - front[:, 0]
    middle = np.append(moved[:3], moved[3:].mean())
    assert np.ptp(middle) < 0.1 * middle.mean()
    # ... and the outline at the sides stays, moved only by the sway of the whole head.
    side = geo.apply(np.array([[100.0, 0.0], [-100.0, 0.0]]), Pose(yaw=25.0))[:, 0] - (100.0, -100.0)
    assert np.allclose(side, geo.radii[0] * math.sin(math.radians(25)) * geo.sway)
    # No crease at the outline: the relief leaves it with no slope (finite differences).
    a = np.linspace(0.8, 1.2, 81)
    z = geo.relief(np.stack([a * 100.0, np.zeros_like(a)], 1))[0]
    assert np.abs(np.diff(z, 2)).max() < 5 * np.abs(np.diff(z, 2)).mean() + 1e-6
    assert z[a >= 1.0].max() < 1e-12 and np.diff(z)[-41:].max() <= 1e-12
    down = geo.apply(pts, Pose(pitch=15.0))
    assert (down[:, 1] > 0).all()
    # No fold at the limits: the map keeps its orientation on a dense grid.
    ys, xs = np.mgrid[-150:151:5, -130:131:5].astype(float)
    grid = np.stack([xs.ravel(), ys.ravel()], 1)
    L = Limits()
    for yaw, pitch in ((L.yaw, L.pitch), (-L.yaw, L.pitch), (L.yaw, -L.pitch)):
        moved = geo.apply(grid, Pose(yaw=yaw, pitch=pitch, roll=20, scale=0.9))
        shape = ys.shape
        area = grid_areas(moved, shape) / grid_areas(grid, shape)
        assert area.min() > 0.1, (yaw, pitch)


# -- fold.py ---------------------------------------------------------------------


def test_fold_guard_leaves_good_grids_alone_and_unfolds_bad_ones():
    cells = 20
    nodes = morph.grid_nodes((100.0, 100.0), cells)
    tris = morph.grid_triangles(cells)
    guard = FoldGuard(nodes, tris, min_ratio=0.1)
    np.testing.assert_allclose(grid_areas(nodes, (21, 21)), signed_areas(nodes, tris.astype(int)))
    smooth = nodes + 3 * np.sin(nodes / 20)
    assert guard.limit(nodes, smooth) is smooth and guard.limited == 0
    # A crease: one column of nodes pushed past its neighbour.
    bad = nodes.copy()
    col = np.isclose(bad[:, 0], 50.0) & (bad[:, 1] > 20) & (bad[:, 1] < 80)
    bad[col, 0] += 12.0
    assert guard.bad(bad).size > 0
    fixed = guard.limit(nodes, bad)
    assert guard.bad(fixed).size == 0
    assert 0 < guard.limited < len(nodes) / 4  # only around the crease
    far = np.hypot(nodes[:, 0] - 50, nodes[:, 1] - 50) > 45
    np.testing.assert_allclose(fixed[far], bad[far])
    # A bad start cannot be made good, but the guard still returns (no endless pinning).
    out = guard.limit(bad, bad + np.sin(nodes / 7))
    assert guard.bad(out).size <= guard.bad(bad).size


def test_the_faces_ordering_is_kept_whatever_the_parameters():
    conf = load_points(None)
    face = MorphFace(conf, cells=10)
    p = neutral_params()
    p[13, 1], p[12, 1] = -1.0, 1.0  # bottom lip through the top lip
    p[4, 0], p[5, 0] = 1.0, -1.0  # inner brows through each other
    dst = face.destination(p)
    n = conf.points
    assert dst[13, 1] - dst[12, 1] >= 0.5 * (n[13, 1] - n[12, 1]) - 1e-9
    assert dst[5, 0] - dst[4, 0] >= 0.3 * (n[5, 0] - n[4, 0]) - 1e-9
    # In order already: untouched.
    ok = face.destination(jaw(0.5))
    from protocol.layout import denormalise

    np.testing.assert_array_equal(ok, denormalise(jaw(0.5), n, face.maxima))
    np.testing.assert_array_equal(plausible(n, n), n)


# -- the sweep ---------------------------------------------------------------------


@pytest.mark.slow
def test_no_grid_triangle_flips_or_collapses_over_the_parameter_range_with_head_motion():
    counter = fold_check.Counter(80, 0.1)
    assert counter.takes_pose
    cases = list(fold_check.sweep(n_random=60, pairs_poses=None))
    # It enumerates the range: every parameter at -1 and +1 with every pose, all pairs.
    assert len({c[0] for c in cases}) == 1 + 40 + 760 + 2 + 60
    assert {c[2] for c in cases} == set(fold_check.POSES)
    raw_bad = 0
    for name, params, pose_name, rows in cases:
        counter.add(f"{name} / {pose_name}", params, rows)
        if pose_name == "none" and name.startswith("m") and " " not in name:
            # The unguarded warp does fold in this range: the guard is doing the work.
            dst = counter.face.destination(params)
            raw = counter.face.warp_grid.warp(dst)
            raw_bad += (counter.area(raw) < 0.1 * counter.rest).any()
    assert raw_bad > 0
    assert counter.flipped == 0 and counter.collapsed == 0, counter.worst
    assert counter.min_ratio >= 0.1 - 1e-9


@pytest.mark.parametrize("seed,strength", [(2, 0.5), (2, 1.0), (3, 1.0)])
def test_guarded_warp_within_half_a_pixel_of_the_reference_where_the_mesh_does_not_fold(seed, strength):
    """The unguarded warp folds in places for most random expressions (creases where a
    moving line meets a pinned one); pixels further than 0.45 face widths (a few of the
    mesh's triangles) from a triangle it folds still agree with the reference: the guard's
    changes stay local."""
    from protocol.layout import FaceMetrics

    size = 512
    conf = load_points(None)
    src = conf.points
    face = MorphFace(conf, canvas=size)
    fw = FaceMetrics.from_neutral(src).face_width
    rng = np.random.default_rng(seed)
    params = rng.uniform(-strength, strength, (14, 2))
    params[[0, 1, 8, 9]] = np.nan
    params[13, 1] = strength
    got_nodes = face.from_canvas(face.update(params))
    dst = face.destination(params)
    raw = face.warp_grid.warp(dst)
    bad = face.guard.bad(raw)
    ys, xs = np.mgrid[0:size, 0:size] + 0.5
    px = np.stack([xs.ravel(), ys.ravel()], 1)
    keep = np.ones(len(px), bool)
    for c in face.nodes[face.mesh.triangles[bad]].mean(axis=1):
        keep &= np.hypot(*(px - c).T) > 0.45 * fw
    ref = reference_warp(
        px,
        morph.extend_points(src),
        morph.extend_points(src, dst),
        morph.DEFAULT_LINES,
        fw,
        morph.WarpParams(),
    )
    idx, w = face.mesh.locate(px)
    got = ((got_nodes - face.nodes)[idx] * w[..., None]).sum(axis=1)
    err = np.linalg.norm(got - ref, axis=1)
    assert np.linalg.norm(ref, axis=1).max() > 10 * strength
    if bad.size == 0:
        assert face.guard.limited == 0 and keep.all()
    else:
        assert 0.5 < keep.mean() < 1
    assert err[keep].mean() <= 0.5, f"mean error {err[keep].mean():.3f} px"


# -- screenshots -------------------------------------------------------------------


def eye_angle(img, rgb, tol, rgb2=None):
    """Angle (degrees, clockwise on screen) of the line from the left to the right eye: the
    pixels of colour ``rgb`` (or of the gradient from ``rgb2`` to it)."""
    mask = colour_mask(img, rgb, tol) if rgb2 is None else gradient_mask(img, rgb2, rgb, tol)
    ys, xs = np.nonzero(mask)
    assert len(xs) > 20
    mid = np.median(xs)
    left = np.array([xs[xs < mid].mean(), ys[xs < mid].mean()])
    right = np.array([xs[xs >= mid].mean(), ys[xs >= mid].mean()])
    d = right - left
    return math.degrees(math.atan2(d[1], d[0]))


@pytest.fixture(scope="module")
def rolled(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rolled")
    write_stream(tmp / "roll.fcs", [(1.5, neutral_params(), HeadPose(roll=20.0))])
    out = {}
    for name, extra in (("on", ()), ("off", ("--no-head-motion",))):
        shots = tmp / name
        r = run_client(
            "--stream",
            tmp / "roll.fcs",
            "--headless",
            "--fast",
            "--frames",
            61,
            "--screenshot-dir",
            shots,
            "--screenshot-every",
            60,
            "--size",
            256,
            "--seed",
            1,
            *extra,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
        out[name] = load_png(shots / "frame_00060.png")
    return out


def test_a_rolled_head_pose_rolls_both_faces_by_that_angle(rolled):
    L = Limits()
    want = L.roll * math.tanh(20.0 / L.roll)  # what a face shows of a 20 degree roll
    img = rolled["on"]
    cart, morph_img = img[:, :256], img[:, 256:]
    assert eye_angle(cart[:150], cartoon.IRIS, 4, cartoon.IRIS_DEEP) == pytest.approx(want, abs=2.0)
    assert eye_angle(morph_img, IRIS, 14) == pytest.approx(want, abs=2.5)
    still = rolled["off"]
    assert abs(eye_angle(still[:150, :256], cartoon.IRIS, 4, cartoon.IRIS_DEEP)) < 1.0
    assert abs(eye_angle(still[:, 256:], IRIS, 14)) < 1.5
    # The morph's frame stays: its corners show the same backdrop either way.
    for y, x in ((2, 258), (2, 509), (253, 258), (253, 509)):
        assert np.abs(img[y, x].astype(int) - still[y, x].astype(int)).max() <= 3


def test_the_overlay_is_backed_unwrapped_and_covers_no_face(tmp_path):
    write_stream(tmp_path / "s.fcs", [(1.0, jaw(0.6), HeadPose(roll=10.0, x=8.0, y=6.0))])
    shots = {}
    for name, flag in (("with", "--overlay"), ("without", "--no-overlay")):
        r = run_client(
            "--stream",
            tmp_path / "s.fcs",
            "--headless",
            "--fast",
            "--frames",
            31,
            "--screenshot-dir",
            tmp_path / name,
            "--screenshot-every",
            30,
            "--seed",
            1,
            flag,
            timeout=120,
        )
        assert r.returncode == 0, r.stderr
        shots[name] = load_png(tmp_path / name / "frame_00030.png").astype(int)
    diff = np.abs(shots["with"] - shots["without"]).max(axis=2) > 0
    ys, xs = np.nonzero(diff)
    assert len(ys) > 1000
    # One block in the bottom left corner, a line per row of text: nothing wrapped, so
    # the block is wider than tall.
    assert ys.min() > 512 * 0.6 and np.ptp(xs) > 2 * np.ptp(ys)
    # Translucent: the backing darkens what is behind it without hiding it.
    box = shots["without"][ys.min() + 2 : ys.min() + 6, xs.min() + 2 : xs.min() + 6]
    seen = shots["with"][ys.min() + 2 : ys.min() + 6, xs.min() + 2 : xs.min() + 6]
    assert (seen < box).all() and seen.mean() > 0.15 * box.mean()
    # No face under it (it is in the cartoon's panel): none of the head's parts.
    face_colours = [
        cartoon.SKIN,
        cartoon.HAIR,
        cartoon.LIP,
        cartoon.EYE_WHITE,
        cartoon.BROW,
        cartoon.SKIN_SHADE,
        cartoon.EAR,
        cartoon.HAIR_SHADE,
    ]
    head = np.zeros(diff.shape, bool)
    for c in face_colours:
        head |= colour_mask(shots["without"].astype(np.uint8), c)
    assert not (head & diff).any()
