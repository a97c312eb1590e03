"""The eyes: openness, blinks and winks, iris and gaze, from the frames the beads are tracked in.

Real faces (tests/data/eyes_*: real footage, painted beads, the development set's eye
truth) and the synthetic performer, whose eyes blink, wink and look around with
exact truth (tracker_server/synthetic/eyes.py).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from tracker_support import read_video

from protocol.frame import EYES_SIZE, FramePacket, decode_frame, encode_frame
from tracker_server.cli.track import record
from tracker_server.config import TrackerConfig
from tracker_server.pipeline import Pipeline
from tracker_server.synthetic import eye_score
from tracker_server.synthetic.performer import SCENARIOS, SyntheticPerformer
from tracker_server.vision import eyes as E
from tracker_server.vision import kernels, rectification

DATA = Path(__file__).parent / "data"
REAL = ("eyes_looks_blue", "eyes_faces_green", "eyes_glasses_green", "eyes_glances_green")


def load_real(name):
    frames = read_video(DATA / f"{name}.avi")
    truth = json.loads((DATA / f"{name}.truth.json").read_text())["frames"]
    assert len(frames) == len(truth)
    return frames, truth


def read_real(name, compiled=None):
    """Each fixture frame's readings (right, left), the eyes calibrated on its first frame."""
    frames, truth = load_real(name)
    m0 = np.array(truth[0]["markers"])
    cal = E.calibrate_eyes(frames[0], m0, np.full(14, 4.0))
    tracker = E.EyeTracker(cal, compiled=compiled)
    out = []
    for img, t in zip(frames, truth):
        H = rectification.homography(np.array(t["markers"]), m0)
        out.append(tracker.measure(img, np.linalg.inv(H)))
    return out, truth


# ------------------------------------------------------------------------------ real faces


@pytest.mark.parametrize("name", REAL)
def test_real_iris_moves_as_the_truths_does(name):
    """From calibration on, each iris moves across as the truth's does: the change of x since
    the calibration frame within a quarter of a half width, on every frame both see it."""
    out, truth = read_real(name)
    n = 0
    for k, side in enumerate(E.SIDES):
        r0, t0 = out[0][k], truth[0]["iris"][side]
        assert r0 is not None and r0.openness > 0.9 and r0.iris is not None
        for i in range(1, len(out)):
            r, t = out[i][k], truth[i]["iris"][side]
            if r is None or r.iris is None or t is None:
                continue
            n += 1
            assert abs((r.iris[0] - r0.iris[0]) - (t[0] - t0[0])) < 0.25, (side, i, r.iris, t)
    assert n >= 2


def test_real_shut_eyes_read_shut_and_open_ones_open():
    shut = {
        "eyes_looks_blue": [3],
        "eyes_faces_green": [1],
        "eyes_glasses_green": [3],
        "eyes_glances_green": [1],
    }
    opened = {
        "eyes_looks_blue": [1, 2],
        "eyes_faces_green": [3],
        "eyes_glasses_green": [2],
        "eyes_glances_green": [2, 3],
    }
    for name in REAL:
        out, truth = read_real(name)
        for i in shut[name]:
            assert all(truth[i]["openness"][s] < 0.35 for s in E.SIDES)
            assert all(r is not None and r.openness < 0.35 and r.iris is None for r in out[i]), (
                name,
                i,
                out[i],
            )
        for i in opened[name]:
            assert all(truth[i]["openness"][s] > 0.75 for s in E.SIDES)
            assert all(r is not None and r.openness > 0.6 for r in out[i]), (name, i, out[i])


def test_real_one_eye_shut_is_that_eye():
    """faces_green frame 2: the performer's right eye (image left) shut, the left half open:
    the right reads shut and the more closed of the two."""
    out, truth = read_real("eyes_faces_green")
    right, left = out[2]
    assert truth[2]["openness"]["right"] < 0.35 < truth[2]["openness"]["left"]
    assert right.openness < 0.35 and right.openness < left.openness


@pytest.mark.parametrize("name, frame, sign", [("eyes_looks_blue", 1, 1), ("eyes_looks_blue", 2, -1),
                                               ("eyes_glances_green", 2, 1), ("eyes_glances_green", 3, -1)])  # fmt: skip
def test_real_glances_aside_read_aside(name, frame, sign):
    """Both irises read on the side the truth's are (x beyond 0.2 that way), with gaze yaw
    of the same sign; a glance is not a blink."""
    out, truth = read_real(name)
    for k, side in enumerate(E.SIDES):
        t = truth[frame]["iris"][side]
        r = out[frame][k]
        assert sign * t[0] > 0.25
        assert r.openness > 0.6 and sign * r.iris[0] > 0.2 and sign * r.gaze[0] > 10, (side, r)


@pytest.mark.parametrize("name", REAL)
def test_real_compiled_and_array_versions_agree(name):
    """The same readings to within what the sampling's rounding moves (the kernel samples
    in floating point where OpenCV rounds each channel and the grey to 8 bits)."""
    if not kernels.AVAILABLE:
        pytest.skip("numba is not installed")
    a, _ = read_real(name, compiled=True)
    b, _ = read_real(name, compiled=False)
    for fa, fb in zip(a, b):
        for ra, rb in zip(fa, fb):
            assert (ra is None) == (rb is None)
            assert abs(ra.openness - rb.openness) < 0.05
            assert (ra.iris is None) == (rb.iris is None)
            if ra.iris is not None:
                assert np.allclose(ra.iris, rb.iris, atol=0.03)


# ------------------------------------------------------------------------------ synthetic


@pytest.fixture(scope="module")
def blinks():
    """600 frames (20 s) of the blinks scenario through the pipeline: (performer, JSONL rows,
    truth, packets)."""
    perf = SyntheticPerformer("blinks", n_frames=600)
    pipe = Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high), session_id=b"eyestest")
    rows, packets = [], []
    for f in perf:
        r = pipe.process(f.image, f.t_us)
        rows.append(record(r))
        packets.append(r.packet)
    return perf, rows, perf.eyes_truth(), packets


def test_synthetic_blinks_and_winks_are_found_on_their_eyes(blinks):
    perf, rows, truth, _ = blinks
    s = eye_score.score(rows, truth)
    b, w = s["blink"], s["wink"]
    assert b["truth_events"] >= 5 and w["truth_one_eye_events"] >= 1  # the script has both
    assert b["recall"] >= 0.95 and b["precision"] >= 0.95, b
    assert w["wrong_eye"] == 0 and w["correct_eye"] == w["truth_one_eye_events"], w
    assert s["false_winks"] == 0
    assert s["measured_frac"] > 0.99
    assert s["openness_mae"]["both"] < 0.2


def test_synthetic_blink_shows_on_the_frame_it_happens(blinks):
    """No lookahead and no lag: each blink reads shut on the first frame the truth is shut."""
    _, rows, truth, _ = blinks
    op = {s: np.array([f["openness"][s] for f in truth["frames"]]) for s in E.SIDES}
    got = {
        s: np.array([r["eyes"][s]["openness"] if r["eyes"] and r["eyes"][s] else 1.0 for r in rows])
        for s in E.SIDES
    }
    for a, b, eyes in eye_score.events(op):
        for s in eyes:
            first = a + int(np.argmax(op[s][a : b + 1] < eye_score.CLOSED))
            assert got[s][first] < eye_score.CLOSED, (s, first, got[s][first - 2 : first + 2])


def test_synthetic_looking_down_and_smiling_are_not_blinks(blinks):
    """Frames where the eyes look down (the upper lid follows) or a smile pushes the lower
    lid up, and no blink is under way, never read shut."""
    perf, rows, truth, _ = blinks
    n = 0
    for i, f in enumerate(truth["frames"]):
        blinking = any(max(perf.eye_script.closure((i + d) / perf.fps)) > 0 for d in (-2, -1, 0, 1, 2))
        lowered = min(f["openness"].values())
        if not blinking and lowered < 0.95:  # down or squinting
            n += 1
            e = rows[i]["eyes"]
            assert e and all(e[s]["openness"] > eye_score.CLOSED for s in E.SIDES), (i, f["openness"], e)
    assert n > 40  # the script does both


def test_synthetic_gaze_follows_the_eyes(blinks):
    perf, rows, truth, _ = blinks
    s = eye_score.score(rows, truth)
    g = s["gaze"]
    assert g["x_corr"] > 0.9 and g["err_mean"]["both"] < 0.5 * g["zero_err_mean"], g
    yaw_err = []
    for r, f in zip(rows, truth["frames"]):
        for side in E.SIDES:
            e = r["eyes"][side] if r["eyes"] else None
            if e and e["gaze"] and f["iris"][side] is not None:
                yaw_err.append(e["gaze"][0] - f["gaze_deg"][side][0])
    assert np.sqrt(np.mean(np.square(yaw_err))) < 8.0


def test_synthetic_eyes_travel_in_the_frame_packet(blinks):
    _, rows, _, packets = blinks
    sized = [p for p in packets if p is not None and p.eyes is not None]
    assert len(sized) > 0.99 * len(packets)
    p = sized[100]._replace(tag=b"12345678")
    data = encode_frame(p)
    assert len(data) == 32 + 12 + EYES_SIZE + 8 == 58  # the pose, the eyes and a tag
    back = decode_frame(data, p.version)
    for a, b in zip(back.eyes, p.eyes):  # 1/200 openness, 0.5 degree gaze
        assert abs(a.openness - b.openness) <= 0.0025 and np.allclose(a.gaze, b.gaze, atol=0.25)
    rec = rows[100]["eyes"]
    assert rec["right"]["openness"] == round(p.eyes.right.openness, 3)


@pytest.fixture(scope="module")
def glasses_blinks():
    """The synthetic glasses scenario's blink score: rims and a reflection on each lens."""
    perf = SyntheticPerformer("glasses", n_frames=330)
    pipe = Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high), session_id=b"eyestest")
    rows = [record(pipe.process(f.image, f.t_us)) for f in perf]
    return eye_score.score(rows, perf.eyes_truth())


def test_synthetic_glasses_do_not_hide_blinks(glasses_blinks):
    b = glasses_blinks["blink"]
    assert b["truth_events"] >= 3
    assert b["recall"] >= 0.95, b


def test_synthetic_glasses_keep_a_wink_beside_a_reflection(glasses_blinks):
    """The open eye of the wink has a lens's reflection over its iris (a ring as weak as a
    shut eye's): the glare explains it, and the wink stays one eye's; no blink of both
    eyes reads as one eye's."""
    w = glasses_blinks["wink"]
    assert w["truth_one_eye_events"] >= 1
    assert w["correct_eye"] == w["truth_one_eye_events"] and w["wrong_eye"] == 0, w
    assert glasses_blinks["false_winks"] == 0


@pytest.mark.xfail(
    strict=True,
    reason="known limit (docs/tracker.md, the eyes' known limits): a narrowed eye looking down "
    "behind a lens can read under the closed line when the calibration's strongest row holds "
    "the lash line",
)
def test_synthetic_glasses_make_no_blink_of_a_narrowed_look_down(glasses_blinks):
    assert glasses_blinks["blink"]["precision"] >= 0.95, glasses_blinks["blink"]


def _reading(openness):
    iris = (0.0, -0.08) if openness >= E.IRIS_OPENNESS else None
    return E.EyeReading(openness, iris, E.gaze_angles(iris) if iris else None, 0.9)


@pytest.mark.parametrize("shut", [0, 1])
def test_one_eye_shut_and_the_other_without_a_clear_iris_is_a_blink_of_both(shut):
    """The half-open reading of an eye whose iris ring is no stronger than a shut eye's (a
    lens, lashes) follows the shut eye: a receiver sees a blink, not a wink."""
    eyes = [_reading(0.1), _reading(0.6)]
    if shut:
        eyes.reverse()
    weak = [shut == 1, shut == 0]  # the half-open eye's ring is weak
    out = E.binocular(*eyes, *weak)
    assert out[shut] == eyes[shut]
    other = out[1 - shut]
    assert other.openness == eyes[shut].openness and other.iris is None and other.gaze is None
    assert other.quality <= eyes[1 - shut].quality


def test_a_wink_with_the_other_iris_clearly_seen_stays_a_wink():
    shut, opened = _reading(0.1), _reading(0.6)
    assert E.binocular(shut, opened, False, False) == (shut, opened)
    # both shut, both open, or one eye not measured: nothing to couple
    assert E.binocular(_reading(0.1), _reading(0.2), True, True) == (_reading(0.1), _reading(0.2))
    assert E.binocular(_reading(0.8), _reading(0.6), True, True) == (_reading(0.8), _reading(0.6))
    assert E.binocular(None, opened, False, True) == (None, opened)
    assert E.binocular(shut, None, True, True) == (shut, None)


def test_synthetic_truth_is_what_is_drawn():
    """The truth's shut frames are drawn shut (no sclera in the opening) and its open frames
    open; the iris truth moves with the gaze (x with yaw, y with pitch)."""
    perf = SyntheticPerformer("blinks", n_frames=400)
    truth = [perf.eye_truth(i) for i in range(400)]
    shut = next(i for i, t in enumerate(truth) if t[0].openness == 0.0)
    img = perf.frame(shut).image
    fr = perf.frame(0)
    assert (img != fr.image).any()
    yaw = np.array([t[0].gaze[0] for t in truth if t[0].iris is not None])
    ix = np.array([t[0].iris[0] for t in truth if t[0].iris is not None])
    pitch = np.array([t[0].gaze[1] for t in truth if t[0].iris is not None])
    iy = np.array([t[0].iris[1] for t in truth if t[0].iris is not None])
    assert np.corrcoef(yaw, ix)[0, 1] > 0.99 and np.corrcoef(pitch, iy)[0, 1] > 0.95
    # sin(yaw) / 1.35 half widths, as an adult eye's, to within the view's perspective
    assert np.allclose(ix, np.sin(np.radians(yaw)) / 1.35 + ix[0], atol=0.06)


# ------------------------------------------------------------------------------ no eyes


def test_no_eyes_when_off_or_not_found():
    """Off in the config, or not found at calibration: the frames carry no eyes block, the
    JSONL says null, the pipeline says why, and the beads are tracked as before."""
    perf = SyntheticPerformer("calm", n_frames=3)
    for cfg in (TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high, eyes=False),):
        pipe = Pipeline(cfg, session_id=b"eyestest")
        for f in perf:
            r = pipe.process(f.image, f.t_us)
            assert r.status in ("calibrated", "tracked") and r.eyes is None
            assert r.packet.eyes is None and record(r)["eyes"] is None
        assert pipe.eyes_reason == "off in the config"
    # a face whose eyes are painted over with skin: beads found, eyes not
    flat = replace(SCENARIOS["calm"], eyes=False)
    perf = SyntheticPerformer(flat, n_frames=2)
    img = perf.frame(0).image.copy()
    m = perf.neutral
    for b, c in (((2, 3, 4), 8), ((5, 6, 7), 9)):
        x0, x1 = int(m[list(b), 0].min()), int(m[list(b), 0].max())
        y0, y1 = int(m[list(b), 1].max()) + 6, int(m[c, 1]) - 8
        img[y0:y1, x0:x1] = np.median(img[y1 : y1 + 4, x0:x1].reshape(-1, 3), axis=0)
    pipe = Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high), session_id=b"eyestest")
    r = pipe.process(img, 0)
    assert r.status == "calibrated" and r.eyes is None and r.packet.eyes is None
    assert pipe.eyes_reason and pipe.eyes is None


def test_an_eye_outside_the_image_or_turned_away_is_not_measured():
    perf = SyntheticPerformer("calm", n_frames=1)
    f = perf.frame(0)
    cal = E.calibrate_eyes(f.image, f.markers, f.radii)
    tracker = E.EyeTracker(cal)
    w = f.image.shape[1]
    # the head moved so far right that the left eye (image right) leaves the image
    shift = np.array([[1, 0, w * 0.42], [0, 1, 0], [0, 0, 1.0]])
    right, left = tracker.measure(f.image, shift)
    assert right is not None and left is None
    # squeezed across to a third: an eye seen edge on
    squeeze = np.array([[0.3, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    assert tracker.measure(f.image, squeeze) == (None, None)


def test_wide_eyes_outer_corners_are_not_taken_for_the_irises():
    """A surprised face at calibration (tests/data/surprise.avi, real, wide-open eyes): the
    dark outer corners look alike mirrored and sit where a face's eyes might; inside frames
    built round them the real irises are elsewhere, so the frames are built round those,
    and the eyes that look at the camera read open and looking nearly ahead (not +-60
    degrees apart)."""
    from tracker_server.config import load_config

    frames = read_video(DATA / "surprise.avi")
    pipe = Pipeline(load_config(DATA / "surprise.toml"), session_id=b"eyestest")
    results = [pipe.process(frames[0], i * 33_333) for i in range(4)]
    assert results[0].status == "calibrated" and results[-1].status == "tracked"
    eyes = results[-1].packet.eyes
    assert eyes is not None and eyes.right is not None and eyes.left is not None
    for e in eyes:
        assert e.openness > 0.9 and e.gaze is not None
        assert abs(e.gaze[0]) < 20 and abs(e.gaze[1]) < 15, e
    # the eyes' frames sit on the eyes: about 0.3 of the brow beads' span wide each
    m = results[0].markers
    span = abs(m[7, 0] - m[2, 0])
    for model in (pipe.eyes.cal.right, pipe.eyes.cal.left):
        assert 0.1 < model.frame.half_width / span < 0.2


def test_calibration_refuses_what_is_not_a_face_with_a_reason():
    grey = np.full((240, 320, 3), 128, np.uint8)
    m = SyntheticPerformer("calm", size=(320, 240), n_frames=1).neutral
    with pytest.raises(E.EyesUnavailable) as e:
        E.calibrate_eyes(grey, m, np.full(14, 3.0))
    assert str(e.value) and "\n" not in str(e.value)
    tiny = m * 0.05
    with pytest.raises(E.EyesUnavailable, match="too small"):
        E.calibrate_eyes(grey, tiny, np.full(14, 1.0))


def test_camera_frames_decoded_in_part_give_the_same_eyes():
    """Motion JPEG frames decode only around the search regions and the eyes: the eyes read
    as from the whole decoded frames."""
    from tracker_server.capture.frames import JpegFrame

    perf = SyntheticPerformer("blinks", n_frames=140)
    cfg = TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high)
    a = Pipeline(cfg, session_id=b"eyestest")
    b = Pipeline(cfg, session_id=b"eyestest")
    diffs, n = [], 0
    for i in range(0, 140, 2):
        f = perf.frame(i)
        ok, buf = cv2.imencode(
            ".jpg", f.image, [cv2.IMWRITE_JPEG_QUALITY, 90, cv2.IMWRITE_JPEG_RST_INTERVAL, 40]
        )
        frame = JpegFrame(buf.tobytes())
        ra = a.process(frame, f.t_us)
        rb = b.process(cv2.imdecode(buf, cv2.IMREAD_COLOR), f.t_us)
        assert (ra.eyes is None) == (rb.eyes is None)
        if ra.eyes is not None:
            n += 1
            for x, y in zip(ra.eyes, rb.eyes):
                assert (x is None) == (y is None)
                if x is not None:
                    diffs.append(abs(x.openness - y.openness))
    assert n > 60 and max(diffs) < 1e-6
    assert a.regions.partial > 0.5 * n  # decoded in part, the eyes' areas included


def test_packet_without_eyes_is_as_before():
    p = FramePacket.from_params(1, 2, 0, np.zeros((14, 2)))
    assert p.eyes is None and len(encode_frame(p)) == 32


def test_recordings_and_fap_files_of_a_session_carry_its_eyes(blinks, tmp_path):
    """The tracker's frames recorded as a stream file decode with the same eyes, and the
    recording converted to FAP keeps each blink: the top eyelids near shut on its frames."""
    import io

    import protocol
    from protocol import fap
    from protocol.stream import StreamWriter

    perf, rows, truth, packets = blinks
    pipe = Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high), session_id=b"eyestest")
    buf = io.BytesIO()
    w = StreamWriter(buf, flush_each=False)
    for i in range(150):
        f = perf.frame(i)
        r = pipe.process(f.image, f.t_us)
        if r.new_calibration is not None:
            w.write(protocol.encode(r.new_calibration), f.t_us)
        w.write(protocol.encode(r.packet), f.t_us)
    buf.seek(0)
    got = [protocol.decode(x) for x in protocol.iter_stream(buf)]
    frames = [p for p in got if isinstance(p, protocol.FramePacket)]
    assert [p.eyes for p in frames] == [p.eyes for p in packets[:150]]
    buf.seek(0)
    out = io.StringIO()
    fap.stream_to_fap(buf, out, name="blinks", fps=30.0)
    vals = fap.parse_fap(out.getvalue()).frames
    shut = [i for i in range(150) if truth["frames"][i]["openness"]["right"] == 0.0]
    assert shut and all(vals[i].values[20] > 0.8 * 1024 for i in shut)  # FAP 20: the right top lid
    assert vals[10].values[20] < 0.1 * 1024
