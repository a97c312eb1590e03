"""Pipeline: tracking rules (drop, re-initialise, predict), rectification, normalisation, packets."""

import numpy as np
import pytest
from tracker_support import draw, face_points, posed, zero_params

import protocol
from protocol.layout import REFERENCE
from tracker_server.config import TrackerConfig
from tracker_server.pipeline import Pipeline
from tracker_server.vision import rectification, tracking

SIZE = (320, 240)
N0 = face_points(SIZE)


def pipeline(**kw):
    kw.setdefault("smoothing", "none")
    return Pipeline(TrackerConfig(**kw), session_id=b"testsess")


def frame(pts, visible=None, seed=0):
    return draw(pts, SIZE, visible=visible, noise=1.5, seed=seed)


def test_first_frame_calibrates_with_exact_zero_parameters():
    pl = pipeline()
    r = pl.process(frame(N0), 1000)
    assert r.status == "calibrated" and r.reason == ""
    cal = r.new_calibration
    assert cal is pl.calibration and cal.epoch == 0 and cal.session_id == b"testsess"
    assert cal.image_size == SIZE
    assert np.abs(cal.neutral_array() - N0).max() < 0.5
    e = list(protocol.EXPRESSION)
    assert (r.params[e] == 0.0).all()  # exactly zero, not 1e-17
    assert np.isnan(r.params[list(REFERENCE)]).all()
    back = protocol.decode(protocol.encode(r.packet))
    assert back.params_array()[e].tolist() == [[0.0, 0.0]] * 10


def test_tracking_follows_head_motion_and_measures_expressions():
    # the frames are a flat drawing moved in 2-D: exactly what the homography removes
    pl = pipeline(rectification="homography")
    pl.process(frame(N0), 0)
    errs, perr = [], []
    for i in range(1, 30):
        par = zero_params()
        par[13, 1] = 0.6 * max(0.0, np.sin(i / 5))  # jaw
        par[10] = (-0.3 * np.sin(i / 7), -0.2)  # smile corner
        par[3, 1] = -0.4 * np.sin(i / 4)  # brow
        truth = posed(N0, par, roll=4 * np.sin(i / 9), shift=(15 * np.sin(i / 8), 6 * np.cos(i / 6)))
        r = pl.process(frame(truth, seed=i), i * 33333)
        assert r.status == "tracked", r.reason
        errs.append(np.linalg.norm(r.markers - truth, axis=1).mean())
        e = list(protocol.EXPRESSION)
        perr.append(np.abs(r.params[e] - par[e]).max())
    assert np.mean(errs) < 0.3
    assert np.max(perr) < 0.08  # a 2-D roll+shift is removed exactly by the homography
    assert r.packet.seq == 29  # sequence numbers count emitted packets


def test_search_regions_never_overlap():
    pl = pipeline()
    pl.process(frame(N0), 0)
    r = pl.process(frame(posed(N0, shift=(3, 2))), 1)
    rects = r.regions
    assert len(rects) == 7
    for i in range(7):
        for j in range(i + 1, 7):
            a, b = rects[i], rects[j]
            assert min(a[2], b[2]) <= max(a[0], b[0]) or min(a[3], b[3]) <= max(a[1], b[1])


def test_lost_expression_marker_is_predicted_and_flagged():
    pl = pipeline()
    pl.process(frame(N0), 0)
    vis = np.ones(14, bool)
    vis[12] = False
    truth = posed(N0, roll=3, shift=(6, -4))
    r = pl.process(frame(truth, visible=vis), 1)
    assert r.status == "tracked"
    assert r.predicted.tolist() == [i == 12 for i in range(14)]
    # its calibration position moved by the current head motion
    assert np.linalg.norm(r.markers[12] - truth[12]) < 0.6
    assert r.params[12].tolist() == [0.0, 0.0]
    assert r.packet.predicted_flags()[12] and not r.packet.predicted_flags()[13]
    assert protocol.decode(protocol.encode(r.packet)).predicted_flags()[12]


def test_a_lost_expression_marker_keeps_the_expression_it_last_showed():
    # A mouth corner lost in the middle of a broad smile is far more likely still smiling
    # than back at neutral: it keeps its last rectified position, moved with the head.
    pl = pipeline(rectification="homography")
    pl.process(frame(N0), 0)
    smile = zero_params()
    smile[11] = (0.3, -0.2)
    r = pl.process(frame(posed(N0, smile), seed=1), 33333)
    assert r.status == "tracked" and not r.predicted[11]
    shown = r.params[11].copy()
    assert np.abs(shown - (0.3, -0.2)).max() < 0.08
    vis = np.ones(14, bool)
    vis[11] = False
    moved = posed(N0, smile, shift=(5, 3))
    r = pl.process(frame(moved, visible=vis, seed=2), 66666)
    assert r.status == "tracked" and r.predicted[11]
    assert np.abs(r.params[11] - shown).max() < 0.02  # not [0, 0]
    assert np.linalg.norm(r.markers[11] - moved[11]) < 1.0  # where the smiling corner is


def test_lost_reference_drops_then_reinitialises_by_itself():
    pl = pipeline()
    pl.process(frame(N0), 0)
    hidden = np.ones(14, bool)
    hidden[[8, 9]] = False  # two reference beads: no pose, the frame is dropped
    statuses = [pl.process(frame(posed(N0, shift=(2, 0)), visible=hidden), i) for i in range(1, 8)]
    assert [r.status for r in statuses] == ["dropped"] * 4 + ["searching"] * 3
    assert "m8 (your right cheekbone)" in statuses[0].reason
    assert all(r.packet is None and r.params is None for r in statuses)
    # the face comes back elsewhere: re-acquired against the stored calibration, no new epoch
    back = posed(N0, shift=(25, -10))
    r = pl.process(frame(back), 9)
    assert r.status == "tracked" and r.new_calibration is None
    assert pl.calibration.epoch == 0
    assert np.linalg.norm(r.markers - back, axis=1).max() < 0.6
    assert r.packet.seq == 1  # dropped frames emitted nothing


def test_without_auto_reinit_it_recalibrates_after_too_many_drops():
    pl = pipeline(auto_reinit=False, max_dropped=2)
    pl.process(frame(N0), 0)
    hidden = np.ones(14, bool)
    hidden[[0, 1]] = False
    st = [pl.process(frame(N0, visible=hidden), i).status for i in range(1, 4)]
    assert st == ["dropped", "dropped", "searching"]
    r = pl.process(frame(N0), 5)
    assert r.status == "calibrated" and r.new_calibration.epoch == 1


def test_requested_recalibration_bumps_the_epoch():
    pl = pipeline()
    pl.process(frame(N0), 0)
    pl.process(frame(N0), 1)
    pl.request_recalibration()
    r = pl.process(frame(posed(N0, shift=(5, 5))), 2)
    assert r.status == "calibrated" and r.new_calibration.epoch == 1
    assert r.packet.epoch == 1


def test_degenerate_quad_is_reported_and_the_frame_dropped(monkeypatch):
    pl = pipeline()
    pl.process(frame(N0), 0)
    real = rectification.homography

    def folded(current, neutral):
        c = np.array(current, float)
        c[[0, 1]] = c[[1, 0]]  # forehead markers crossed over
        return real(c, neutral)

    monkeypatch.setattr(tracking.rectification, "homography", folded)
    r = pl.process(frame(N0), 1)
    assert r.status == "dropped" and "folded" in r.reason
    assert r.packet is None and r.params is None
    monkeypatch.setattr(tracking.rectification, "homography", real)
    assert pl.process(frame(N0), 2).status == "tracked"


@pytest.mark.parametrize(
    "quad,why",
    [
        ([[0, 0], [10, 0], [10, 10], [0, 10]], None),
        ([[10, 0], [0, 0], [10, 10], [0, 10]], "folded"),
        ([[0, 0], [10, 0], [10, 0.01], [0, 0.01]], "area"),
        ([[0, 0], [100, 0], [100, 100], [0, 100]], "area"),
        ([[0, 0], [10, 0], [np.nan, 10], [0, 10]], "unknown"),
    ],
)
def test_check_quad(quad, why):
    ref = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    if why is None:
        rectification.check_quad(np.array(quad, float), ref)
    else:
        with pytest.raises(rectification.DegenerateQuad, match=why):
            rectification.check_quad(np.array(quad, float), ref)


def test_normalisation_matches_design_md():
    """A frontal, unmoved face with known displacements: params = clamp(d / max), quantised."""
    pl = pipeline()
    r0 = pl.process(frame(N0), 0)
    n = r0.new_calibration.neutral_array()
    face_width = abs(n[2, 0] - n[7, 0])
    face_height = (abs(n[2, 1] - n[10, 1]) + abs(n[7, 1] - n[11, 1])) / 2
    forehead = (abs(n[0, 1] - n[3, 1]) + abs(n[1, 1] - n[6, 1])) / 2
    mouth = abs(n[10, 0] - n[11, 0])
    moved = N0.copy()
    moved[13, 1] += 4.0  # bottom lip down: v = 4 / (face height / 3)
    moved[10, 0] -= 3.0  # left mouth corner out: h = -3 / ((face width - mouth width) / 2)
    moved[5, 1] -= 2.0  # right inner brow up: v = -2 / (forehead height / 3)
    moved[12, 0] += 50.0  # far beyond its maximum: clamped to 1... if still found
    r = pl.process(frame(moved), 1)
    q = lambda v: np.floor(np.clip(v, -1, 1) * 127 + 0.5) / 127  # noqa: E731
    assert r.params[13, 1] == pytest.approx(q(4.0 / (face_height / 3)), abs=1.01 / 127)
    assert r.params[10, 0] == pytest.approx(q(-3.0 / ((face_width - mouth) / 2)), abs=1.01 / 127)
    assert r.params[5, 1] == pytest.approx(q(-2.0 / (forehead / 3)), abs=1.01 / 127)
    assert r.params[4, 0] == pytest.approx(0.0, abs=1.01 / 127)
    if not r.predicted[12]:
        assert r.params[12, 0] == 1.0  # far beyond its maximum: clamped
    # every decoded value is an exact multiple of 1/127 in [-1, 1]
    e = list(protocol.EXPRESSION)
    assert np.allclose(r.params[e] * 127, np.round(r.params[e] * 127))
    assert np.abs(r.params[e]).max() <= 1.0


def test_head_pose_block_reports_roll_shift_and_scale():
    pl = pipeline()
    pl.process(frame(N0), 0)
    for i in range(1, 11):  # move there over ten frames
        k = i / 10
        r = pl.process(frame(posed(N0, roll=8 * k, shift=(10 * k, -5 * k), scale=1 + 0.1 * k)), i)
    hp = r.packet.head_pose
    assert hp.roll == pytest.approx(8, abs=0.7)
    assert hp.scale == pytest.approx(1.1, abs=0.02)
    # x, y: the shift of the reference markers' centre
    ref = list(REFERENCE)
    moved = posed(N0, roll=8, shift=(10, -5), scale=1.1)[ref].mean(axis=0) - N0[ref].mean(axis=0)
    assert (hp.x, hp.y) == pytest.approx(tuple(moved), abs=0.5)
    # yaw and pitch come from foreshortening (cos of the angle): coarse near frontal
    assert abs(hp.yaw) < 7 and abs(hp.pitch) < 7
    assert Pipeline(TrackerConfig(), head_pose=False).with_head_pose is False


def test_auto_colour_learns_red_beads_and_wrapping_bounds():
    img = draw(N0, SIZE, colour=(30, 20, 210), lips=(110, 105, 185))  # red beads, hue near 178
    pl = Pipeline(TrackerConfig(auto_colour=True))  # default green bounds to start with
    r = pl.process(img, 0)
    assert r.status == "calibrated", r.reason
    b = pl.learned_bounds
    assert b is not None
    # hue 178 lies inside the learned range, which may wrap through 0
    assert (b.low[0] <= 178 or 178 <= b.high[0]) if b.wraps else (b.low[0] <= 178 <= b.high[0])
    assert pl.process(draw(posed(N0, shift=(3, 1)), SIZE, colour=(30, 20, 210)), 1).status == "tracked"
    # without auto colour the same frame fails and says what it found
    r2 = Pipeline(TrackerConfig()).process(img, 0)
    assert r2.status == "searching" and "found 0 of 14" in r2.reason


def test_a_new_image_size_recalibrates():
    pl = pipeline()
    pl.process(frame(N0), 0)
    big = face_points((640, 480))
    r = pl.process(draw(big, (640, 480)), 1)
    assert r.status == "calibrated" and r.new_calibration.image_size == (640, 480)
    assert r.new_calibration.epoch == 1


def test_bad_images_are_refused_with_a_clear_error():
    with pytest.raises(ValueError, match=r"\(h, w, 3\) uint8 BGR"):
        pipeline().process(np.zeros((10, 10), np.uint8), 0)


def test_a_bead_out_of_order_with_the_face_is_lost_rather_than_taken():
    # the top lip bead is hidden and a bead-coloured speck sits just above the bottom lip,
    # within the top lip's range but below where the layout lets the top lip go
    size = (640, 480)
    n0 = face_points(size)
    pl = pipeline()
    pl.process(draw(n0, size, noise=1.5), 0)
    vis = np.ones(14, bool)
    vis[12] = False
    x, y = n0[13] - 0.3 * (n0[13] - n0[12])
    img = draw(n0, size, visible=vis, noise=1.5, seed=1, extra=[(x, y, 1.5, (40, 200, 40))])
    r = pl.process(img, 33333)
    assert r.status == "tracked"
    assert r.predicted[12]  # lost, not placed on the speck
    assert not r.predicted[13] and np.linalg.norm(r.markers[13] - n0[13]) < 0.5


def test_a_reference_marker_off_the_face_layout_drops_the_frame():
    pl = pipeline()
    pl.process(frame(N0), 0)
    pts = N0.copy()
    vis = np.ones(14, bool)
    vis[9] = False  # right cheekbone hidden ...
    extra = [(N0[9, 0] + 9, N0[9, 1] + 9, 3.4, (40, 200, 40))]  # ... a bead-coloured blob near it
    img = draw(pts, SIZE, visible=vis, noise=1.5, seed=2, extra=extra)
    r = pl.process(img, 33333)
    assert r.status == "dropped" and r.packet is None
    assert tracking.layout_residual(N0[list(REFERENCE)], N0[list(REFERENCE)] * 1.2 + 5).max() < 1e-9
