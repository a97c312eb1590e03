"""How far the head pose can be trusted, the refinement off the tracking thread, the rigid
texture for the pose, and the synthetic performer's non-rigid reference beads."""

import json
import threading
import time
from pathlib import Path

import cv2
import numpy as np
from test_tracker_realface import load as load_fixture

from protocol.frame import HeadPose
from protocol.layout import REFERENCE
from tracker_server.config import TrackerConfig
from tracker_server.pipeline import Pipeline
from tracker_server.synthetic import face as sf
from tracker_server.synthetic.performer import SyntheticPerformer
from tracker_server.vision import head_pose
from tracker_server.vision.head_model import Camera, fit_average
from tracker_server.vision.head_pose import ModelPose, PoseQuality
from tracker_server.vision.model_refinement import BackgroundRefinement, Refiner
from tracker_server.vision.rigid_texture import RigidTexture

DATA = Path(__file__).parent / "data"
REF = list(REFERENCE)


def test_pose_quality_falls_while_a_reference_bead_is_predicted_and_is_unsure_at_the_limit():
    q = PoseQuality(30.0, max_predicted_s=0.5)
    q.reset(200.0)
    still = HeadPose()
    good, unsure = q(still, np.ones(4, bool), 0.3)
    assert good > 0.95 and not unsure
    # a fit the rigid head cannot explain is worth less than a tight one
    loose, _ = q(still, np.ones(4, bool), 6.0)
    assert loose < 0.5 * good
    seen = []
    for _ in range(15):
        seen.append(q(still, np.array([True, True, False, True]), np.nan))
    values = [s[0] for s in seen]
    assert values[0] <= 0.5 and all(a >= b for a, b in zip(values, values[1:]))
    assert not seen[0][1] and seen[-1] == (0.0, True)  # half a second predicted: unsure
    # the bead is back: trusted again at once
    assert q(still, np.ones(4, bool), 0.3)[0] > 0.95
    # a pose no tracking follows is unsure however well it fits
    assert q(HeadPose(yaw=70.0), np.ones(4, bool), 0.1) == (0.0, True)


def _hide(img, centre, radius, colour):
    out = img.copy()
    cv2.circle(out, (int(round(centre[0])), int(round(centre[1]))), int(radius + 3), colour, -1)
    return out


def _track_hiding_m9(scenario: str, n: int, start: int) -> list:
    """Track ``n`` frames of ``scenario`` with m9 (right cheekbone) covered from frame
    ``start`` on by skin-coloured paint from beside it: the pipeline's results."""
    perf = SyntheticPerformer(scenario, n_frames=n)
    spec = perf.spec
    pipe = Pipeline(TrackerConfig(hsv_low=spec.hsv_low, hsv_high=spec.hsv_high), fps=perf.fps)
    out = []
    for i in range(n):
        f = perf.frame(i)
        img = f.image
        if i >= start:
            x, y = f.markers[9]
            img = _hide(img, f.markers[9], f.radii[9], img[int(y), int(x + 3 * f.radii[9])].tolist())
        out.append(pipe.process(img, f.t_us))
    return out


def test_pipeline_says_the_pose_is_unsure_when_a_reference_bead_stays_hidden():
    out = _track_hiding_m9("calm", 90, 40)
    before = [r for r in out[10:40] if r.status == "tracked"]
    assert before and all(r.pose_quality > 0.8 and not r.pose_unsure for r in before)
    hidden = [r for r in out[41:90] if r.status == "tracked"]
    assert hidden and all(r.predicted[9] for r in hidden)
    q = [r.pose_quality for r in hidden]
    assert max(q) <= 0.5 and q[-1] == 0.0 and hidden[-1].pose_unsure
    # and so says the wire: the flag with the pose, set exactly on the unsure frames
    assert all(r.packet.pose_unsure == r.pose_unsure for r in out if r.packet is not None)
    assert hidden[-1].packet.head_pose is not None
    # unsure only after the limit (half a second at 30 fps), not at the first predicted frame
    assert not hidden[0].pose_unsure and sum(r.pose_unsure for r in hidden) >= len(hidden) - 16


def test_background_refinement_takes_up_each_stage_lag_frames_later_as_solved_inline():
    turns = SyntheticPerformer("turns", n_frames=240)
    c = turns.model.camera
    cam = Camera(c.f, c.f, c.cx, c.cy)
    avg = fit_average(turns.neutral, cam)
    rng = np.random.default_rng(3)
    frames = [turns.truth(i)[0] + rng.normal(0, 0.1, (14, 2)) for i in range(240)]
    pose_a, inline = ModelPose(avg), Refiner(avg, 30.0)
    due = []
    for k, obs in enumerate(frames):
        pose_a.estimate(obs[REF])
        n = inline.offer(obs, np.zeros(14, bool), pose_a.R, pose_a.tvec, pose_a.C)
        if n is not None:
            due.append((k, inline.solve(n)))
    assert len(due) >= 3
    # the same frames and poses (the poses only see the models when they are taken up, so
    # feed the inline run's poses to both: the key frames are then the same)
    pose_b, bg = ModelPose(avg), BackgroundRefinement(Refiner(avg, 30.0), 30.0, lag_s=0.1)
    taken = []
    for k, obs in enumerate(frames):
        pose_b.estimate(obs[REF])
        model = bg.step(obs, np.zeros(14, bool), pose_b.R, pose_b.tvec, pose_b.C)
        if model is not None:
            taken.append((k, model))
    assert [k for k, _ in taken] == [k + bg.lag for k, _ in due if k + bg.lag < len(frames)]
    for (_, a), (_, b) in zip(due, taken):
        assert np.allclose(a.depth, b.depth)


def _green_smile():
    truth = json.loads((DATA / "green_smile.truth.json").read_text())
    cap = cv2.VideoCapture(str(DATA / "green_smile.avi"))
    ok, img = cap.read()
    cap.release()
    assert ok
    return img, np.array(truth["frames"][0]["markers"], float)


def test_nose_anchors_sit_on_a_real_nose_and_follow_a_sub_pixel_shift_of_the_view():
    img, neutral = _green_smile()
    h, w = img.shape[:2]
    model = fit_average(neutral, Camera.default((w, h)))
    tex = RigidTexture(img, neutral, model)
    assert tex.usable and len(tex.image_points) == 5
    fw = abs(neutral[2, 0] - neutral[7, 0])
    # on the nose: between the inner brows' line and the top lip, near the midline
    mid = neutral[[4, 5, 12], 0].mean()
    assert np.all(np.abs(tex.image_points[:, 0] - mid) <= 0.1 * fw)
    assert np.all(tex.image_points[:, 1] > neutral[[3, 6], 1].mean())
    assert np.all(tex.image_points[:, 1] < neutral[12, 1])
    # they stand in front of the reference beads (the nose), the tip most
    assert np.all(tex.points[:, 2] < model.points[REF, 2].mean() - 10)
    assert tex.points[2, 2] < tex.points[0, 2]
    # a view moved by (2.4, -1.6) px, found from a start half way
    shift = np.array([2.4, -1.6])
    M = np.float32([[1, 0, shift[0]], [0, 1, shift[1]]])
    moved = cv2.warpAffine(img, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    pts, found = tex.track(moved, tex.image_points + 0.5 * shift)
    assert found.all()
    err = pts - (tex.image_points + shift)
    assert np.abs(err).max() < 0.25
    # a view where the nose is not (another face's picture): not found, not guessed
    blank = np.full_like(img, 128)
    _, found = tex.track(blank, tex.image_points)
    assert not found.any()


def test_the_bridge_anchor_beside_the_eyes_counts_less_while_the_eyes_move():
    # the bridge's patch holds the inner eye corners: lids that close or follow a glance
    # drag it (here 3 px down, the other anchors and the beads still); a pose that counts
    # it fully reads a nod, one told the eyes have moved hardly does
    img, neutral = _green_smile()
    h, w = img.shape[:2]
    model = fit_average(neutral, Camera.default((w, h)))
    tex = RigidTexture(img, neutral, model)
    assert tex.near_eyes.tolist() == [True, False, False, False, False]
    assert np.all(tex.image_points[tex.near_eyes, 1] < tex.image_points[~tex.near_eyes, 1].min())
    seen = tex.image_points.copy()
    seen[tex.near_eyes, 1] += 3.0
    brows = (neutral[2:8], np.ones(6, bool))
    pitches = {}
    for moved in (0.0, 0.05, 0.4):
        pose = ModelPose(model)
        pose.eyes_moved = moved
        R, _, _ = pose.estimate(neutral[REF], texture=(tex.points, seen, np.ones(5, bool), tex.near_eyes),
                                brows=brows, iterations=20)  # fmt: skip
        pitches[moved] = abs(head_pose.angles(R)[1])
    assert pitches[0.0] > 0.05  # the dragged bridge tilts the head
    assert pitches[0.05] < pitches[0.0]  # (a glance of a twentieth: 0.8 of its weight)
    assert pitches[0.4] < 0.1 * pitches[0.0]
    # without the flags every anchor counts fully, eyes moved or not
    pose = ModelPose(model)
    pose.eyes_moved = 0.4
    R, _, _ = pose.estimate(
        neutral[REF], texture=(tex.points, seen, np.ones(5, bool)), brows=brows, iterations=20
    )
    assert abs(abs(head_pose.angles(R)[1]) - pitches[0.0]) < 1e-6


def test_how_far_the_eyes_moved_is_the_largest_glance_or_closing_since_calibration():
    from tracker_server.pipeline import _eyes_moved
    from tracker_server.vision.eyes import EyeReading

    cal = (EyeReading(0.9, (0.1, -0.1), (5.0, -5.0), 1.0), EyeReading(0.8, (-0.1, -0.1), (-5.0, -5.0), 1.0))
    assert _eyes_moved(cal, cal) == 0.0
    glance = (
        EyeReading(0.9, (0.4, -0.1), (30.0, -5.0), 1.0),
        EyeReading(0.8, (0.2, -0.1), (20.0, -5.0), 1.0),
    )
    assert abs(_eyes_moved(glance, cal) - 0.3) < 1e-9
    shut = (EyeReading(0.1, None, None, 1.0), cal[1])  # an eye shut: no iris, its opening lost
    assert abs(_eyes_moved(shut, cal) - 0.8) < 1e-9
    wider = (EyeReading(1.0, (0.1, -0.1), (5.0, -5.0), 1.0), cal[1])  # opening wider is no closing
    assert _eyes_moved(wider, cal) == 0.0
    # nothing known is no move: the eyes not measured now, or not at calibration, or one eye lost
    assert _eyes_moved(None, cal) == 0.0 and _eyes_moved(glance, None) == 0.0
    assert abs(_eyes_moved((None, glance[1]), cal) - 0.3) < 1e-9


def test_the_synthetic_smiles_raise_the_cheekbones_and_brows_raise_the_forehead():
    perf = SyntheticPerformer("smiles", n_frames=300)
    still = SyntheticPerformer("calm", n_frames=300)
    rise = []
    for i in range(0, 300, 5):
        markers, _, _, pose = perf.truth(i)
        ch = perf.script.channels(perf._script_time(i / perf.fps))
        rise.append((ch["smile"], ch["brow_l"], markers[[8, 9], 1].mean(), markers[0, 1], pose.pitch))
    a = np.array(rise)
    px_per_mm = perf.model.camera.f / perf.model.distance
    neutral = a[(a[:, 0] < 0.02) & (a[:, 1] < 0.02)]
    k = int(np.argmax(a[:, 0]))
    assert len(neutral) and a[k, 0] > 0.5
    # up by about 4.5 mm at full strength (image up is -y), the head within a degree of still
    lift = (neutral[:, 2].mean() - a[k, 2]) / a[k, 0]
    assert 0.6 * 4.5 * px_per_mm < lift < 1.4 * 4.5 * px_per_mm
    assert np.abs(a[:, 4]).max() <= 1.0
    j = int(np.argmax(a[:, 1]))
    assert a[j, 1] > 0.5
    assert (neutral[:, 3].mean() - a[j, 3]) / a[j, 1] > 0.5 * 4.0 * px_per_mm
    # the other scenarios keep their reference beads rigid
    assert still.spec.cheek_raise_mm == 0 and still.spec.forehead_raise_mm == 0
    assert sf.BEAD_SKIN_XY[8, 1] == 10.0


def _relative(pose, cal):
    """A synthetic frame's true pose relative to the calibration frame's (yaw, pitch, roll)."""
    R = (
        head_pose.rotation(pose.yaw, pose.pitch, pose.roll)
        @ head_pose.rotation(cal.yaw, cal.pitch, cal.roll).T
    )
    return head_pose.angles(R)


def test_a_smile_that_raises_the_cheekbones_does_not_move_the_pose():
    # a still head (+/-1 degree) smiling broadly: the cheekbone beads rise 4.5 mm with the
    # smile, the forehead beads 4 mm with raised brows (what the beads alone read as a nod)
    # (neutral, raised brows from frame 130, a broad smile from frame 240)
    perf = SyntheticPerformer("smiles", n_frames=300)
    spec = perf.spec
    pipe = Pipeline(TrackerConfig(hsv_low=spec.hsv_low, hsv_high=spec.hsv_high), fps=perf.fps)
    cal = None
    errs, smiling = [], []
    for i in range(300):
        f = perf.frame(i)
        r = pipe.process(f.image, f.t_us)
        if r.status == "calibrated":
            cal = f.head_pose
        if r.status != "tracked" or cal is None:
            continue
        gt = _relative(f.head_pose, cal)
        hp = r.head_pose
        errs.append([hp.yaw - gt[0], hp.pitch - gt[1], hp.roll - gt[2]])
        smiling.append(float(np.abs(f.params[[10, 11]]).max()))  # the mouth corners' params
    errs, smiling = np.array(errs), np.array(smiling)
    smile = smiling > 0.5 * smiling.max()
    assert len(errs) > 280 and smile.sum() > 30  # the smile was tracked throughout
    # through the smile the pitch stays within 2 degrees of the truth
    assert np.abs(errs[smile, 1]).max() < 2.0
    # and the whole clip (raised brows too) follows the head to a degree
    assert np.sqrt(np.mean(errs**2, axis=0)).max() < 1.0


def _glasses_turn():
    frames, _, cfg = load_fixture("glasses_turn")
    ref = json.loads((DATA / "glasses_turn.rigidpose.json").read_text())["frames"]
    assert len(frames) == len(ref)
    return frames, ref, cfg


def test_a_real_head_turn_is_followed_by_the_yaw():
    # a real man in glasses turning his head through about 26 degrees and back (every second
    # frame: twice the motion per frame of the video), against the rigid face-mesh reference
    frames, ref, cfg = _glasses_turn()
    pipe = Pipeline(cfg, fps=15.0)
    yaw, want = [], []
    for i, img in enumerate(frames):
        r = pipe.process(img, i * 66_667)
        if r.status == "calibrated":
            first = i
        if r.status == "tracked" and not r.pose_unsure:
            yaw.append(r.head_pose.yaw)
            want.append(ref[i][0] - ref[first][0])
    yaw, want = np.array(yaw), np.array(want)
    assert len(yaw) >= len(frames) - 2 and np.ptp(want) > 20
    # matched by sign, as the real-clip scorer does (the reference's axes are its own)
    corr = float(np.corrcoef(yaw, want)[0, 1])
    assert abs(corr) >= 0.9, corr
    # the tracker's yaw per degree of the reference: the reference's scale is right only to
    # about a third, and these 21 frames end before the refinement has learnt the head's
    # depths (the average head reads this turn about 0.56 as large; docs/tracker.md)
    scale = float(np.sign(corr) * yaw @ want / (want @ want))
    assert 0.5 <= scale <= 1.5, scale


def test_an_unsure_pose_is_sent_held_and_flagged():
    out = _track_hiding_m9("turns", 100, 50)  # m9 hidden from frame 50 on while the head turns
    perf = SyntheticPerformer("turns", n_frames=100)
    unsure = [k for k, r in enumerate(out) if r.pose_unsure]
    assert unsure and unsure[0] > 50 and all(out[k].pose_quality == 0.0 for k in unsure)
    last_sure = out[unsure[0] - 1]
    assert not last_sure.pose_unsure
    for k in unsure:
        # the last sure pose, held (not the drifting angle), and flagged on the wire
        assert out[k].head_pose == last_sure.head_pose
        assert out[k].packet.pose_unsure and out[k].packet.head_pose is not None
    # while the head went on turning: holding it is not what the truth did
    turned = [_relative(perf.frame(k).head_pose, perf.frame(0).head_pose)[0] for k in (unsure[0], unsure[-1])]
    assert abs(turned[1] - turned[0]) > 2.0


def test_the_brows_and_the_forehead_count_less_while_the_brows_are_raised():
    perf = SyntheticPerformer("calm", n_frames=2)
    model = fit_average(perf.neutral, Camera.default(perf.size))
    markers, _, _, _ = perf.truth(0)
    und = model.camera.undistort(markers)
    raised = np.zeros((14, 2))
    raised[2:8, 1] = -8.0  # the brows 8 px up
    smile = np.zeros((14, 2))
    smile[[10, 11]] = [[-6.0, -4.0], [6.0, -4.0]]
    pose = ModelPose(model)
    base_r, base_b = pose.weights()
    pose.expression_px = raised
    up_r, up_b = pose.weights()
    assert (up_b[:, 0] < 0.7 * base_b[:, 0]).all() and (up_b[:, 1] == 0).all()  # brows: sideways only
    assert (up_r[:2, 1] < 0.5 * base_r[:2, 1]).all()  # the forehead beads' height
    assert (up_r[2:] == base_r[2:]).all() and (up_r[:, 0] == base_r[:, 0]).all()
    pose.expression_px = smile
    sm_r, _ = pose.weights()
    assert (sm_r[2:, 1] < 0.7 * base_r[2:, 1]).all() and (sm_r[:2] == base_r[:2]).all()  # the cheekbones'
    # and so the pose: the forehead beads lifted 3 px (frontalis) nod the head less when the
    # last frame's expression says the brows are up, compiled and not alike
    lifted = und.copy()
    lifted[[0, 1], 1] -= 3.0
    for compiled in (True, False):
        pitch = []
        for expr in (None, raised):
            p = ModelPose(model)
            p.compiled = compiled and p.compiled
            p.expression_px = expr
            R, _, _ = p.estimate(lifted[REF], iterations=5, brows=(und[2:8], np.ones(6, bool)))
            pitch.append(abs(head_pose.angles(R)[1]))
        assert pitch[1] < 0.6 * pitch[0], pitch


def test_a_live_pipeline_whose_refinement_is_slow_gives_the_params_of_an_offline_one():
    # Live frames come one frame period apart and each stage of the refinement takes longer
    # than a period (here: it cannot finish before the frame after its key frames is
    # tracked) but less than the lag: the models must still be taken up at the frames
    # offline takes them up, so the same video gives the same expression values and pose
    # served live and tracked.
    turns = SyntheticPerformer("turns", n_frames=130)
    spec = turns.spec
    frames = [turns.frame(i) for i in range(130)]
    config = TrackerConfig(hsv_low=spec.hsv_low, hsv_high=spec.hsv_high)
    offline = Pipeline(config, fps=turns.fps)
    tracked = [offline.process(f.image, f.t_us) for f in frames]
    live = Pipeline(config, fps=turns.fps, realtime=True)
    served, stages = [], []
    for f in frames:
        bg = live.refiner
        if bg is not None and not hasattr(bg.refiner.solve, "slow"):
            solve, offer, handed = bg.refiner.solve, bg.refiner.offer, {}

            def offered(*a, offer=offer, bg=bg, handed=handed, **kw):
                n = offer(*a, **kw)
                if n is not None:
                    handed[n] = bg.frame  # the frame that hands the stage's key frames over
                return n

            def slow(n, solve=solve, bg=bg, handed=handed):
                deadline = time.monotonic() + 10
                while bg.frame <= handed[n] and time.monotonic() < deadline:
                    time.sleep(0.001)  # still solving when the next frame is tracked
                model = solve(n)
                stages.append(n)
                return model

            slow.slow = True  # type: ignore[attr-defined]
            bg.refiner.solve, bg.refiner.offer = slow, offered
            bg.handed = handed  # type: ignore[attr-defined]
        for n, frame in list(getattr(bg, "handed", {}).items()):
            deadline = time.monotonic() + 10
            while bg.frame + 1 >= frame + 2 and n not in stages and time.monotonic() < deadline:
                time.sleep(0.001)  # two frame periods after its key frames, a stage is solved
        served.append(live.process(f.image, f.t_us))
    assert len(stages) >= 3  # refinements were solved while frames went on being tracked
    assert live.refiner is not None and live.refiner.late == 0 and live.refinement_late == 0
    for a, b in zip(tracked, served):
        assert a.status == b.status
        if a.packet is not None:
            assert np.array_equal(a.packet.params_array(), b.packet.params_array(), equal_nan=True)
            assert a.packet.head_pose == b.packet.head_pose


def test_a_live_stage_solved_too_late_is_taken_up_when_ready_and_counted():
    turns = SyntheticPerformer("turns", n_frames=240)
    c = turns.model.camera
    avg = fit_average(turns.neutral, Camera(c.f, c.f, c.cx, c.cy))
    frames = [turns.truth(i)[0] for i in range(240)]
    refiner = Refiner(avg, 30.0)
    gate = threading.Event()
    solve = refiner.solve
    refiner.solve = lambda n: gate.wait(10) and solve(n)  # type: ignore[method-assign]
    pose, bg = ModelPose(avg), BackgroundRefinement(refiner, 30.0, realtime=True)
    due = taken = None
    for obs in frames:
        pose.estimate(obs[REF])
        model = bg.step(obs, np.zeros(14, bool), pose.R, pose.tvec, pose.C)
        if due is None and bg._pending:
            due = bg._pending[0][0]
        if due is not None and bg.frame == due + 2:
            gate.set()  # solved after the second frame past its due frame
            time.sleep(0.2)
        if model is not None:
            taken = bg.frame
            break
    assert due is not None and taken is not None
    assert taken == due + 3 and bg.late == 1  # the frame after it was ready; counted once
