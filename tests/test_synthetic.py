"""The synthetic performer: determinism, exact ground truth, scenarios, video round trip."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from protocol.frame import HeadPose
from protocol.layout import EXPRESSION, REFERENCE, FaceMetrics
from tracker_server.synthetic import face as sf
from tracker_server.synthetic.__main__ import main
from tracker_server.synthetic.performer import (
    SCENARIOS,
    SyntheticFrame,
    SyntheticPerformer,
    write_video,
)


def bead_mask(image, low, high):
    """HSV threshold with the wrapping-hue convention (low[0] > high[0] wraps through 0)."""
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    low, high = np.array(low), np.array(high)
    if low[0] <= high[0]:
        return cv2.inRange(hsv, low, high) > 0
    a = cv2.inRange(hsv, low, np.array([179, high[1], high[2]]))
    b = cv2.inRange(hsv, np.array([0, low[1], low[2]]), high)
    return (a | b) > 0


def blob_centroid(mask, centre, radius):
    x, y = centre
    r = radius + 3
    y0, x0 = int(y - r), int(x - r)
    sub = mask[y0 : int(y + r) + 1, x0 : int(x + r) + 1]
    ys, xs = np.nonzero(sub)
    return np.array([xs.mean() + x0, ys.mean() + y0]), len(xs)


@pytest.fixture(scope="module")
def calm():
    return SyntheticPerformer("calm", seed=3)


def test_frames_are_deterministic_and_random_access(calm):
    later = calm.frame(137)
    calm.frame(5)
    again = SyntheticPerformer("calm", seed=3).frame(137)
    assert np.array_equal(later.image, again.image)
    assert np.array_equal(later.markers, again.markers)
    assert later.head_pose == again.head_pose
    other = SyntheticPerformer("calm", seed=4).frame(137)
    assert not np.array_equal(later.image, other.image)
    # Per-frame noise differs between frames even when the scene does not.
    assert not np.array_equal(calm.frame(1).image, calm.frame(2).image)


def test_frame_fields(calm):
    f = calm.frame(90)
    assert isinstance(f, SyntheticFrame)
    assert f.index == 90 and f.t_us == 3_000_000
    assert f.image.shape == (480, 640, 3) and f.image.dtype == np.uint8
    assert f.markers.shape == (14, 2) and f.visible.shape == (14,) and f.visible.dtype == bool
    assert f.params.shape == (14, 2)
    assert np.isnan(f.params[list(REFERENCE)]).all()
    assert np.isfinite(f.params[list(EXPRESSION)]).all()
    assert isinstance(f.head_pose, HeadPose)
    assert f.occluded is False
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.index = 3
    with pytest.raises(ValueError):
        f.markers[0, 0] = 1.0  # ground truth is read-only


def test_neutral_frontal_start(calm):
    for i in (0, 30, 59):
        f = calm.frame(i)
        assert f.head_pose == HeadPose(0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
        np.testing.assert_allclose(f.markers, calm.neutral, atol=1e-9)
        assert np.all(np.nan_to_num(f.params) == 0)
    np.testing.assert_array_equal(calm.frame(0).markers, calm.neutral)
    moved = [calm.frame(i) for i in range(75, 300, 15)]
    assert max(abs(f.head_pose.yaw) for f in moved) > 1.0
    assert max(np.nanmax(np.abs(f.params)) for f in moved) > 0.2


def test_displacement_identity_in_frame0_pose(calm):
    """At the calibration pose, a bead moves by exactly params * maxima pixels."""
    maxima = FaceMetrics.from_neutral(calm.neutral).maxima()
    model = calm.model
    checked = 0
    for t in np.arange(2.0, 40.0, 0.37):
        p = calm.script.params(t)
        if not np.nanmax(np.abs(p)) > 0.05:
            continue
        xy = model.expression_skin_xy(p * maxima)
        moved = model.project_centres(sf.bead_centres(xy, model.radii), model.neutral_pose)
        want = calm.neutral + np.nan_to_num(p * maxima)
        assert np.max(np.abs(moved - want)) < 0.05
        # The beads really moved over the 3-D skin: their depth changed too.
        centres = sf.bead_centres(xy, model.radii)
        assert not np.allclose(centres[:, 2], model.neutral_centres[:, 2])
        checked += 1
    assert checked > 20


def test_face_is_not_flat_and_is_shaped_like_a_face(calm):
    z = calm.model.neutral_centres[:, 2]  # negative = towards the camera
    assert z.max() - z.min() > 15.0
    # as on measured faces (head_model.AVERAGE_FACE): the forehead beads in front of the
    # cheekbones, the lips in front of both, the brows deeper at their outer ends
    assert z[0] < z[8] - 5 and z[12] < z[0] - 5
    assert z[2] > z[4] + 10 and z[7] > z[5] + 10


def test_head_pose_matches_projection():
    perf = SyntheticPerformer("turns", seed=1)
    f = perf.frame(200)
    hp = f.head_pose
    model = perf.model
    pose = model.pose(hp.yaw, hp.pitch, hp.roll, hp.x, hp.y, hp.scale)
    # Reconstruct the markers from the stated pose and the true skin points.
    xy = model.expression_skin_xy(f.params * perf.maxima)
    got = model.project_centres(sf.bead_centres(xy, model.radii), pose)
    np.testing.assert_allclose(got, f.markers, atol=1e-6)
    # x, y: the image shift of the reference quad's centroid; scale: 1 / depth of the
    # reference beads' 3-D centroid.
    ref = list(REFERENCE)
    shift = f.markers[ref].mean(0) - perf.neutral[ref].mean(0)
    np.testing.assert_allclose(shift, (hp.x, hp.y), atol=1e-6)
    assert abs(hp.yaw) > 5 and abs(hp.x) > 5
    z0 = model.neutral_pose.to_camera(model.face_centre)[2]
    assert z0 / pose.to_camera(model.face_centre)[2] == pytest.approx(hp.scale, abs=1e-12)

    # Signs: positive yaw moves the nose (forward of the face centre) to the image right.
    # (facecast convention, docs/interop.md: yaw > 0 towards image right, pitch > 0
    # chin down, roll > 0 clockwise in the image.)
    def nose_shift(**motion):
        nose = np.array([[0.0, 5.0, float(sf.front_z(0.0, 5.0))]])
        return (
            model.project_centres(nose, model.pose(**motion))
            - model.project_centres(nose, model.neutral_pose)
        )[0]

    assert nose_shift(yaw=20)[0] > 5
    assert nose_shift(pitch=20)[1] > 5
    # Chin down brings the forehead closer: the forehead beads look larger.
    up = sf.bead_centres(model.neutral_xy, model.radii)
    z = model.pose(pitch=20).to_camera(up)[:, 2] - model.neutral_pose.to_camera(up)[:, 2]
    assert z[0] < -5 and z[13] > 5
    roll = model.pose(roll=20)
    right = model.project_centres(up, roll)[9] - model.project_centres(up, roll)[8]
    assert right[1] > 0  # the cheek line turns clockwise on screen


@pytest.mark.parametrize("name", ["calm", "colour"])
def test_beads_are_where_markers_say(name):
    spec = dataclasses.replace(SCENARIOS[name], noise=0.0)
    perf = SyntheticPerformer(spec, seed=2)
    for i in (0, 170):
        f = perf.frame(i)
        mask = bead_mask(f.image, perf.hsv_low, perf.hsv_high)
        for k in (0, 1, 8, 9, 12):  # beads on plain skin (forehead, cheeks, top lip)
            c, n = blob_centroid(mask, f.markers[k], f.radii[k])
            assert n > 0.7 * np.pi * f.radii[k] ** 2
            assert np.hypot(*(c - f.markers[k])) < 0.3, (k, c, f.markers[k])


def test_highlight_is_near_white_and_small():
    spec = dataclasses.replace(SCENARIOS["calm"], noise=0.0)
    perf = SyntheticPerformer(spec)
    f = perf.frame(0)
    x, y = np.round(f.markers[0]).astype(int)
    r = int(np.ceil(f.radii[0]))
    patch = f.image[y - r : y + r + 1, x - r : x + r + 1]
    hsv = cv2.cvtColor(patch, cv2.COLOR_BGR2HSV).reshape(-1, 3)
    brightest = hsv[np.argmax(patch.reshape(-1, 3).sum(1))]
    assert brightest[1] < 100 and brightest[2] > 200  # desaturated, bright: a highlight
    mask = bead_mask(patch, perf.hsv_low, perf.hsv_high)
    assert mask.sum() > 0.7 * np.pi * f.radii[0] ** 2  # it does not eat the bead


def test_reference_beads_larger_and_beads_never_touch():
    for name in ("calm", "turns", "hard"):
        perf = SyntheticPerformer(name)
        f = perf.frame(0)
        ref = f.radii[list(REFERENCE)]
        expr = f.radii[list(EXPRESSION)]
        assert ref.min() > 1.4 * expr.max()
        for i in range(0, 300, 3):
            m, r, _, _ = perf.truth(i)
            d = np.hypot(*(m[:, None] - m[None]).transpose(2, 0, 1))
            gap = d - (r[:, None] + r[None])
            np.fill_diagonal(gap, np.inf)
            assert gap.min() > 1.0, (name, i)


def test_hand_occludes_beads_in_hard():
    perf = SyntheticPerformer("hard")
    first, count = SCENARIOS["hard"].hand
    assert count == 12
    frames = {i: perf.frame(i) for i in [*range(first - 1, first + count + 1, 2), first + count]}
    assert not frames[first - 1].occluded and frames[first - 1].visible.all()
    hidden = [f for i, f in frames.items() if first <= i < first + count and f.occluded]
    assert hidden and any((~f.visible).sum() >= 3 for f in hidden)
    assert not frames[first + count].occluded
    # Hidden beads really are (partly) under the hand, and where the hand covers a
    # bead's centre no bead colour shows there.
    f = max(hidden, key=lambda f: (~f.visible).sum())
    cover = perf._hand_cover(f.index, perf._scene(f.index / perf.fps))
    mask = bead_mask(f.image, perf.hsv_low, perf.hsv_high)
    centred = 0
    for k in np.nonzero(~f.visible)[0]:
        x, y = np.round(f.markers[k]).astype(int)
        r = int(np.ceil(f.radii[k]))
        assert cover[y - r : y + r + 1, x - r : x + r + 1].max() > 0.02
        if cover[y - 1 : y + 2, x - 1 : x + 2].min() > 0.99:
            assert mask[y - 1 : y + 2, x - 1 : x + 2].sum() <= 2
            centred += 1
    assert centred >= 2
    for k in np.nonzero(f.visible)[0]:
        x, y = f.markers[k]
        r = f.radii[k]
        assert cover[int(y - r) : int(y + r) + 1, int(x - r) : int(x + r) + 1].max() < 0.05


def test_hand_is_not_bead_coloured():
    first, count = SCENARIOS["hard"].hand
    spec = dataclasses.replace(SCENARIOS["hard"], noise=0.0, jpeg=None, blur=0.0, distractor=False)
    perf = SyntheticPerformer(spec)
    i = first + count // 2
    f = perf.frame(i)
    cover = perf._hand_cover(i, perf._scene(i / perf.fps))
    hand = cover > 0.95
    assert hand.sum() > 2000  # a big hand, mostly over the face
    assert not bead_mask(f.image, perf.hsv_low, perf.hsv_high)[hand].any()
    hue = cv2.cvtColor(f.image, cv2.COLOR_BGR2HSV)[..., 0][hand]
    assert 5 <= np.median(hue) <= 25  # skin-toned


def test_hard_has_a_distractor_off_the_face():
    spec = dataclasses.replace(SCENARIOS["hard"], noise=0.0, jpeg=None, blur=0.0)
    perf = SyntheticPerformer(spec)
    f = perf.frame(0)
    mask = bead_mask(f.image, perf.hsv_low, perf.hsv_high).astype(np.uint8)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask)
    far = [c for c in cents[1:] if np.min(np.hypot(*(f.markers - c).T)) > 20]
    assert len(far) == 1  # one bead-coloured object off the face
    assert n - 1 == 15


def test_scenarios_have_their_properties():
    assert {"calm", "turns", "hard", "colour", "demo"} <= set(SCENARIOS)
    for name, size, frames in (
        ("calm", (640, 480), 300),
        ("turns", (640, 480), 300),
        ("hard", (320, 240), 300),
        ("colour", (640, 480), 300),
    ):
        perf = SyntheticPerformer(name)
        assert perf.size == size and perf.n_frames == frames and perf.scenario == name
        assert perf.frame(0).image.shape == (size[1], size[0], 3)
    demo = SyntheticPerformer("demo")
    assert demo.n_frames is None and demo.size == (640, 480)
    with pytest.raises(TypeError):
        len(demo)
    assert demo.frame(100_000).image.shape == (480, 640, 3)
    turns = SyntheticPerformer("turns")
    poses = [turns.truth(i)[3] for i in range(60, 300, 2)]
    assert max(abs(p.yaw) for p in poses) > 18
    assert max(abs(p.pitch) for p in poses) > 7 and max(abs(p.roll) for p in poses) > 7
    assert max(abs(p.x) for p in poses) > 40 and max(abs(p.scale - 1) for p in poses) > 0.08
    calm = SyntheticPerformer("calm")
    poses = [calm.truth(i)[3] for i in range(60, 300, 2)]
    assert max(max(abs(p.yaw), abs(p.pitch), abs(p.roll)) for p in poses) <= 5.0
    assert SyntheticPerformer("calm").hsv_low == (50, 120, 70)
    colour = SyntheticPerformer("colour")
    assert colour.hsv_low[0] > colour.hsv_high[0]  # wrapping red hue range


def test_colour_beads_are_not_green():
    f = SyntheticPerformer("colour").frame(0)
    green = bead_mask(f.image, SCENARIOS["calm"].hsv_low, SCENARIOS["calm"].hsv_high)
    assert green.sum() < 10
    red = bead_mask(f.image, SCENARIOS["colour"].hsv_low, SCENARIOS["colour"].hsv_high)
    n = cv2.connectedComponents(red.astype(np.uint8))[0] - 1
    assert n == 14


def test_demo_loops_seamlessly():
    demo = SyntheticPerformer("demo")
    period = demo._loop
    assert period is not None and period > 60
    hold = SCENARIOS["demo"].neutral_hold
    a = demo.script.params(demo._script_time(hold + period - 1 / 30))
    b = demo.script.params(demo._script_time(hold + period + 1 / 30))
    assert np.nanmax(np.abs(a - b)) < 0.05


def test_bad_arguments_give_clear_errors():
    with pytest.raises(ValueError, match="unknown synthetic scenario 'nope'.*calm"):
        SyntheticPerformer("nope")
    with pytest.raises(ValueError, match="too small"):
        SyntheticPerformer("calm", size=(10, 10))
    with pytest.raises(ValueError, match="fps"):
        SyntheticPerformer("calm", fps=0)
    with pytest.raises(IndexError):
        SyntheticPerformer("calm", n_frames=5).frame(5)
    with pytest.raises(ValueError, match="endless"):
        write_video(SyntheticPerformer("demo"), "/nonexistent/x.avi")
    with pytest.raises(ValueError, match="directory /nonexistent/dir does not exist"):
        write_video(SyntheticPerformer("calm", n_frames=1), "/nonexistent/dir/x.avi")


def test_size_override_keeps_the_framing():
    small = SyntheticPerformer("calm", size=(320, 240))
    big = SyntheticPerformer("calm")
    np.testing.assert_allclose(small.neutral * 2, big.neutral, atol=1.0)


def test_video_round_trip_is_lossless(tmp_path):
    perf = SyntheticPerformer("hard", n_frames=4)
    path = write_video(perf, tmp_path / "hard.avi")
    cap = cv2.VideoCapture(str(path))
    got = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        got.append(img)
    cap.release()
    assert len(got) == 4
    for i, img in enumerate(got):
        assert np.array_equal(img, perf.frame(i).image)


def test_png_fallback_codec_is_lossless_too(tmp_path):
    perf = SyntheticPerformer("colour", size=(160, 120), n_frames=2)
    path = write_video(perf, tmp_path / "c.avi", codec="PNG ")
    cap = cv2.VideoCapture(str(path))
    for i in range(2):
        ok, img = cap.read()
        assert ok and np.array_equal(img, perf.frame(i).image)
    cap.release()


@pytest.mark.parametrize("name", ["calm", "turns", "hard", "colour", "demo"])
def test_every_scenario_starts_neutral_and_frontal(name):
    perf = SyntheticPerformer(name)
    for i in range(0, 60, 6):
        markers, _, params, pose = perf.truth(i)
        assert pose == HeadPose(0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
        np.testing.assert_allclose(markers, perf.neutral, atol=1e-9)
        assert np.all(np.nan_to_num(params) == 0)
    assert perf.truth(75)[3] != HeadPose()


def test_cli_writes_a_video(tmp_path, capsys):
    out = tmp_path / "c.avi"
    assert main(["calm", str(out), "--frames", "2", "--seed", "1"]) == 0
    assert out.stat().st_size > 0 and "2 frames" in capsys.readouterr().out
    assert main(["nope", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown synthetic scenario" in err


def test_noise_levels_match_the_scenarios():
    # Two neutral frames differ only by their noise: std(diff) = sqrt(2) * sigma
    # (away from saturation, on the plain wall).
    for name, sigma in (("calm", 2.0), ("turns", 3.0)):
        perf = SyntheticPerformer(name)
        a = perf.frame(10).image[:80, :120].astype(float)
        b = perf.frame(11).image[:80, :120].astype(float)
        assert np.std(a - b) / np.sqrt(2) == pytest.approx(sigma, rel=0.15)


def test_lighting_drifts_in_turns():
    perf = SyntheticPerformer("turns")
    wall = [perf.frame(i).image[:60, :80].mean() for i in range(60, 300, 12)]
    assert max(wall) / min(wall) > 1.4  # +/-30 % gain: up to 1.86
    assert np.std([perf.frame(i).image[:60, :80].mean() for i in (0, 20, 40)]) < 0.5


def test_motion_blur_smears_beads_but_keeps_their_centres():
    spec = dataclasses.replace(
        SCENARIOS["hard"], noise=0.0, jpeg=None, distractor=False, hand=None, size=(640, 480)
    )
    perf = SyntheticPerformer(spec)
    sharp = SyntheticPerformer(dataclasses.replace(spec, blur=0.0))
    # The fastest of a few frames.
    speed = {i: np.hypot(*(perf.truth(i + 1)[0] - perf.truth(i - 1)[0]).mean(0)) for i in range(70, 300, 10)}
    i = max(speed, key=speed.get)
    assert speed[i] > 4  # px per two frames at 640x480
    f, g = perf.frame(i), sharp.frame(i)
    assert np.array_equal(f.markers, g.markers)
    mask = bead_mask(f.image, perf.hsv_low, perf.hsv_high)
    for k in (0, 1, 8, 9):
        c, n = blob_centroid(mask, f.markers[k], f.radii[k] + 3)
        assert np.hypot(*(c - f.markers[k])) < 0.5
    # Blurred: the frames differ around the beads and the bead edge is softer.
    assert np.abs(f.image.astype(int) - g.image).max() > 40


@pytest.mark.parametrize("name", ["calm", "colour"])
def test_only_beads_are_saturated(name):
    # Skin, lips, brows, hair, mouth and eyes stay at S <= 75, so a tracker's
    # (looser) colour bounds cannot grow a bead into its surroundings.
    spec = dataclasses.replace(SCENARIOS[name], noise=0.0)
    perf = SyntheticPerformer(spec)
    for i in (0, 150, 250):
        f = perf.frame(i)
        hsv = cv2.cvtColor(f.image, cv2.COLOR_BGR2HSV)
        ys, xs = np.nonzero(hsv[..., 1] > 85)
        d = np.hypot(xs[:, None] - f.markers[:, 0], ys[:, None] - f.markers[:, 1]) - f.radii
        assert d.min(axis=1).max() < 1.5
