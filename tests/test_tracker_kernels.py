"""The compiled tracking kernels against OpenCV and the array version they replace."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from protocol.frame import encode_frame
from tracker_server.config import TrackerConfig
from tracker_server.pipeline import Pipeline
from tracker_server.synthetic.performer import SyntheticPerformer
from tracker_server.vision import kernels, rectification, tracking
from tracker_server.vision import segmentation as sg

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed")


@pytest.fixture(scope="module")
def every_colour():
    """All 2^24 BGR colours as one (4096, 4096, 3) image."""
    v = np.arange(256, dtype=np.uint8)
    img = np.empty((256, 256, 256, 3), np.uint8)
    img[..., 0] = v[:, None, None]
    img[..., 1] = v[None, :, None]
    img[..., 2] = v[None, None, :]
    return img.reshape(4096, 4096, 3)


@pytest.mark.parametrize(
    "low, high",
    [
        ((40, 60, 50), (85, 255, 240)),  # green
        ((170, 80, 60), (8, 255, 255)),  # red: the hue wraps
        ((100, 0, 0), (130, 255, 255)),  # blue, any saturation and brightness
        ((0, 0, 0), (179, 40, 70)),  # black
    ],
)
def test_colour_test_is_opencvs_for_every_colour(every_colour, low, high):
    bounds = sg.ColourBounds(low, high)
    want = bounds.mask_hsv(cv2.cvtColor(every_colour, cv2.COLOR_BGR2HSV))
    got = kernels.colour_mask(every_colour, kernels.pack_bounds(bounds))
    assert np.count_nonzero(want) > 0
    assert np.array_equal(got, want)


def _performer(scenario="calm", n=60, size=(640, 480)):
    perf = SyntheticPerformer(scenario, size=size, n_frames=n)
    return perf, [perf.frame(i) for i in range(n)]


def test_refinement_is_the_array_versions_bead_by_bead():
    # (the array version filters all beads' windows stacked, so a neighbour's window can
    # reach into a bead's rim: one bead at a time it has no neighbour)
    perf, frames = _performer(n=30)
    rng = np.random.default_rng(1)
    axis = np.array([-0.45, 0.75, -0.45], np.float32)
    axis /= np.linalg.norm(axis)
    worst, moved = 0.0, 0.0
    for f in frames[::5]:
        c = f.markers + rng.normal(0, 0.5, f.markers.shape)
        rad = np.full(14, 4.5, np.float32)
        for step in (1, 2):
            want = np.array(
                [
                    sg.refine_centres(f.image, c[j : j + 1], rad[j : j + 1], axis, step, compiled=False)[0]
                    for j in range(14)
                ]
            )
            got = sg.refine_centres(f.image, c, rad, axis, step, compiled=True)
            worst = max(worst, float(np.abs(got - want).max()))
            moved = max(moved, float(np.abs(got - c).max()))
    assert moved > 0.1  # the refinement did something
    assert worst < 1e-5


def _search_pairs(scenario):
    """(array version, compiled) results of every search the tracker made."""
    pairs = []
    orig = tracking.MarkerTracker._search

    def both(self, image, rects, expected, need, areas, sigmas, brow):
        self.compiled = False
        a = orig(self, image, rects, expected, need, areas, sigmas, brow)
        pairs.append((a, self._search_compiled(image, rects, expected, need, areas, sigmas, brow)))
        return a

    perf, frames = _performer(scenario, n=80)
    tracking.MarkerTracker._search = both
    try:
        p = Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high), session_id=b"kernels0")
        for i, f in enumerate(frames):
            p.process(f.image, i)
    finally:
        tracking.MarkerTracker._search = orig
    return pairs


def _beads(found):
    blobs, owner, q = found
    return sorted(zip(owner.tolist(), np.round(blobs.centre, 9).tolist(), np.round(q, 9).tolist()))


@pytest.mark.parametrize("scenario", ["calm", "hard"])
def test_search_finds_the_array_versions_beads(scenario):
    pairs = _search_pairs(scenario)
    compared = 0
    for a, c in pairs:
        if a[0].clipped.any() or c[0].clipped.any():
            continue  # a bead at its window's edge: the closing there reads what lies beyond
        compared += 1
        assert _beads(a) == _beads(c)
    assert compared >= 0.8 * len(pairs) > 50


def _jolted(frames):
    """The performer's frames with the camera knocked now and then: the whole picture moves
    by a few pixels at once, more than the head's predicted motion allows for without
    searching again, less than a reference bead's jump the layout must explain."""
    out, dx, dy = [], 0, 0
    for i, f in enumerate(frames):
        if i and i % 9 == 0:
            dx, dy = dx + (4 if i % 2 else -4), dy + (3 if i % 4 else -3)
        out.append(np.roll(f.image, (dy, dx), axis=(0, 1)))
    return out


def _track_all(scenario, steady: bool, centres="colour", n=80, jolt=False):
    if scenario == "hard":  # at its own 320x240, with the hand and the noise of its later frames
        perf = SyntheticPerformer(scenario, n_frames=200)
        frames = [perf.frame(i) for i in range(200)]
    else:
        perf, frames = _performer(scenario, n=n)
    images = _jolted(frames) if jolt else [f.image for f in frames]
    p = Pipeline(
        TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high, centres=centres), session_id=b"kernels0"
    )
    taken = [0]
    replans = [0]
    after_loss = [0]  # steady frames after a frame with a marker lost
    orig = tracking.MarkerTracker._track_steady
    orig_search = kernels.search

    def counted(self, image):
        had_lost = bool(self.last_pred.any())
        r = orig(self, image) if steady else None
        taken[0] += r is not None
        if r is not None:
            replans[0] += len(self.searched) > 7  # the features searched again
            after_loss[0] += had_lost
        return r

    tracking.MarkerTracker._track_steady = counted
    try:
        out = [p.process(img, i) for i, img in enumerate(images)]
    finally:
        tracking.MarkerTracker._track_steady = orig
        assert kernels.search is orig_search
    return out, taken[0], replans[0], after_loss[0]


@pytest.mark.parametrize(
    "scenario, centres, jolt",
    [
        ("calm", "colour", False),
        ("hard", "colour", False),
        ("turns", "threshold", False),
        ("calm", "colour", True),
    ],
)
def test_steady_frames_are_tracked_as_the_general_code_tracks_them(scenario, centres, jolt):
    fast, taken, replans, after_loss = _track_all(scenario, True, centres, jolt=jolt)
    slow, none, _, _ = _track_all(scenario, False, centres, jolt=jolt)
    assert none == 0 and taken >= 0.7 * sum(r.status == "tracked" for r in fast)
    if scenario == "hard":
        assert after_loss >= 5  # markers lost under the hand and noise, searched for again
    if jolt:
        assert replans >= 4  # the camera's knocks were searched for again in the steady path
    for a, b in zip(fast, slow):
        assert a.status == b.status
        if b.markers is not None:
            assert np.allclose(a.markers, b.markers, atol=1e-9, equal_nan=True)
        if b.packet is not None:
            assert encode_frame(a.packet) == encode_frame(b.packet)


def test_an_unusual_frame_is_left_to_the_general_code_untouched():
    perf, frames = _performer(n=12)
    p = Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high), session_id=b"kernels0")
    for i, f in enumerate(frames[:10]):
        p.process(f.image, i)
    tracker = p._calibrated()[1]
    img = frames[10].image.copy()
    x, y = np.rint(frames[10].markers[1]).astype(int)
    img[y - 12 : y + 13, x - 12 : x + 13] = (120, 150, 200)  # the right forehead bead gone
    before = {k: np.copy(v) if isinstance(v, np.ndarray) else v for k, v in tracker.__dict__.items()}
    assert tracker._track_steady(img) is None
    for k, v in before.items():
        now = tracker.__dict__[k]
        if isinstance(v, np.ndarray):
            assert np.array_equal(now, v, equal_nan=True), k
    r = tracker.track(img)  # the general code: the head model places the lost bead, or drops
    assert r.status in ("tracked", "dropped")
    if r.status == "tracked":
        assert r.predicted[1]


def test_feature_assignment_is_linear_sum_assignments():
    rng = np.random.default_rng(3)
    for _ in range(300):
        m, c = int(rng.integers(1, 5)), int(rng.integers(0, 9))
        cost = rng.uniform(0, 5, (m, c))
        ok = rng.uniform(size=(m, c)) < 0.7
        pick = kernels._assign(cost, ok, np.arange(m), np.arange(c))
        used = [p for p in pick if p >= 0]
        assert len(set(used)) == len(used)
        assert all(ok[r, p] for r, p in enumerate(pick) if p >= 0)
        big = np.where(ok, cost, 1e6)
        if c:
            r, k = linear_sum_assignment(big)
            keep = big[r, k] < 1e6
            want_n, want_cost = int(keep.sum()), float(big[r, k][keep].sum())
        else:
            want_n, want_cost = 0, 0.0
        got_cost = sum(cost[r, p] for r, p in enumerate(pick) if p >= 0)
        assert len(used) == want_n
        assert got_cost == pytest.approx(want_cost, abs=1e-9)


def test_homography_and_quad_check_are_the_rectification_modules():
    rng = np.random.default_rng(4)
    neutral = np.array([[0.0, 0.0], [100.0, 0.0], [90.0, 110.0], [10.0, 110.0]])
    bad = 0
    for _ in range(400):
        q = neutral * rng.uniform(0.5, 1.5) + rng.normal(0, 30, (4, 2))
        try:
            rectification.check_quad(q, neutral)
            want_ok = True
        except rectification.DegenerateQuad:
            want_ok = False
        assert kernels._quad_ok(q, neutral) == want_ok
        bad += not want_ok
        if want_ok:
            want = cv2.getPerspectiveTransform(q.astype(np.float32), neutral.astype(np.float32))
            got = kernels._homography(q, neutral)
            assert np.allclose(got, want, rtol=1e-9, atol=1e-12)
            assert np.allclose(kernels._invert3(got), np.linalg.inv(want), rtol=1e-7, atol=1e-10)
    assert 20 < bad < 380  # both kinds were tried


def test_the_array_version_tracks_without_numba():
    code = (
        "from tracker_server.vision import kernels; assert not kernels.AVAILABLE;"
        "from tracker_server.synthetic.performer import SyntheticPerformer;"
        "from tracker_server.config import TrackerConfig; from tracker_server.pipeline import Pipeline;"
        "perf = SyntheticPerformer('calm', size=(320, 240), n_frames=20);"
        "p = Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high), session_id=b'kernels0');"
        "print(sum(p.process(perf.frame(i).image, i).status == 'tracked' for i in range(20)))"
    )
    env = dict(os.environ, FACECAST_KERNELS="numpy")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout.strip()) >= 18


def test_a_kernel_compiles_without_a_writable_cache():
    # numba refuses cache=True at decoration where no cache directory can be written (a
    # read-only install and no writable home): the kernel is compiled uncached instead
    import numba

    asked = []

    def jit(cache, **opts):
        asked.append(cache)
        if cache:
            raise RuntimeError("cannot cache function 'twice': no locator available for file '<ro>'")
        return numba.njit(cache=False, **opts)

    def twice(x):
        return 2 * x

    k = kernels._kernel(jit=jit)(twice)
    assert asked == [True, False]
    assert k(21) == 42 and isinstance(k, numba.core.registry.CPUDispatcher)


def _turns_pipeline(n=60):
    perf, frames = _performer("turns", n=n)
    p = Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high), session_id=b"kernels0")
    for i, f in enumerate(frames[:40]):
        p.process(f.image, i)
    return p, frames


def test_the_pose_solve_and_the_3d_rectification_are_the_array_versions():
    import copy

    p, frames = _turns_pipeline()
    model, pose = p.model, p.pose
    assert p.texture is not None
    tex_pts = p.texture.points
    rng = np.random.default_rng(5)
    worst_pose = worst_rect = 0.0
    kinds = set()
    for j, f in enumerate(frames[40:]):
        ref = f.markers[list(tracking.REF)] + rng.normal(0, 0.3, (4, 2))
        measured = np.ones(4, bool)
        if j % 5 == 3:  # a reference bead predicted: three beads, three steps, the stronger prior
            measured[j % 4] = False
            ref[~measured] = np.nan
        brows = f.markers[2:8] + rng.normal(0, 0.3, (6, 2))
        brow_ok = rng.random(6) > 0.2
        brows[~brow_ok] = np.nan
        # the anchors where the pose puts them, some off by more than the Huber threshold
        tex_px = pose.predict(pose.R, pose.tvec - pose.C, None, tex_pts) + rng.normal(
            0, 1.5, (len(tex_pts), 2)
        )
        found = rng.random(len(tex_pts)) > 0.2
        # an expression since the last frame, or none yet; a predicted bead's offset unknown
        expr = None if j % 4 == 0 else rng.normal(0, 4, (14, 2))
        if expr is not None:
            expr[rng.random(14) < 0.2] = np.nan
        kinds.add((bool(measured.all()), expr is None))
        # the eyes still, or moved (the anchors beside them loosened)
        moved = 0.0 if j % 3 == 0 else float(rng.uniform(0, 0.5))
        results = []
        for compiled in (True, False):
            trial = copy.deepcopy(pose)
            trial.compiled = compiled
            trial.expression_px = expr
            trial.eyes_moved = moved
            R, t, rms = trial.estimate(
                ref, measured, texture=(tex_pts, tex_px, found, p.texture.near_eyes), brows=(brows, brow_ok)
            )
            rect = rectification.model_rectify(model, R, t, f.markers, compiled=compiled)
            results.append((R, t, rms, rect, trial.prev, trial.steps))
        (R1, t1, rms1, rect1, prev1, k1), (R0, t0, rms0, rect0, prev0, k0) = results
        assert k1 == k0  # the same number of steps
        worst_pose = max(
            worst_pose, float(np.abs(R1 - R0).max()), float(np.abs(t1 - t0).max()), abs(rms1 - rms0)
        )
        worst_rect = max(worst_rect, float(np.nanmax(np.abs(rect1 - rect0))))
        assert np.allclose(prev1[0], prev0[0], atol=1e-12) and np.allclose(prev1[1], prev0[1], atol=1e-9)
        pose.estimate(f.markers[list(tracking.REF)])  # the pose goes on frame to frame
    assert len(kinds) == 4  # four beads and three, with and without an expression
    assert worst_pose < 1e-9 and worst_rect < 1e-9


def test_a_pipeline_can_run_the_array_version_throughout():
    perf, frames = _performer(n=40)
    cfg = TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high)
    fast = Pipeline(cfg, session_id=b"kernels0")
    slow = Pipeline(cfg, session_id=b"kernels0", compiled=False)
    worst = 0.0
    for i, f in enumerate(frames):
        a, b = fast.process(f.image, i), slow.process(f.image, i)
        assert a.status == b.status
        worst = max(worst, float(np.nanmax(np.abs(a.markers - b.markers), initial=0.0)))
    assert fast.tracker.compiled and fast.pose.compiled
    assert not slow.tracker.compiled and not slow.pose.compiled
    assert worst < 0.05  # the compiled search and refinement differ only at windows' edges


def test_a_slow_first_compile_is_announced_and_a_load_from_the_cache_is_not(monkeypatch):
    said = []
    monkeypatch.setattr(kernels, "_warm", False)
    monkeypatch.setattr(kernels, "cached", lambda: False)
    monkeypatch.setattr(kernels, "_compile_all", lambda: time.sleep(0.6))
    kernels.warm(announce=said.append, after_s=0.1)
    assert len(said) == 1 and "compiling the tracker's kernels" in said[0]
    said.clear()
    # Kernels in the cache only load: not announced, even when a busy machine takes its time.
    monkeypatch.setattr(kernels, "_warm", False)
    monkeypatch.setattr(kernels, "cached", lambda: True)
    kernels.warm(announce=said.append, after_s=0.1)
    time.sleep(0.2)
    assert said == []
    monkeypatch.setattr(kernels, "cached", lambda: False)
    monkeypatch.setattr(kernels, "_warm", False)
    monkeypatch.setattr(kernels, "_compile_all", lambda: None)
    kernels.warm(announce=said.append, after_s=0.3)
    time.sleep(0.4)
    assert said == []
    kernels.warm(announce=said.append)  # once per process
    assert said == []


def test_the_compiled_nose_anchors_are_opencvs_lucas_kanade_on_a_real_head_turn():
    # the real turn fixture: each frame's anchors by the compiled Lucas-Kanade and by
    # calcOpticalFlowPyrLK from the same guess (where the bead pose puts them) agree
    from test_tracker_realface import load as load_fixture

    from tracker_server.vision.head_model import Camera, fit_average
    from tracker_server.vision.rigid_texture import RigidTexture

    frames, truth, _ = load_fixture("glasses_turn")
    neutral = np.array(truth[0]["markers"], float)
    h, w = frames[0].shape[:2]
    model = fit_average(neutral, Camera.default((w, h)))
    texs = [RigidTexture(frames[0], neutral, model, compiled=c) for c in (True, False)]
    assert all(t.usable for t in texs) and texs[0].compiled and not texs[1].compiled
    worst, agree, shifted = 0.0, 0, 0.0
    for k, img in enumerate(frames[1:], 1):
        # the guess: the calibration's anchors moved as the reference beads moved
        move = (np.array(truth[k]["markers"], float) - neutral)[list(tracking.REF)].mean(axis=0)
        guess = texs[0].image_points + move
        (p1, f1), (p0, f0) = (t.track(img, guess) for t in texs)
        agree += int((f1 == f0).all())
        both = f1 & f0
        if both.any():
            worst = max(worst, float(np.abs(p1[both] - p0[both]).max()))
            shifted = max(shifted, float(np.abs(p1[both] - texs[0].image_points[both]).max()))
    assert agree >= len(frames) - 2  # found alike (a borderline check may differ)
    assert shifted > 10  # the head turned: the anchors moved far from calibration
    assert worst < 0.05, worst  # OpenCV's fixed point against floating point
