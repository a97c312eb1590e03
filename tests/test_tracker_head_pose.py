"""Head model, 6-DoF head pose, its refinement from motion and rectification in 3-D."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.layout import EXPRESSION, REFERENCE, normalise
from tracker_server.config import ConfigError, TrackerConfig, load_config
from tracker_server.synthetic import face as sf
from tracker_server.synthetic.performer import SyntheticPerformer
from tracker_server.vision import head_pose, rectification
from tracker_server.vision.head_model import Camera, HeadModel, fit_average
from tracker_server.vision.head_pose import ModelPose, angles, rotation
from tracker_server.vision.model_refinement import SELECTION_F, Refiner

REF = list(REFERENCE)
EXPR = list(EXPRESSION)


@pytest.fixture(scope="module")
def turns():
    return SyntheticPerformer("turns", n_frames=300)


def exact_model(perf):
    """The synthetic performer's own bead centres as a head model (calibration camera frame)."""
    fm = perf.model
    c = fm.camera
    cam = Camera(c.f, c.f, c.cx, c.cy)
    R0, t0 = fm.neutral_pose.R, fm.neutral_pose.t
    pts = fm.neutral_centres @ R0.T + t0
    normals = sf.surface_normal(sf.skin_points(fm.neutral_xy)) @ R0.T
    return HeadModel(cam, pts, normals, cam.rays(perf.neutral), 1.0, True, pts[:, 2].copy())


def test_rotation_and_angles_are_inverse_and_match_the_synthetic_convention():
    for ypr in [(25, 0, 0), (0, 12, 0), (0, 0, -12), (20, -10, 8)]:
        R = rotation(*ypr)
        assert np.allclose(R, sf.rotation(*ypr), atol=1e-12)
        assert angles(R) == pytest.approx(ypr, abs=1e-9)
        assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)


def test_sign_conventions_in_the_image():
    # positive yaw: the nose (nearest the camera) moves to the image right of the face;
    # positive pitch: it moves down; positive roll: the face turns clockwise on screen
    nose = np.array([0.0, 0.0, -60.0])  # head frame, in front of the rotation centre
    right_eye = np.array([30.0, 0.0, 0.0])  # to the image right of it
    assert (rotation(10, 0, 0) @ nose)[0] > 0
    assert (rotation(0, 10, 0) @ nose)[1] > 0
    assert (rotation(0, 0, 10) @ right_eye)[1] > 0  # x towards y: clockwise with y down


def test_pose_of_known_synthetic_frames(turns):
    model = exact_model(turns)
    # solved to convergence on every third frame (big steps), and tracked frame by frame with
    # the default single step per frame
    for step, kw, tol in ((3, {"iterations": 6}, 0.01), (1, {}, 0.1)):
        pose = ModelPose(model)
        worst = np.zeros(6)
        for i in range(0, 300, step):
            markers, _, _, truth = turns.truth(i)
            R, t, rms = pose.estimate(markers[REF], **kw)
            assert rms < 0.05 or not kw  # (converged: the residual of its last step's start)
            hp = pose.head_pose(R, t)
            err = np.abs(
                np.subtract(
                    [hp.yaw, hp.pitch, hp.roll, hp.x, hp.y, hp.scale],
                    [truth.yaw, truth.pitch, truth.roll, truth.x, truth.y, truth.scale],
                )
            )
            worst = np.maximum(worst, err)
        assert worst[:3].max() < tol and worst[3:5].max() < 0.01 and worst[5] < 1e-3, (step, worst)
    # the sequence really turns: +/-25 degrees of yaw, +/-12 of pitch and roll
    yaws = [turns.truth(i)[3].yaw for i in range(0, 300, 3)]
    assert max(yaws) > 10 and min(yaws) < -10


def test_one_predicted_reference_bead_is_placed_from_the_other_three(turns):
    model = exact_model(turns)
    pose = ModelPose(model)
    for i in range(0, 200):
        markers, _, _, truth = turns.truth(i)
        if i % 20 == 19:
            k = REF[(i // 20) % 4]
            measured = np.array([j != k for j in REF])
            R, t, _ = pose.estimate(np.where(measured[:, None], markers[REF], np.nan), measured)
            assert np.abs(pose.predict(R, t, [k])[0] - markers[k]).max() < 0.5
            hp = pose.head_pose(R, t)
            assert abs(hp.yaw - truth.yaw) < 1.0 and abs(hp.pitch - truth.pitch) < 1.0
        else:
            pose.estimate(markers[REF])
    with pytest.raises(ValueError, match="three"):
        pose.estimate(markers[REF], np.array([True, False, False, True]))


def _unlike(model, forehead_mm):
    """``model`` with its forehead beads ``forehead_mm`` further back and its cheekbones as
    much nearer: a face far from the average (for the refinement to learn from)."""
    d = model.average_depth.copy()
    d[[0, 1]] += forehead_mm
    d[[8, 9]] -= forehead_mm
    return dataclasses.replace(model.with_depths(d, refined=False), average_depth=d)


def test_refinement_learns_the_performers_depths_from_head_motion(turns):
    cam = exact_model(turns).camera
    avg = _unlike(fit_average(turns.neutral, cam), 8.0)
    truth = exact_model(turns).depth
    rel = lambda d: d[REF] - d[REF].mean()  # noqa: E731
    assert np.abs(rel(avg.depth) - rel(truth)).max() > 7  # the model to start from is not this face
    rng = np.random.default_rng(1)
    pose, ref = ModelPose(avg), Refiner(avg, 30.0)
    model = avg
    for i in range(0, 240):
        markers, _, _, _ = turns.truth(i)
        obs = markers + rng.normal(0, 0.1, markers.shape)
        pose.estimate(obs[REF])
        new = ref.add(obs, np.zeros(14, bool), pose.R, pose.tvec)
        if new is not None:
            model = new
            pose.set_model(new)
    assert ref.solves >= 3 and model.refined
    assert np.abs(rel(model.depth) - rel(truth)).max() < 1.5
    errs = []
    for i in range(240, 300):
        markers, _, _, gt = turns.truth(i)
        R, t, _ = pose.estimate(markers[REF] + rng.normal(0, 0.1, (4, 2)))
        hp = pose.head_pose(R, t)
        errs.append([hp.yaw - gt.yaw, hp.pitch - gt.pitch, hp.roll - gt.roll])
    assert np.sqrt(np.mean(np.square(errs), axis=0)).max() < 1.0


@pytest.mark.parametrize("far_mm", [0.0, 8.0])
def test_the_refinement_keeps_the_average_head_for_a_face_near_it_and_learns_one_far_from_it(turns, far_mm):
    # the pose's own points and weights (the brows sideways), as the tracker refines them;
    # the face turns as the synthetic head does, and is either the average head itself (0:
    # what the average leaves unexplained is noise) or the synthetic head seen from a model
    # 8 mm unlike it
    exact = exact_model(turns)
    avg = fit_average(turns.neutral, exact.camera)
    start = _unlike(avg, far_mm)
    truth = avg.depth if far_mm == 0.0 else exact.depth
    rel = lambda d: d[REF] - d[REF].mean()  # noqa: E731
    rng = np.random.default_rng(2)
    follow, seen = ModelPose(exact), ModelPose(avg)
    pose = ModelPose(start)
    ref = Refiner(start, 30.0, points=head_pose.POSE_POINTS, weights=head_pose.POSE_WEIGHTS)
    model = start
    for i in range(0, 240):
        markers, _, _, _ = turns.truth(i)
        if far_mm == 0.0:
            R, t, _ = follow.estimate(markers[REF], iterations=3)
            markers = seen.predict(R, t, list(range(14)))
        obs = markers + rng.normal(0, 0.1, markers.shape)
        pose.estimate(obs[REF], brows=(obs[2:8], np.ones(6, bool)))
        new = ref.add(obs, np.zeros(14, bool), pose.R, pose.tvec)
        if new is not None:
            model = new
            pose.set_model(new)
    assert ref.solves >= 3
    if far_mm == 0.0:
        # the learned shape does not explain the key frames clearly better: the average stays
        assert ref.selection_f < SELECTION_F
        assert np.abs(rel(model.depth) - rel(truth)).max() < 0.5
    else:
        assert ref.selection_f > SELECTION_F
        assert np.abs(rel(start.depth) - rel(truth)).max() > 7
        assert np.abs(rel(model.depth) - rel(truth)).max() < 1.5


def test_rectification_in_3d_removes_the_parallax_a_homography_leaves(turns):
    model = exact_model(turns)
    pose = ModelPose(model)
    neutral, maxima = turns.neutral, turns.maxima
    e_model, e_homog = [], []
    for i in range(60, 300, 4):
        markers, _, params, _ = turns.truth(i)
        R, t, _ = pose.estimate(markers[REF])
        rect = rectification.model_rectify(model, R, t, markers)
        e_model.append(normalise(rect, neutral, maxima)[EXPR] - params[EXPR])
        H = rectification.homography(markers, neutral)
        e_homog.append(normalise(rectification.apply(H, markers), neutral, maxima)[EXPR] - params[EXPR])
    rms_model = np.sqrt(np.mean(np.square(e_model)))
    rms_homog = np.sqrt(np.mean(np.square(e_homog)))
    assert rms_model < 0.01 < 0.1 < rms_homog
    # a frontal, unmoved head maps every bead onto itself
    assert np.allclose(
        rectification.model_rectify(model, np.eye(3), np.zeros(3), neutral), neutral, atol=1e-9
    )


def test_camera_intrinsics_default_and_config(tmp_path):
    d = Camera.default((640, 480))
    assert (d.fx, d.fy, d.cx, d.cy) == (640.0, 640.0, 319.5, 239.5)
    cfg = tmp_path / "cam.toml"
    cfg.write_text(
        '[tracking]\nrectification = "homography"\n'
        "[camera]\nfx = 800\nfy = 810\ncx = 320\ncy = 240\nimage_size = [640, 480]\n"
    )
    c = load_config(cfg)
    assert c.rectification == "homography" and c.camera["fy"] == 810.0
    from tracker_server.pipeline import Pipeline

    cam = Pipeline(c).camera((1280, 960))
    assert cam.fx == pytest.approx(1600.0) and cam.cx == pytest.approx(640.5)
    for text, msg in [
        ('[tracker]\nrectification = "plane"\n', "rectification"),
        ("[camera]\nfx = 800\n", "needs fx, fy, cx and cy"),
        ("[camera]\nfx = 0\nfy = 1\ncx = 1\ncy = 1\n", "camera.fx"),
        ('[camera]\nfx = 8\nfy = 8\ncx = 1\ncy = 1\ndistortion = "none"\n', "distortion"),
        ("[camera]\nfx = 8\nfy = 8\ncx = 1\ncy = 1\nlens = 3\n", "unknown key camera.lens"),
        ("[tracker]\n[tracking]\n", "not both"),
    ]:
        cfg.write_text(text)
        with pytest.raises(ConfigError, match=msg):
            load_config(cfg)
    with pytest.raises(ConfigError):
        TrackerConfig(rectification="affine")


_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**7), 10**7),
    st.floats(allow_nan=True),
    st.text(max_size=5),
    st.lists(st.floats(allow_nan=True), max_size=9),
    st.lists(st.integers(-5, 10**6), max_size=3),
)


@settings(max_examples=60, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(["fx", "fy", "cx", "cy", "distortion", "image_size", "lens"]), _VALUES, max_size=7
    )
)
def test_camera_config_fuzz_is_valid_or_a_config_error(table):
    try:
        c = TrackerConfig(camera=table)
    except ConfigError as e:
        assert "camera" in str(e)
        return
    from tracker_server.pipeline import Pipeline

    cam = Pipeline(c).camera((640, 480))
    assert np.isfinite([cam.fx, cam.fy, cam.cx, cam.cy]).all() and cam.fx > 0


def test_a_distorted_camera_still_maps_the_calibration_frame_onto_itself(turns):
    cam = Camera(800.0, 800.0, 319.5, 239.5, (0.1, -0.05, 0.001, 0.0005, 0.0))
    model = fit_average(turns.neutral, cam)
    assert np.allclose(
        rectification.model_rectify(model, np.eye(3), np.zeros(3), turns.neutral), turns.neutral, atol=1e-3
    )
    # and the pose of the calibration view itself is the identity
    pose = ModelPose(model)
    R, t, _ = pose.estimate(cam.undistort(turns.neutral)[REF], iterations=3)
    assert np.allclose(R, np.eye(3), atol=1e-6) and np.abs(t).max() < 1e-3
