"""The preview: what the tracker sees, the recalibration countdown, and its command line."""

import subprocess
import sys

import numpy as np
import pytest
from xvfb_support import virtual_display

from tracker_server import cli
from tracker_server.cli.preview import PreviewState
from tracker_server.cli.tracker_view import FOUND_BGR, draw_tracker_view
from tracker_server.config import TrackerConfig
from tracker_server.daemon.recalibration import Countdown
from tracker_server.pipeline import Pipeline
from tracker_server.synthetic.performer import SyntheticPerformer


def test_countdown_counts_three_two_one_then_fires_once():
    c = Countdown(3.0)
    assert c.text(0.0) == "" and not c.poll(10.0)
    c.start(10.0)
    assert [c.remaining(t) for t in (10.0, 10.5, 11.2, 12.9)] == [3, 3, 2, 1]
    assert c.text(11.5).endswith(": 2")
    assert not c.poll(12.99)
    assert c.poll(13.0) and not c.poll(13.1) and not c.running
    with pytest.raises(ValueError, match="positive"):
        Countdown(float("nan"))


def test_recalibration_waits_for_the_countdown_then_makes_a_new_epoch():
    perf = SyntheticPerformer("calm", seed=1, n_frames=40)
    state = PreviewState(
        Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high)), Countdown(0.5)
    )
    epochs, texts = [], []
    for i in range(30):
        f = perf.frame(i)
        now = i / 30
        if i == 5:
            state.press_recalibrate(now)
        state.step(f.image, f.t_us, now)
        epochs.append(state.pipeline.epoch)
        texts.append(state.countdown.text(now))
    assert epochs[0] == 0 and state.last.status == "tracked"
    # Half a second at 30 fps: frames 5..19 keep the old calibration, then a new epoch.
    assert all(e == 0 for e in epochs[:20]) and epochs[-1] == 1
    assert texts[6].startswith("hold a relaxed face") and texts[-1] == ""


def test_view_marks_found_beads_and_says_what_is_missing():
    perf = SyntheticPerformer("calm", seed=2, n_frames=2)
    f = perf.frame(0)
    p = Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high))
    found = p.process(f.image, f.t_us)
    pic = draw_tracker_view(f.image, found)
    assert pic.shape == f.image.shape and not np.shares_memory(pic, f.image)
    ring = np.all(pic == FOUND_BGR, axis=2)
    for x, y in found.markers:
        assert ring[int(y) - 12 : int(y) + 13, int(x) - 12 : int(x) + 13].any()
    # A frame with no beads: nothing is ringed, and the status band says it is looking.
    blank = np.full_like(f.image, 90)
    miss = Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high)).process(blank, 0)
    assert miss.status == "searching" and "found 0 of 14" in miss.reason
    pic = draw_tracker_view(blank, miss, countdown="hold a relaxed face: 3", keys="R recalibrate")
    assert not np.all(pic == FOUND_BGR, axis=2).any()
    assert (pic[:20] != 90).any() and (pic[-12:] != 90).any()  # status band and key line


def run(*args):
    return cli.main(["preview", *map(str, args)])


def test_headless_preview_writes_pictures_and_recalibrates(tmp_path, capsys):
    assert (
        run(
            "--source",
            "synthetic:calm",
            "--headless",
            "--frames",
            12,
            "--screenshot-dir",
            tmp_path,
            "--screenshot-every",
            4,
            "--recalibrate-at",
            2,
            "--countdown",
            0.1,
        )
        == 0
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "preview_00000.png",
        "preview_00004.png",
        "preview_00008.png",
    ]
    assert "12 frames; last: tracked" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args, message",
    [
        (["--headless"], "--headless needs --frames N"),
        (["--frames", 0], "--frames must be at least 1"),
        (["--screenshot-dir", "/dev/null/shots", "--headless", "--frames", 1], "cannot create it"),
        (["--source", "camera", "--headless", "--frames", 1], "unknown source"),
        (["--size", "big", "--source", "synthetic", "--headless", "--frames", 1], "WIDTHxHEIGHT"),
        (["--countdown", "nan", "--headless", "--frames", 1], "--countdown"),
    ],
)
def test_bad_options_get_one_line(args, message, capsys):
    assert run(*args) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_no_display_is_one_line_not_a_traceback(tmp_path):
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    done = subprocess.run(
        [sys.executable, "-m", "tracker_server", "preview", "--source", "synthetic:calm"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert done.returncode == 2 and "no display" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.slow
def test_a_real_preview_window_under_xvfb(tmp_path):
    with virtual_display() as env:
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "tracker_server",
                "preview",
                "--source",
                "synthetic:calm",
                "--frames",
                "20",
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
    assert done.returncode == 0, done.stderr
    assert "20 frames; last: tracked" in done.stderr and "Traceback" not in done.stderr
