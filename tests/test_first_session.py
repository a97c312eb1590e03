"""A first session as a user lives it: the preview's and the client's pictures, the
daemon's reason in the client's words, and Motion JPEG video shown in the preview."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from animation_client.playback.overlay import fit_lines
from animation_client.playback.player import tracker_text
from facecast_demo.first_session import preview_pictures, scaled
from tracker_server.capture.frames import JpegFrame
from tracker_server.cli.tracker_view import FOUND_BGR, draw_tracker_view
from tracker_server.config import TrackerConfig
from tracker_server.pipeline import Pipeline

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data"


def first_frame(name: str, index: int = 0) -> np.ndarray:
    cap = cv2.VideoCapture(str(DATA / name))
    for _ in range(index + 1):
        ok, img = cap.read()
        assert ok
    cap.release()
    return img


def test_preview_pictures_of_a_fixture_search_then_track():
    # blue_appears: a cartoon, then the face; each still held as a camera would show it,
    # and no config, so the bead colour is learned.
    pics = preview_pictures(DATA / "blue_appears.avi", hold=15)
    h, w = first_frame("blue_appears.avi").shape[:2]
    assert set(pics) == {"searching", "tracking"}
    for pic in pics.values():
        assert pic.shape == (h, w, 3) and pic.dtype == np.uint8
        assert pic.std() > 10  # a picture, not a blank
    ringed = np.all(pics["tracking"] == FOUND_BGR, axis=2).sum()
    assert ringed > 14 * 20  # all the beads ringed while tracking
    assert not np.all(pics["searching"] == FOUND_BGR, axis=2).any()  # none on the cartoon
    small = scaled(pics["tracking"], 200)
    assert small.shape[1] == 200 and abs(small.shape[0] - round(h * 200 / w)) <= 1


def test_the_preview_draws_motion_jpeg_frames_as_their_decoded_image():
    # A webcam's or a video file's Motion JPEG reaches the preview undecoded.
    img = first_frame("green_smile.avi")
    ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    frame = JpegFrame(jpg.tobytes())
    result = Pipeline(TrackerConfig(auto_colour=True)).process(frame, 0)
    drawn = draw_tracker_view(frame, result)
    assert np.array_equal(drawn, draw_tracker_view(frame.full(), result))
    assert drawn.shape == img.shape


def test_a_folded_reacquisition_keeps_searching_and_says_why(monkeypatch):
    import tracker_server.pipeline as pipeline_module

    img = first_frame("green_smile.avi")
    p = Pipeline(TrackerConfig(auto_colour=True))
    assert p.process(img, 0).status == "calibrated"
    p.searching = True
    folded = p.cal.neutral.copy()
    folded[[0, 9]] = folded[[9, 0]]  # a forehead bead labelled as a cheekbone and back
    monkeypatch.setattr(pipeline_module, "reacquire", lambda *a, **k: (folded.copy(), ""))
    r = p.process(img, 33_000)
    assert r.status == "searching" and "not in a face's shape" in r.reason
    assert p.searching and r.packet is None


def test_the_daemons_reason_is_said_once_and_wrapped_not_cut():
    text = tracker_text(
        "searching", "looking for beads: found 11 of 14 markers; none near your mouth corners"
    )
    assert text == "searching — found 11 of 14 markers; none near your mouth corners"
    assert (
        tracker_text("searching", "searching: 3 bead-like blobs in view")
        == "searching — 3 bead-like blobs in view"
    )
    assert tracker_text("tracked", "") == "tracked"
    long = tracker_text("searching", "found 5 of 14 markers; " + "no bead at your left eyebrow, " * 10)
    lines = fit_lines([f"tracker: {long}"], 66)
    assert lines[0].startswith("tracker: searching — found 5 of 14")
    assert all(len(ln) <= 66 for ln in lines) and not any("..." in ln for ln in lines)
    # Wrapped, never cut: every word of the reason is there.
    assert " ".join(ln.strip() for ln in lines) == f"tracker: {long}".strip()
    # A figure keeps its unit on its line wherever the line breaks.
    latency = "alice: playing   frames 30/s   latency from capture: 31 ms (+16 ms buffer, jitter 6.6 ms)"
    for width in range(40, len(latency)):
        wrapped = fit_lines([latency], width)
        assert not any(ln.strip().startswith(("ms", "ms)")) for ln in wrapped[1:]), (width, wrapped)
        assert " ".join(ln.strip() for ln in wrapped) == latency


CLIENT_CHILD = r"""
import json, sys
from pathlib import Path
import cv2
from facecast_demo.first_session import client_pictures
clip, out = Path(sys.argv[1]), Path(sys.argv[2])
shots = client_pictures(clip, out, size=128, timeout=60)
for name, pic in shots.items():
    cv2.imwrite(str(out / f"{name}.png"), cv2.cvtColor(pic, cv2.COLOR_RGB2BGR))
print(json.dumps(sorted(shots)))
"""


@pytest.mark.slow
def test_client_pictures_show_the_reason_then_the_countdown(tmp_path):
    # A child process: pyglet's headless choice is made once per process.
    done = subprocess.run(
        [sys.executable, "-c", CLIENT_CHILD, str(DATA / "blue_appears.avi"), str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.strip().splitlines()[-1]) == ["countdown", "reason"]
    reason = cv2.imread(str(tmp_path / "reason.png"))
    countdown = cv2.imread(str(tmp_path / "countdown.png"))
    assert reason.shape == countdown.shape == (128, 256, 3)
    assert reason.std() > 10 and countdown.std() > 10
    # the overlay's lines changed between the two (the reason, then the countdown)
    assert not np.array_equal(reason[64:], countdown[64:])
