"""MPEG-4 FAP files: writer -> reader round trips, FAPU scaling with the face, published-file structure, errors."""

from __future__ import annotations

import argparse
import io
import math

import numpy as np
import pytest
from interop_support import NEUTRAL, calibration, frames, rewrite, stream_bytes

import protocol
from protocol import fap
from tracker_server.cli import UserError
from tracker_server.cli import fap as fap_command
from tracker_server.synthetic.expressions import channels_to_params

# Components the FAPs carry: every v, plus h of the mouth corners, the inner brows
# and the bottom lip (stretch, squeeze, shift_jaw). The brow middles/outers and
# the top lip move horizontally with no FAP to say so.
CARRIED = np.zeros((14, 2), bool)
CARRIED[[2, 3, 4, 5, 6, 7, 10, 11, 12, 13], 1] = True
CARRIED[[4, 5, 10, 11, 13], 0] = True


def random_params(rng):
    p = rng.uniform(-1, 1, (14, 2))
    p[[0, 1, 8, 9]] = np.nan
    return p


def test_names_units_and_numbering():
    assert fap.FAP_NUMBER["open_jaw"] == 3 and fap.FAP_NUMBER["head_roll"] == 50
    assert fap.FAP_NUMBER["pull_r_ear"] == 68
    assert [fap.FAP_UNITS[n - 1] for n in (3, 6, 19, 31, 37, 48)] == ["MNS", "MW", "IRISD", "ENS", "ES", "AU"]


def test_file_round_trip_writer_to_reader():
    f = fap.FapFile(
        name="round trip",
        fps=25,
        frames=[
            fap.FapFrame(0, {3: 120.0, 4: -35.0, 48: 1745.0}),
            fap.FapFrame(1, {}),
            fap.FapFrame(
                2, {1: (3.0, 7.0, 40.0, 0.0), 2: (1.0, 50.0, 4.0, 20.0, 0.0, 1.0), 31: 2.5, 68: -1.0}
            ),
        ],
    )
    text = fap.format_fap(f)
    assert text.splitlines()[0] == "2.1 round_trip 25 3"
    g = fap.parse_fap(text)
    assert (g.name, g.fps, g.declared_frames) == ("round_trip", 25.0, 3)
    assert [(fr.number, fr.values) for fr in g.frames] == [(fr.number, fr.values) for fr in f.frames]


def test_frame_conversion_round_trip():
    rng = np.random.default_rng(5)
    m = calibration().metrics
    for mirror in (False, True):
        for _ in range(50):
            p = random_params(rng)
            pose = protocol.HeadPose(
                yaw=rng.uniform(-40, 40), pitch=rng.uniform(-30, 30), roll=rng.uniform(-20, 20)
            )
            vals = fap.frame_to_faps(p, pose, m, mirror=mirror)
            assert set(vals) == set(fap.WRITTEN_FAPS)
            assert all(float(v).is_integer() for v in vals.values())
            q, pose2 = fap.faps_to_frame(vals, m, mirror=mirror)
            assert np.allclose(q[CARRIED], p[CARRIED], atol=0.005)
            assert np.all(np.isnan(q[[0, 1, 8, 9]]))
            for k in ("yaw", "pitch", "roll"):
                assert getattr(pose2, k) == pytest.approx(getattr(pose, k), abs=0.001)


def test_fap_directions_follow_the_standard():
    m = calibration().metrics
    fv = lambda ch: fap.frame_to_faps(channels_to_params(ch), None, m)  # noqa: E731
    jaw = fv({"jaw": 1.0})
    assert jaw[3] > 0 and jaw[5] == 0  # open_jaw is unidirectional, positive down
    smile = fv({"smile": 1.0})
    assert smile[12] > 0 and smile[13] > 0  # raise_l/r_cornerlip positive up
    assert smile[6] > 0 and smile[7] > 0  # stretch_*_cornerlip positive outward
    pucker = fv({"pucker": 1.0})
    assert pucker[6] < 0 and pucker[7] < 0
    frown = fv({"frown": 1.0})
    assert frown[37] > 0 and frown[38] > 0  # squeeze_*_eyebrow towards the nose
    assert frown[31] < 0 and frown[32] < 0  # inner brows down
    brow = fv({"brow_l": 1.0})  # image-left brow = the performer's right
    assert brow[36] > 0 and brow[35] == 0
    head = fap.frame_to_faps(channels_to_params({}), protocol.HeadPose(yaw=10, pitch=5, roll=3), m)
    assert head[49] == round(math.radians(10) / 1e-5)  # head_yaw: to the performer's left
    assert head[48] == round(math.radians(5) / 1e-5)  # head_pitch: down
    assert head[50] == -round(math.radians(3) / 1e-5)  # head_roll: positive to the right


def scaled_neutral(sx, sy):
    c = NEUTRAL.mean(axis=0)
    return (NEUTRAL - c) * (sx, sy) + c


@pytest.mark.parametrize("sx, sy", [(1.5, 1.5), (1.4, 1.0), (0.7, 1.2)])
def test_values_in_fapu_do_not_depend_on_face_size(sx, sy):
    """A wider (or bigger) face gives the same FAP for the same relative movement."""
    small, wide = calibration().metrics, calibration(scaled_neutral(sx, sy)).metrics
    fs, fw = fap.fapu_from_metrics(small), fap.fapu_from_metrics(wide)
    assert fw.mw0 == pytest.approx(sx * fs.mw0) and fw.mns0 == pytest.approx(sy * fs.mns0)
    rng = np.random.default_rng(11)
    for _ in range(20):
        p = random_params(rng)
        # the pixel movement differs between the faces...
        px_small, px_wide = p * small.maxima(), p * wide.maxima()
        assert np.allclose(px_wide[10:, 0], sx * px_small[10:, 0])
        # ...the FAP values do not (up to rounding to integer FAP units)
        a, b = fap.frame_to_faps(p, None, small), fap.frame_to_faps(p, None, wide)
        assert a.keys() == b.keys()
        assert max(abs(a[k] - b[k]) for k in a) <= 1


def test_stream_to_fap_and_back():
    data = stream_bytes(3.0)
    out = io.StringIO()
    w = fap.stream_to_fap(io.BytesIO(data), out, name="synthetic")
    text = out.getvalue()
    head = text.splitlines()[0].split()
    assert head == ["2.1", "synthetic", "30", "90"]
    cal = calibration()
    got = fap.fap_to_frames(text, cal)
    sent = frames(data)
    assert len(got) == len(sent) == w.count == 90
    for (params, pose), (_, pkt) in zip(got, sent):
        want = pkt.params_array()
        assert np.allclose(params[CARRIED], want[CARRIED], atol=0.005)
        assert pose.yaw == pytest.approx(pkt.head_pose.yaw, abs=0.001)


def test_stream_gaps_become_empty_frames():
    data = stream_bytes(1.0)
    lossy = rewrite(data, lambda i, r: i not in (5, 6, 7))  # lose frames 4..6
    out = io.StringIO()
    fap.stream_to_fap(io.BytesIO(lossy), out, fps=30)
    f = fap.parse_fap(out.getvalue())
    assert len(f.frames) == 30
    assert [i for i, fr in enumerate(f.frames) if not fr.values] == [4, 5, 6]
    got = fap.fap_to_frames(out.getvalue(), calibration())
    assert np.all(np.isnan(got[5][0])) and got[5][1] is None
    assert not np.isnan(got[7][0][13]).any()


def test_standard_face_is_the_synthetic_one():
    assert fap.STANDARD_METRICS == calibration().metrics


def test_fap_file_as_a_stream_for_the_players():
    data = stream_bytes(1.0)
    out = io.StringIO()
    fap.stream_to_fap(io.BytesIO(rewrite(data, lambda i, r: i != 9)), out)  # frame 8 lost
    text = out.getvalue()
    stream = fap.fap_to_stream(text)
    recs = list(protocol.iter_records(io.BytesIO(stream)))
    cal = protocol.decode(recs[0].data)
    assert isinstance(cal, protocol.CalibrationPacket) and cal.metrics == fap.STANDARD_METRICS
    pk = [protocol.decode(r.data) for r in recs[1:]]
    assert len(pk) == 29 and [p.seq for p in pk][7:10] == [7, 9, 10]  # the gap stays a gap
    assert [r.t_us for r in recs[1:3]] == [0, 33333]
    want = {p.seq: p for _, p in frames(data)}
    for p in pk:
        assert np.allclose(p.params_array()[CARRIED], want[p.seq].params_array()[CARRIED], atol=0.01)
        assert p.head_pose.yaw == pytest.approx(want[p.seq].head_pose.yaw, abs=0.01)


def test_writer_for_the_track_command():
    cal = calibration()
    out = io.StringIO()
    w = fap.fap_writer_for(None, 30, "video", out)
    w.add(None)  # searching, no calibration yet
    pk = protocol.FramePacket.from_params(
        0, 0, 0, channels_to_params({"jaw": 1.0}), head_pose=protocol.HeadPose(yaw=4)
    )
    w.add(pk, calibration=cal)  # the calibrating frame
    w.add(None)  # dropped
    w.add(pk)
    text = w.close()
    assert out.getvalue() == text
    f = fap.parse_fap(text)
    assert [bool(fr.values) for fr in f.frames] == [False, True, False, True]
    assert [fr.number for fr in f.frames] == [0, 1, 2, 3]
    assert f.frames[1].values[3] > 0


# ------------------------------------------------------------------ published structure

MASK_XFACE = "0 0 " + "1 " * 24 + "0 " * 12 + "1 1 1 1 " + "0 " * 5 + "1 " * 13 + "0 0 1 0 0 0 0 0 "
VALUES_XFACE = "0 " + " ".join(str((-1) ** k * (k * 7 % 50)) for k in range(42)) + " "


def test_reads_xface_style_files():
    # As Xface's exml2fap writes them: a Windows path as the name, trailing spaces,
    # 68-entry masks, one frame per line pair.
    text = (
        f"2.1 C:\\Users\\someone\\files\\TempFile 25 2\r\n{MASK_XFACE}\r\n{VALUES_XFACE}\r\n"
        f"{MASK_XFACE}\r\n1{VALUES_XFACE[1:]}\r\n"
    )
    f = fap.parse_fap(text)
    assert f.name == "C:\\Users\\someone\\files\\TempFile" and f.fps == 25 and len(f.frames) == 2
    assert sorted(f.frames[0].values) == [n for n, t in enumerate(MASK_XFACE.split(), 1) if t == "1"]
    assert f.frames[1].number == 1
    params, pose = fap.fap_to_frames(text)[0]
    assert params.shape == (14, 2) and isinstance(pose, protocol.HeadPose)  # FAPs 48..50 masked


def test_reads_greta_style_files():
    # As Greta writes them: a name with a space, a 69-entry mask (spare last slot),
    # one value for a masked viseme, outer-lip FAPs 51..60 alongside the inner ones.
    mask = ["0"] * 69
    for n in (1, 3, 4, 5, 6, 7, 51, 52, 53, 54):
        mask[n - 1] = "1"
    text = "2.1 AU Interpolation_9.fap 25 1\n" + " ".join(mask) + " \n0 0 73 -43 -362 52 52 -34 -120 52 52 \n"
    f = fap.parse_fap(text)
    assert f.name == "AU Interpolation_9.fap"
    assert f.frames[0].values[1] == (0.0,) and f.frames[0].values[52] == -120.0
    ((params, _),) = fap.fap_to_frames(text)
    assert params[13, 1] > 0  # raise_b_midlip -362: the bottom lip went down


def test_outer_lip_faps_stand_in_for_missing_inner_ones():
    m = calibration().metrics
    inner, _ = fap.faps_to_frame({4: 100.0, 12: 50.0}, m)
    outer, _ = fap.faps_to_frame({51: 100.0, 59: 50.0}, m)
    assert np.array_equal(inner, outer, equal_nan=True)


def test_comments_blank_lines_and_high_level_fields():
    mask = ["0"] * 68
    mask[0] = mask[1] = mask[2] = "1"
    text = (
        "# made by hand\n\n2.1 hand 30 1\n# frame 0\n" + " ".join(mask) + "\n\n"
        "0 3 7 40 0  1 50 4 20 0 1  250\n"
    )
    fr = fap.parse_fap(text).frames[0]
    assert fr.values == {1: (3.0, 7.0, 40.0, 0.0), 2: (1.0, 50.0, 4.0, 20.0, 0.0, 1.0), 3: 250.0}


@pytest.mark.parametrize(
    "text, match",
    [
        ("", r"empty FAP file"),
        ("# only a comment\n", r"empty FAP file"),
        ("0 " * 68 + "\n0\n", r"line 1: the file starts with a mask line: the header .* is missing"),
        ("2.1 x\n", r"line 1: header '2.1 x' needs 'VERSION NAME FPS FRAMES'"),
        ("2.1 x zero 1\n", r"line 1: header frame rate 'zero' is not a number"),
        ("2.1 x 0 1\n", r"line 1: header frame rate 0 must be in \[0.1, 1000\]"),
        ("2.1 x 25 one\n", r"line 1: header frame count 'one' is not an integer"),
        ("2.1 x 25 1\n" + "0 " * 67 + "\n0\n", r"line 2: mask has 67 entries, expected 68"),
        ("2.1 x 25 1\n" + "0 " * 67 + "2\n0\n", r"line 2: mask entry '2' is not 0 or 1"),
        (
            "2.1 x 25 1\n0 0 1 1 " + "0 " * 64 + "\n0 5\n",
            r"line 3: mask selects 2 FAPs, so the values line needs 2 values after the frame number, found 1",
        ),
        ("2.1 x 25 1\n0 0 1 " + "0 " * 65 + "\n0 big\n", r"line 3: FAP 3 value 'big' is not a number"),
        ("2.1 x 25 1\n0 0 1 " + "0 " * 65 + "\n0 inf\n", r"line 3: FAP 3 value 'inf' is not a finite"),
        ("2.1 x 25 2\n" + "0 " * 68 + "\n0\n" + "0 " * 68 + "\n", r"line 4: mask line without a values line"),
        ("2.1 x 25 1\n" + "0 " * 68 + "\n0.5\n", r"line 3: frame number '0.5' is not an integer"),
        ("2.1 x 25 1\n1 " + "0 " * 67 + "\n0 1 2\n", r"needs 1 or 4 values after the frame number, found 2"),
    ],
)
def test_malformed_files_give_clear_errors(text, match):
    with pytest.raises(fap.FapFormatError, match=match):
        fap.parse_fap(text)


# ------------------------------------------------------------------ tracker-server to-fap


def to_fap_args(*argv):
    ap = argparse.ArgumentParser()
    fap_command.add_arguments(ap)
    return ap.parse_args([str(a) for a in argv])


def test_to_fap_command(tmp_path, capsys):
    src = tmp_path / "s.fcs"
    src.write_bytes(stream_bytes(1.0))
    out = tmp_path / "talk.fap"
    assert fap_command.run(to_fap_args(src, out)) == 0
    f = fap.parse_fap(out.read_text())
    assert f.name == "talk" and f.fps == 30 and len(f.frames) == 30
    assert "wrote" in capsys.readouterr().err
    assert fap_command.run(to_fap_args(src, out, "--fps", "25", "--name", "x y")) == 0
    f = fap.parse_fap(out.read_text())
    assert f.name == "x_y" and f.fps == 25 and len(f.frames) == 25


def test_to_fap_command_errors(tmp_path):
    good = stream_bytes(0.5)
    cases = {"missing": None, "junk": b"not a stream at all", "nocal": rewrite(good, lambda i, r: i != 0)}
    for name, data in cases.items():
        p = tmp_path / name
        if data is not None:
            p.write_bytes(data)
        out = tmp_path / f"{name}.fap"
        with pytest.raises(UserError) as e:
            fap_command.run(to_fap_args(p, out))
        msg = str(e.value)
        assert name in msg and "\n" not in msg
        assert not out.exists()
    with pytest.raises(UserError, match="--fps must be positive"):
        fap_command.run(to_fap_args(tmp_path / "x", tmp_path / "y.fap", "--fps", "0"))


def test_to_fap_keeps_the_complete_frames_of_a_truncated_stream(tmp_path, capsys):
    good = stream_bytes(0.5)
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    whole.write_bytes(good)
    cut.write_bytes(good[:-3])  # the last frame record is cut short
    assert fap_command.run(to_fap_args(whole, tmp_path / "whole.fap")) == 0
    assert fap_command.run(to_fap_args(cut, tmp_path / "cut.fap")) == 0
    assert "warning: stream truncated" in capsys.readouterr().err
    w = fap.parse_fap((tmp_path / "whole.fap").read_text())
    c = fap.parse_fap((tmp_path / "cut.fap").read_text())
    assert len(c.frames) == len(w.frames) - 1 and c.frames == w.frames[:-1]


def test_to_fap_through_the_tracker_server_cli(tmp_path, monkeypatch, capsys):
    from tracker_server import cli

    assert cli.COMMANDS["to-fap"][0] == "tracker_server.cli.fap"
    # only our command: the other sub-commands' modules belong to other parts of the tree
    monkeypatch.setattr(cli, "COMMANDS", {"to-fap": cli.COMMANDS["to-fap"]})
    src = tmp_path / "s.fcs"
    src.write_bytes(stream_bytes(0.5))
    assert cli.main(["to-fap", str(src), str(tmp_path / "o.fap")]) == 0
    assert len(fap.parse_fap((tmp_path / "o.fap").read_text()).frames) == 15
    capsys.readouterr()
    assert cli.main(["to-fap", str(tmp_path / "none.fcs"), str(tmp_path / "o.fap")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("tracker-server to-fap: error: cannot open stream") and "\n" not in err


def test_track_wiring_recipe_with_the_real_pipeline():
    """What `tracker-server track VIDEO --fap OUT.fap` does: one FAP frame per video frame."""
    from tracker_server import config, pipeline
    from tracker_server.synthetic import performer as synthetic

    perf = synthetic.SyntheticPerformer("calm", seed=1, n_frames=16)
    pipe = pipeline.Pipeline(config.TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high))
    out = io.StringIO()
    fw = fap.fap_writer_for(None, perf.fps, "calm", out)
    results = []
    for fr in perf:
        r = pipe.process(fr.image, fr.t_us)
        fw.add(r.packet, calibration=pipe.calibration)
        results.append(r)
    fw.close()
    f = fap.parse_fap(out.getvalue())
    assert len(f.frames) == 16 and f.fps == perf.fps
    got = fap.fap_to_frames(out.getvalue(), pipe.calibration)
    for (params, _), r in zip(got, results):
        if r.params is None:
            assert np.isnan(params).all()
        else:
            assert np.allclose(params[CARRIED], r.params[CARRIED], atol=0.005, equal_nan=True)


# ------------------------------------------------------------------------------ the eyes


def test_eyes_are_faps_19_to_26_in_their_units_and_directions():
    """Top eyelids (IRISD, down): one iris diameter (1024) when shut, 0 when open; eyeball
    yaw (AU, towards the performer's left) and pitch (AU, down) in 1e-5 rad. FAP "l" is the
    performer's left eye, facecast's left (image right) from an unmirrored camera."""
    eyes = protocol.Eyes(protocol.EyeState(0.0, None), protocol.EyeState(0.75, (10.0, -5.0)))
    v = fap.eyes_to_faps(eyes)
    assert v[20] == 1024 and v[19] == 256  # right shut, left a quarter closed
    assert v[23] == round(math.radians(10.0) * 1e5) and v[25] == round(math.radians(-5.0) * 1e5)
    assert 24 not in v and 26 not in v  # the shut eye's gaze is not seen
    assert set(v) <= set(fap.EYE_FAPS)
    assert [fap.FAP_UNITS[n - 1] for n in (19, 20, 23, 25)] == ["IRISD", "IRISD", "AU", "AU"]
    m = fap.eyes_to_faps(eyes, mirror=True)  # a mirrored camera: the image-left eye is the left
    assert m[19] == 1024 and m[24] == -v[23]


@pytest.mark.parametrize("mirror", [False, True])
def test_eyes_round_trip_through_faps(mirror):
    rng = np.random.default_rng(7)
    for _ in range(50):
        e = [
            None
            if rng.random() < 0.2
            else protocol.EyeState(
                float(rng.uniform(0, 1)), None if rng.random() < 0.3 else tuple(rng.uniform(-40, 40, 2))
            )
            for _ in range(2)
        ]
        eyes = protocol.Eyes(*e)
        back = fap.faps_to_eyes(fap.eyes_to_faps(eyes, mirror=mirror), mirror=mirror)
        if e[0] is None and e[1] is None:
            assert back is None
            continue
        for a, b in zip(eyes, back):
            assert (a is None) == (b is None)
            if a is not None:
                assert abs(a.openness - b.openness) <= 1 / 1024 and (a.gaze is None) == (b.gaze is None)
                if a.gaze is not None:
                    assert np.allclose(a.gaze, b.gaze, atol=1e-3)


def test_hostile_eye_faps_are_clamped_not_trusted():
    e = fap.faps_to_eyes({19: 1e9, 21: 5.0, 23: -1e12, 25: 3.0, 20: -1e9})
    assert e.left.openness == 0.0 and e.right.openness == 1.0
    assert e.left.gaze[0] == pytest.approx(-protocol.frame.GAZE_MAX) and abs(e.left.gaze[1]) < 0.01
    assert fap.faps_to_eyes({3: 100.0}) is None  # no eyelid FAP, no eyes


def test_writer_and_stream_carry_the_eyes():
    """A stream's eyes reach the FAP file, and a FAP file played back as a stream has them;
    a frame whose eyes were not measured has none of their FAPs."""
    cal = calibration()
    w = fap.FapWriter(cal, 30.0, "eyes", out=io.StringIO())
    eyes = protocol.Eyes(protocol.EyeState(0.1, None), protocol.EyeState(0.9, (-12.0, 6.0)))
    w.add(protocol.FramePacket.from_params(0, 0, 0, np.zeros((14, 2)), eyes=eyes))
    w.add(protocol.FramePacket.from_params(1, 33_333, 0, np.zeros((14, 2))))
    text = w.close()
    f = fap.parse_fap(text)
    assert {19, 20, 23, 25} <= set(f.frames[0].values) and not set(fap.EYE_FAPS) & set(f.frames[1].values)
    played = [p for _, p in frames(fap.fap_to_stream(text, cal))]
    got = played[0].eyes
    assert abs(got.right.openness - 0.1) < 0.01 and abs(got.left.openness - 0.9) < 0.01
    assert np.allclose(got.left.gaze, (-12.0, 6.0), atol=0.5) and got.right.gaze is None
    assert played[1].eyes is None
