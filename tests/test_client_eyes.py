"""Eyes and an unsure head pose: measured eyes drive both faces' lids and irises, unmeasured eyes
blink by themselves, and a head pose the tracker flags unsure holds the head still."""

from __future__ import annotations

import numpy as np
import pytest
from client_support import (
    calibration,
    colour_mask,
    gradient_mask,
    load_png,
    neutral_params,
    run_client,
)

from animation_client.faces.cartoon import PRESETS, CartoonFace
from animation_client.faces.eyes import Blinker, EyeDriver, EyeLook, closure_of, eye_rows
from animation_client.faces.morph_eyes import iris_texcoords, lash_line, lid_positions
from animation_client.faces.morph_face import MorphFace
from animation_client.faces.points import load_points
from animation_client.playback.decoder import AppliedFrame
from animation_client.playback.player import Player
from animation_client.playback.timeline import Playback, PlaybackConfig, PoseHold, pose_rows
from protocol.frame import Eyes
from protocol.frame import EyeState as Eye


def test_measured_openness_and_gaze_become_lids_and_irises():
    assert closure_of(0.9) < 0 and closure_of(0.72) == 0.0  # relaxed and wide open: up
    assert closure_of(0.1) == 1.0 and 0.3 < closure_of(0.45) < 0.7  # shut, half shut
    rows = eye_rows(Eyes(Eye(0.1, None), Eye(0.8, (12.0, -4.0))))
    assert rows[0, 0] == 1.0 and rows[0, 1] < 0  # the right eye shut, the left wide
    assert np.isnan(rows[1]).all() and rows[2].tolist() == [12.0, -4.0]  # a shut eye's iris unseen
    assert np.isnan(eye_rows(None)).all() and np.isnan(eye_rows(Eyes(None, None))).all()
    d = EyeDriver(np.random.default_rng(0))
    right, left = d.update(rows, 0.0)
    assert d.measured and right.closure == 1.0 and left.gaze == (12.0, -4.0)
    assert right.gaze == (12.0, -4.0)  # the iris not seen: it looks where the other eye does
    # One measured eye stands for both.
    right, left = d.update(eye_rows(Eyes(None, Eye(0.3, (5.0, 0.0)))), 0.1)
    assert right.closure == left.closure == closure_of(0.3)


def test_without_measured_eyes_both_eyes_blink_together_about_17_times_a_minute():
    d = EyeDriver(np.random.default_rng(4))
    t = np.arange(0.0, 600.0, 1 / 60)
    looks = [d.update(None, x) for x in t]
    assert not d.measured
    c = np.array([lk[0].closure for lk in looks])
    assert all(a.closure == b.closure for a, b in looks)
    starts = np.flatnonzero((c[1:] > 0.99) & (c[:-1] <= 0.99))
    assert 140 <= len(starts) <= 210  # 600 s at one blink per 3.5 s: about 170
    assert (c > 0.5).mean() < 0.06  # each blink a fraction of a second
    # NaN rows (frames without the eyes block) blink the same way; a measured eye wins.
    b = EyeDriver(np.random.default_rng(4))
    nan = np.full((3, 2), np.nan)
    assert [b.update(nan, x)[0].closure for x in t[:600]] == list(c[:600])
    assert b.update(eye_rows(Eyes(Eye(0.9, (0.0, 0.0)), Eye(0.9, (0.0, 0.0)))), 10.0)[0].closure < 0


def test_the_blinker_skips_the_blinks_of_a_long_gap():
    b = Blinker(np.random.default_rng(1))
    b.closure(0.0)
    b.closure(3600.0)  # an hour later: one call, not an hour of blinks replayed
    assert b.blinks > 500 and b._next > 3600.0 - 1.0


def test_the_cartoon_closes_its_lids_and_turns_its_irises_with_the_eyes():
    face = CartoonFace(PRESETS["standard"], rng=np.random.default_rng(0))
    p = neutral_params()

    def part(parts, name, k=0):
        return [q for q in parts if q.name == name][k]

    open_ = face.parts(p, 0.0, eye_rows(Eyes(Eye(0.8, (0.0, 0.0)), Eye(0.8, (0.0, 0.0)))))
    assert "lid" not in [q.name for q in open_]
    right = face.parts(p, 0.0, eye_rows(Eyes(Eye(0.8, (25.0, 0.0)), Eye(0.8, (25.0, 0.0)))))
    dx = part(right, "iris").vertices()[:, 0].mean() - part(open_, "iris").vertices()[:, 0].mean()
    assert dx > 0.25 * face.conformation.eye_width / 2  # towards image right
    down = face.parts(p, 0.0, eye_rows(Eyes(Eye(0.8, (0.0, 20.0)), Eye(0.8, (0.0, 20.0)))))
    assert part(down, "iris").vertices()[:, 1].mean() > part(open_, "iris").vertices()[:, 1].mean() + 1
    # The iris stays inside the white however far the gaze goes.
    far = face.parts(p, 0.0, eye_rows(Eyes(Eye(0.8, (60.0, 0.0)), Eye(0.8, (60.0, 0.0)))))
    assert part(far, "iris").vertices()[:, 0].max() <= part(far, "eye_white").vertices()[:, 0].max() + 1e-6
    # One eye shut (a wink), the other open: one lid, reaching the white's bottom.
    wink = face.parts(p, 0.0, eye_rows(Eyes(Eye(0.05, None), Eye(0.8, (0.0, 0.0)))))
    lids = [q for q in wink if q.name == "lid"]
    assert len(lids) == 1
    assert lids[0].vertices()[:, 1].max() >= part(wink, "eye_white").vertices()[:, 1].max()
    assert lids[0].vertices()[:, 0].mean() < face.conformation.size / 2  # the panel's left eye


def test_the_morph_face_closes_a_photographed_lid_and_moves_its_iris():
    conf = load_points(None)
    from animation_client.faces.texture import load_texture

    face = MorphFace(conf, image=load_texture(None))
    face.update(neutral_params())
    region = face.eye_regions[0]
    # The eye found on the painted face: its iris is at (201.8, 213.7) px (texture.py).
    assert abs(region.centre[0] - 201.8) < 3 and abs(region.centre[1] - 213.7) < 3
    opened = face.eye_layers((EyeLook(0.0), EyeLook(0.0)))
    assert len(opened) == 2  # only the iris patches: an open lid is not drawn
    iris, lid = face.iris[0], face.lids[0]
    # Looking ahead the iris patch samples the picture as it is.
    np.testing.assert_allclose(iris_texcoords(iris, region, (0.0, 0.0)), iris.rest)
    # Looking right the middle samples from the left (the iris shows further right), the
    # rim and beyond are not moved, and nothing is sampled from outside the eye.
    uv = iris_texcoords(iris, region, (25.0, 0.0))
    shift = iris.rest[:, 0] - uv[:, 0]
    (cx, cy), (rx, ry) = region.centre, region.radii
    r = np.hypot((iris.rest[:, 0] - cx) / rx, (iris.rest[:, 1] - cy) / ry)
    assert shift[0] > 0.3 * rx and np.abs(shift[r >= 1.0 - 1e-9]).max() < 1e-9
    ru = np.hypot((uv[:, 0] - cx) / rx, (uv[:, 1] - cy) / ry)
    assert (ru[r < 1.0] < 1.0 + 1e-9).all()
    # Shut, the lid's lower edge reaches the eye's lower edge: the eye is covered.
    shut = lid_positions(lid, region, 1.0)
    assert shut[:, 1].max() >= cy + ry
    np.testing.assert_allclose(lid_positions(lid, region, 0.0), lid.rest)  # open: as it is
    assert lash_line(region, 1.0)[:, 1].max() > cy + ry * 0.9
    layers = face.eye_layers((EyeLook(1.0), EyeLook(0.0)))
    assert len(layers) == 3  # both irises, the shut lid
    assert len(face.lash_parts((EyeLook(1.0), EyeLook(0.0)))) == 1
    # The patches ride on the mesh: a head turn carries them with the face.
    from animation_client.faces.head import Pose

    face.update(neutral_params(), Pose(yaw=20.0))
    moved = face.eye_layers((EyeLook(0.0), EyeLook(0.0)))[0][0]
    assert moved[:, 0].mean() > opened[0][0][:, 0].mean() + 5


def test_the_player_takes_measured_eyes_from_the_frames_and_holds_an_unsure_pose():
    import protocol
    from animation_client.playback.decoder import Decoder
    from protocol.frame import HeadPose

    player = Player(_NoInput(), Decoder(), Playback(PlaybackConfig(delay_s=0.0)), warn=lambda m: None)
    cal = calibration()
    sink = player.play_frame  # what tick() does with each frame the decoder returns
    yaws = [0.0, 4.0, 8.0, 40.0, 45.0, 10.0] + [12.0] * 14
    unsure = [False, False, False, True, True, False] + [False] * 14
    eyes = Eyes(Eye(0.1, None), Eye(0.1, None))
    for i, (yaw, u) in enumerate(zip(yaws, unsure)):
        pkt = protocol.FramePacket.from_params(
            i,
            1_000_000 + i * 33_333,
            0,
            neutral_params(),
            head_pose=HeadPose(yaw=yaw),
            eyes=eyes if i >= 2 else None,
            pose_unsure=u,
        )
        pkt = protocol.decode(protocol.encode(pkt))  # as it comes off the wire
        sink(AppliedFrame(pkt, i, 1_000_000 + i * 33_333, 0, i * 0.0333), cal)
    shown = player.playback._frames
    got = [f.params[16, 0] for f in shown]  # the yaw row as pushed
    assert got[:3] == pytest.approx([0.0, 4.0, 8.0], abs=0.05)
    assert got[3] == got[4] == got[2]  # unsure: the last sure pose, not 40 or 45
    # Then eased to the sure poses (over 0.3 s from the first of them), not jumped.
    assert got[5] == got[2] and got[2] < got[6] < 12.0 and got[-1] == pytest.approx(12.0, abs=0.05)
    assert np.isnan(shown[0].params[17]).all()  # no eyes block: unmeasured
    assert shown[-1].params[17].tolist() == [1.0, 1.0]  # both measured shut
    sample = player.playback.sample(1.0)
    assert sample.eyes is not None and sample.eyes[0].tolist() == [1.0, 1.0]


class _NoInput:
    live = True
    name = None

    def poll(self, now):
        return []

    def request_status(self):
        pass

    def close(self):
        pass


def _eye_stream(path):
    """A stream file: measured eyes open looking ahead, then shut, then looking right; then a
    stretch whose head poses are wild and flagged unsure."""
    import protocol
    from protocol.frame import HeadPose

    with open(path, "wb") as f:
        w = protocol.StreamWriter(f, flush_each=False)
        t0 = 1_000_000
        w.write(protocol.encode(calibration(t0=t0)), t0)
        plan = (
            [(Eyes(Eye(0.85, (0.0, 0.0)), Eye(0.85, (0.0, 0.0))), HeadPose(), False)] * 30
            + [(Eyes(Eye(0.05, None), Eye(0.05, None)), HeadPose(), False)] * 30
            + [(Eyes(Eye(0.85, (28.0, 0.0)), Eye(0.85, (28.0, 0.0))), HeadPose(), False)] * 30
            + [(Eyes(Eye(0.85, (0.0, 0.0)), Eye(0.85, (0.0, 0.0))), HeadPose(yaw=35.0, roll=25.0), True)] * 30
        )
        for i, (eyes, pose, unsure) in enumerate(plan):
            t = t0 + round(i / 30 * 1e6)
            pkt = protocol.FramePacket.from_params(
                i, t, 0, neutral_params(), head_pose=pose, eyes=eyes, pose_unsure=unsure
            )
            w.write(protocol.encode(pkt), t)


def test_a_stream_with_measured_eyes_shuts_turns_and_holds_both_faces(tmp_path):
    from animation_client.faces import cartoon

    _eye_stream(tmp_path / "eyes.fcs")
    r = run_client(
        "--stream",
        tmp_path / "eyes.fcs",
        "--headless",
        "--fast",
        "--frames",
        "236",
        "--size",
        "256",
        "--screenshot-dir",
        tmp_path / "shots",
        "--screenshot-every",
        "5",
        "--seed",
        "3",
    )
    assert r.returncode == 0, r.stderr

    def shot(k):
        return load_png(tmp_path / "shots" / f"frame_{k:05d}.png")

    def whites(img):  # the cartoon's eye whites
        return int(gradient_mask(img[:128, :256], cartoon.EYE_SHADE, cartoon.EYE_WHITE, 3).sum())

    def iris_x(img):
        ys, xs = np.nonzero(gradient_mask(img[:128, :256], cartoon.IRIS_DEEP, cartoon.IRIS, 4))
        return xs.mean()

    ahead, shut, right, unsure = shot(40), shot(100), shot(160), shot(220)
    assert whites(ahead) > 40 and whites(shut) < 0.2 * whites(ahead)  # measured shut: lids down
    assert iris_x(right) > iris_x(ahead) + 2  # measured gaze: the irises look right
    # The morph's eyes follow too: the whites of its painted eyes are covered when they shut.
    eye_band = (slice(95, 120), slice(256 + 80, 256 + 176))

    def morph_whites(img):
        return int((img[eye_band].min(axis=2) > 215).sum())

    assert morph_whites(ahead) > 30 and morph_whites(shut) < 0.1 * morph_whites(ahead)
    # The wild, unsure poses are held: the faces stay as they were, level and ahead.
    ahead_again = np.abs(unsure.astype(int) - ahead.astype(int)).max(axis=2)
    assert (ahead_again > 40).mean() < 0.01
    assert not colour_mask(unsure, (0, 0, 0)).any()


def test_pose_hold_eases_back_over_its_time():
    h = PoseHold(ease_s=0.3)
    a, b = pose_rows(0, 1, 0, 0, 5.0, 0), pose_rows(0, 1, 0, 0, 30.0, 0)
    assert h.rows(a, False, 0.0) is a
    assert h.rows(b, True, 0.1).tolist() == a.tolist() and h.held == 1
    mid = h.rows(b, False, 0.2)  # the first sure pose: the ease starts here
    assert mid[2, 0] == pytest.approx(5.0)
    assert 5.0 < h.rows(b, False, 0.35)[2, 0] < 30.0
    assert h.rows(b, False, 0.6)[2, 0] == pytest.approx(30.0)
    assert PoseHold().rows(b, True, 0.0) is None  # nothing sure yet: nothing to hold
