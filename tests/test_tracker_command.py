"""The ``track`` sub-command: JSONL contract of design.md, config handling and user errors."""

import json
import os
import stat
import threading

import cv2
import numpy as np
import pytest
from tracker_support import draw, face_points, posed

from tracker_server import cli
from tracker_server.config import ConfigError, TrackerConfig, load_config

SIZE = (320, 240)


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    path = tmp_path_factory.mktemp("v") / "face.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, SIZE)
    assert w.isOpened()
    n0 = face_points(SIZE)
    for i in range(12):
        vis = np.ones(14, bool)
        if 5 <= i <= 6:
            vis[9] = False  # two frames without the right cheekbone: predicted
        w.write(draw(posed(n0, shift=(i * 0.7, 0)), SIZE, visible=vis, noise=1.0, seed=i))
    w.release()
    return path


def run(*argv):
    return cli.main(["track", *map(str, argv)])


def test_jsonl_has_one_object_per_frame_in_the_contract_schema(video, tmp_path):
    out = tmp_path / "out.jsonl"
    assert run(video, "--jsonl", out) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["frame"] for r in rows] == list(range(12))
    assert [r["status"] for r in rows] == ["calibrated"] + ["tracked"] * 11
    for r in rows:
        assert set(r) == {
            "frame",
            "status",
            "markers",
            "predicted",
            "params",
            "head_pose",
            "pose_quality",
            "eyes",
        }
        # beads drawn on a flat disc, no eyes between them: not measured, said as null
        assert r["eyes"] is None
        assert set(r["head_pose"]) == {"yaw", "pitch", "roll", "x", "y", "scale"}
        assert 0.0 <= r["pose_quality"] <= 1.0
        assert len(r["markers"]) == 14 and len(r["predicted"]) == 14
        assert all(isinstance(b, bool) for b in r["predicted"])
        if r["status"] == "dropped":
            assert r["params"] is None
            continue
        assert all(len(m) == 2 for m in r["markers"])
        assert len(r["params"]) == 14
        for i, p in enumerate(r["params"]):
            if i in (0, 1, 8, 9):
                assert p is None
            else:
                assert len(p) == 2 and all(-1 <= v <= 1 and abs(v * 127 - round(v * 127)) < 1e-9 for v in p)
    assert rows[0]["params"][2] == [0.0, 0.0]
    assert rows[0]["head_pose"] == {"yaw": 0.0, "pitch": 0.0, "roll": 0.0, "x": 0.0, "y": 0.0, "scale": 1.0}
    # the lost cheekbone is placed by the head model from the other three reference beads
    lost = rows[5]
    assert lost["predicted"][9] and not lost["predicted"][8]
    # the head only slides right 0.7 px a frame: the pose says so, with no turn
    for r in rows[1:]:
        hp = r["head_pose"]
        # (the pose filter starts at rest and has caught up with the slide after a few frames)
        assert hp["x"] == pytest.approx(0.7 * r["frame"], abs=0.5 if r["frame"] < 5 else 0.25)
        # (a flat drawing, not a face: the head model explains its noise with a few degrees)
        assert abs(hp["yaw"]) < 4 and abs(hp["pitch"]) < 4 and abs(hp["roll"]) < 1


def test_config_file_and_debug_video(video, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        '[markers]\nhsv_low = [50, 120, 70]\nhsv_high = [74, 255, 255]\n[tracker]\nsmoothing = "none"\n'
    )
    out, dbg = tmp_path / "o.jsonl", tmp_path / "dbg.avi"
    assert run(video, "--config", cfg, "--jsonl", out, "--debug-video", dbg) == 0
    assert len(out.read_text().splitlines()) == 12
    cap = cv2.VideoCapture(str(dbg))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 12


def test_wrong_colour_config_never_calibrates_but_still_writes_every_frame(video, tmp_path, capsys):
    cfg = tmp_path / "blue.toml"
    cfg.write_text("[markers]\nhsv_low = [100, 120, 70]\nhsv_high = [130, 255, 255]\n")
    out = tmp_path / "o.jsonl"
    assert run(video, "--config", cfg, "--jsonl", out) == 0
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    assert {r["status"] for r in rows} == {"searching"} and all(r["params"] is None for r in rows)
    assert "never calibrated" in capsys.readouterr().err


@pytest.mark.parametrize(
    "text,needle",
    [
        ("[markers]\nhsv_low = [50, 120]\n", "hsv_low must be a list of three integers"),
        ("[markers]\nhsv_low = [50, 120, 300]\n", "out of range"),
        ("[markers]\nhsv_lo = [50, 120, 70]\n", "unknown key markers.hsv_lo"),
        ("[markers\n", "not valid TOML"),
        ('[tracker]\nsmoothing = "kalman"\n', "smoothing = 'kalman' is not one of"),
        ('[tracker]\ncentres = "disc"\n', "centres = 'disc' is not one of colour, threshold"),
        ("[colours]\n", "unknown section"),
        ("[markers]\nhsv_low = [50, 200, 70]\nhsv_high = [74, 100, 255]\n", "swap them"),
    ],
)
def test_broken_config_is_one_line_naming_file_and_key(video, tmp_path, capsys, text, needle):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    assert run(video, "--config", cfg, "--jsonl", tmp_path / "o.jsonl") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert str(cfg) in err and needle in err


def test_missing_video_and_missing_config_are_user_errors(tmp_path, capsys, video):
    assert run(tmp_path / "nope.avi", "--jsonl", tmp_path / "o.jsonl") == 2
    assert "nope.avi: no such video file" in capsys.readouterr().err
    assert run(video, "--config", tmp_path / "nope.toml", "--jsonl", tmp_path / "o.jsonl") == 2
    err = capsys.readouterr().err
    assert "cannot read config file" in err and "nope.toml: it does not exist" in err
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"not a video at all")
    assert run(junk, "--jsonl", tmp_path / "o.jsonl") == 2
    assert "junk.avi" in capsys.readouterr().err


def test_load_config_defaults_and_values(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        "[markers]\nhsv_low = [168, 140, 70]\nhsv_high = [8, 255, 255]\nauto_colour = true\n"
        "[tracker]\nmax_dropped = 6\none_euro_beta = 1\n"
    )
    c = load_config(cfg)
    assert c.hsv_low == (168, 140, 70) and c.hsv_high == (8, 255, 255) and c.auto_colour
    assert c.max_dropped == 6 and c.one_euro_beta == 1.0 and c.smoothing == TrackerConfig().smoothing
    with pytest.raises(ConfigError, match="max_dropped"):
        cfg.write_text("[tracker]\nmax_dropped = -1\n")
        load_config(cfg)


def test_fap_output_has_a_frame_per_video_frame_and_matches_the_jsonl(video, tmp_path):
    from protocol.fap import parse_fap

    out, fap = tmp_path / "out.jsonl", tmp_path / "out.fap"
    assert run(video, "--jsonl", out, "--fap", fap) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    f = parse_fap(fap.read_text())
    assert len(f.frames) == len(rows) == 12 and f.fps == 30.0
    for r, fr in zip(rows, f.frames):
        # Frames without parameters (dropped) carry no FAP; tracked ones do.
        assert bool(fr.values) == (r["params"] is not None)
    # FAP alone is enough.
    assert run(video, "--fap", tmp_path / "only.fap") == 0
    assert parse_fap((tmp_path / "only.fap").read_text()).frames == f.frames


def test_track_needs_an_output(video, capsys):
    assert run(video) == 2
    assert "nothing to write: give --jsonl OUT.jsonl and/or --fap OUT.fap" in capsys.readouterr().err


def test_outputs_never_destroy_inputs_or_earlier_results(video, tmp_path, capsys):
    good = tmp_path / "good.jsonl"
    assert run(video, "--jsonl", good) == 0
    before = good.read_bytes()
    size = video.stat().st_size
    # An output that is the input video, or two outputs that are one file, are refused.
    assert run(video, "--jsonl", video) == 2
    assert "--jsonl" in capsys.readouterr().err and video.stat().st_size == size
    assert run(video, "--jsonl", good, "--fap", good) == 2
    assert "are the same file" in capsys.readouterr().err
    # A run that fails (here: its second output cannot be written) leaves the first intact.
    assert run(video, "--jsonl", good, "--fap", tmp_path / "missing" / "x.fap") == 2
    assert "does not exist" in capsys.readouterr().err
    assert good.read_bytes() == before
    assert not list(tmp_path.glob(".*partial*"))
    with pytest.raises(SystemExit):
        run(video, "--jsonl", good, "--max-frames", "0")
    assert "must be at least 1" in capsys.readouterr().err and good.read_bytes() == before


@pytest.mark.parametrize(
    "line, message",
    [
        ("min_quality = 5.0", "min_quality = 5.0 must be a number in [0, 1]"),
        ("min_quality = nan", "min_quality = nan must be a number in [0, 1]"),
        ("one_euro_beta = inf", "one_euro_beta = inf must be a number"),
    ],
)
def test_config_values_out_of_range_are_refused(tmp_path, line, message):
    f = tmp_path / "c.toml"
    f.write_text(f"[tracker]\n{line}\n")
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_config(f)


def test_centre_estimator_is_chosen_in_the_config(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[tracker]\ncentres = "threshold"\n')
    assert load_config(f).centres == "threshold"
    f.write_text("[tracker]\n")
    assert load_config(f).centres == "colour"


def test_hsv_given_as_a_string_is_named_as_such(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[markers]\nhsv_low = "green"\nhsv_high = [74, 255, 255]\n')
    with pytest.raises(ConfigError, match="got 'green'"):
        load_config(f)


def test_output_onto_a_pipe_is_written_in_place_not_replaced(video, tmp_path):
    # /dev/null, a FIFO or a terminal must stay what it is: renaming a finished
    # file over it would turn the device node into a plain file.
    fifo = tmp_path / "out.pipe"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()))
    reader.start()
    assert run(video, "--jsonl", fifo) == 0
    reader.join(timeout=30)
    assert stat.S_ISFIFO(fifo.stat().st_mode)
    lines = got[0].decode().splitlines()
    assert lines and json.loads(lines[0])["frame"] == 0
    assert not list(tmp_path.glob(".*partial*"))


def test_outputs_to_a_device_stay_devices_and_a_full_disk_is_one_line(video, tmp_path, capsys):
    import os
    import stat

    dev = tmp_path / "null"
    try:
        os.mknod(dev, stat.S_IFCHR | 0o666, os.makedev(1, 3))  # a private /dev/null
    except OSError as e:
        pytest.skip(f"cannot make a device node here: {e}")
    assert run(video, "--jsonl", dev, "--fap", dev) == 0
    assert stat.S_ISCHR(os.stat(dev).st_mode) and os.listdir(tmp_path) == ["null"]
    full = tmp_path / "full"  # a private /dev/full: writes fail with ENOSPC
    os.mknod(full, stat.S_IFCHR | 0o666, os.makedev(1, 7))
    capsys.readouterr()
    assert run(video, "--jsonl", full) == 2
    err = capsys.readouterr().err
    errors = [x for x in err.splitlines() if "error:" in x]
    assert "Traceback" not in err and len(errors) == 1 and "No space left" in errors[0]
    assert stat.S_ISCHR(os.stat(full).st_mode)


def test_videos_with_frames_beyond_the_documented_size_are_refused(tmp_path, capsys):
    from tracker_server.capture.sources import MAX_FRAME_SIDE, FileSource, SourceError

    path = tmp_path / "huge.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (MAX_FRAME_SIDE + 8, 8))
    for _ in range(2):
        w.write(np.zeros((8, MAX_FRAME_SIDE + 8, 3), np.uint8))
    w.release()
    assert run(path, "--jsonl", tmp_path / "o.jsonl") == 2
    err = capsys.readouterr().err
    assert f"at most {MAX_FRAME_SIDE} pixels per side" in err and len(err.splitlines()) == 1
    with pytest.raises(SourceError, match="pixels per side"):
        FileSource(str(path))


def test_a_motion_jpeg_video_is_tracked_on_the_pixels_the_live_file_source_gives(tmp_path):
    # the same video served live and tracked offline must see the same pixels: FFmpeg's
    # decoder upsamples the chroma otherwise than the live file source's decoder
    from tracker_server.capture.sources import FileSource
    from tracker_server.pipeline import Pipeline

    path = tmp_path / "face_mjpg.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, SIZE)
    assert w.isOpened()
    n0 = face_points(SIZE)
    for i in range(6):
        w.write(draw(posed(n0, shift=(i * 0.7, 0)), SIZE, noise=1.0, seed=i))
    w.release()
    out = tmp_path / "out.jsonl"
    assert run(path, "--jsonl", out) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    src = FileSource(str(path), fast=True)
    assert src.encoded  # the live source hands the tracker the JPEG bytes
    pipe = Pipeline(TrackerConfig(), fps=30.0)
    live = [pipe.process(src.read()[0], round(k * 1e6 / 30.0)) for k in range(len(rows))]
    src.close()
    assert [r["status"] for r in rows] == [r.status for r in live]
    assert sum(r.status == "tracked" for r in live) >= 4
    for row, r in zip(rows, live):
        got = np.array([[np.nan, np.nan] if p is None else p for p in row["markers"]], float)
        assert np.allclose(got, r.markers, atol=1e-3, equal_nan=True)
