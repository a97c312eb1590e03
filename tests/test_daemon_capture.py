"""Capture: source specs, device errors, file pacing and looping, the newest-frame slot, back-off."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest
from daemon_support import FakeSource

from tracker_server.capture import sources as capture
from tracker_server.capture.sources import (
    CapturedFrame,
    CaptureThread,
    EndOfSource,
    FileSource,
    FrameClock,
    NewestFrameSlot,
    SourceError,
    SourceSpec,
    open_source,
    parse_source,
)


def frame(i):
    return CapturedFrame(i, np.zeros((2, 2, 3), np.uint8), 0, 0)


@pytest.mark.parametrize(
    "text, spec",
    [
        ("v4l2:/dev/video0", SourceSpec("v4l2", "/dev/video0")),
        ("webcam:1", SourceSpec("webcam", "1")),
        ("file:take 1.avi", SourceSpec("file", "take 1.avi")),
        ("synthetic", SourceSpec("synthetic", "demo")),
        ("synthetic:hard", SourceSpec("synthetic", "hard")),
    ],
)
def test_source_specs(text, spec):
    assert parse_source(text) == spec


@pytest.mark.parametrize("text", ["camera", "v4l2:", "file:", "/dev/video0", "webcam:"])
def test_bad_source_spec_names_the_accepted_forms(text):
    with pytest.raises(SourceError, match="v4l2:/dev/videoN, webcam:N, webcam:NAME, file:PATH"):
        parse_source(text)


def test_a_missing_device_is_named_and_the_present_ones_listed(monkeypatch):
    monkeypatch.setattr(capture, "list_video_devices", lambda: ["/dev/video0 (Fake Cam)", "/dev/video2"])
    with pytest.raises(SourceError) as e:
        open_source(parse_source("v4l2:/dev/video7"))
    msg = str(e.value)
    assert "/dev/video7 does not exist" in msg and "/dev/video0 (Fake Cam), /dev/video2" in msg
    with pytest.raises(SourceError, match="/dev/video5 does not exist"):
        open_source(parse_source("webcam:5"))


def test_with_no_devices_at_all_the_error_says_so(monkeypatch):
    monkeypatch.setattr(capture, "list_video_devices", lambda: [])
    with pytest.raises(SourceError, match="no video devices are present"):
        open_source(parse_source("v4l2:/dev/video0"))


def test_a_node_that_is_not_a_camera_is_reported_as_busy_or_not_a_capture_device():
    with pytest.raises(SourceError, match="/dev/null: it is busy .* or not a capture device"):
        open_source(parse_source("v4l2:/dev/null"))


def test_device_listing_reads_dev_video(monkeypatch):
    monkeypatch.setattr("glob.glob", lambda pat: ["/dev/video10", "/dev/video2"])
    assert capture.list_video_devices() == ["/dev/video2", "/dev/video10"]


@pytest.fixture
def video(tmp_path):
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 25, (32, 24))
    assert w.isOpened()
    for i in range(10):
        w.write(np.full((24, 32, 3), i * 20, np.uint8))
    w.release()
    return path


def test_a_file_is_paced_at_its_frame_rate_and_ends(video):
    src = FileSource(str(video))
    assert src.fps == 25
    t0 = time.monotonic()
    ticks = [src.read()[1] for _ in range(10)]
    elapsed = time.monotonic() - t0
    assert elapsed >= 9 / 25 - 0.01
    assert np.allclose(np.diff(ticks), 40e6, atol=1)  # ticks are the frame clock, exactly
    with pytest.raises(EndOfSource):
        src.read()


def test_a_file_as_fast_as_possible_and_looping(video):
    src = FileSource(str(video), fast=True, loop=True)
    t0 = time.monotonic()
    values = [int(src.read()[0][0, 0, 0]) for _ in range(25)]
    assert time.monotonic() - t0 < 0.8  # paced at the file's 25 fps this would take a second
    assert values[:10] == values[10:20] and values[0] != values[9]  # lossless, and restarted


def test_missing_and_undecodable_files_are_named(tmp_path):
    with pytest.raises(SourceError, match="nothing.avi does not exist"):
        open_source(parse_source(f"file:{tmp_path / 'nothing.avi'}"))
    bad = tmp_path / "notes.avi"
    bad.write_text("not a video")
    with pytest.raises(SourceError, match="notes.avi"):
        open_source(parse_source(f"file:{bad}"))


def test_the_slot_keeps_only_the_newest_frame_and_counts_the_rest():
    slot = NewestFrameSlot()
    for i in range(5):
        slot.put(frame(i))
    assert slot.take().index == 4 and slot.dropped == 4
    assert slot.take(timeout=0.01) is None


def test_a_slow_consumer_drops_frames_instead_of_queueing_them():
    cap = CaptureThread(FakeSource(fps=200), lambda: FakeSource(fps=200), clock=FrameClock())
    cap.start()
    try:
        taken = []
        for _ in range(6):
            time.sleep(0.05)  # a tracker far slower than the camera
            f = cap.slot.take(timeout=1)
            taken.append(f)
        ages = [(time.monotonic_ns() - f.mono_ns) / 1e6 for f in taken[-1:]]
    finally:
        cap.stop()
    idx = [f.index for f in taken]
    assert all(b - a > 3 for a, b in zip(idx, idx[1:]))  # each take skips to the newest
    assert ages[0] < 100  # fresh (a few frame periods at most), not one from a backlog
    assert cap.dropped >= cap.captured - len(taken) - 1 > 0


def test_a_failing_source_is_retried_with_backoff_until_it_returns():
    broken = threading.Event()
    attempts = []
    states = []

    def reopen():
        attempts.append(time.monotonic())
        if broken.is_set():
            raise SourceError("fake:test is not there")
        return FakeSource(fps=100, broken=broken)

    cap = CaptureThread(
        FakeSource(fps=100, broken=broken),
        reopen,
        clock=FrameClock(),
        on_state=lambda s, d: states.append(s),
        backoff=(0.02, 0.16),
    )
    cap.start()
    try:
        assert cap.slot.take(timeout=1) is not None
        broken.set()
        time.sleep(0.6)
        assert cap.state == "waiting for frames"
        gaps = np.diff(attempts)
        # Exponential back-off, capped (bounds loose enough for a loaded machine's sleeps).
        assert len(attempts) >= 4 and gaps[-1] > 1.8 * gaps.min()
        assert gaps.max() < 0.5
        broken.clear()
        deadline = time.monotonic() + 2
        while cap.state != "running" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert cap.slot.take(timeout=1) is not None
    finally:
        cap.stop()
    assert states == ["waiting for frames", "running"]  # one report per change, not per retry


def test_a_finished_file_ends_the_capture_thread(video):
    states = []
    src = FileSource(str(video), fast=True)
    cap = CaptureThread(
        src,
        lambda: FileSource(str(video), fast=True),
        clock=FrameClock(),
        on_state=lambda s, d: states.append(s),
    )
    cap.start()
    cap._thread.join(3)
    assert states[-1] == "ended" and cap.captured == 10


def test_the_synthetic_source_publishes_performer_frames_on_its_clock():
    from tracker_server.synthetic import performer as synthetic

    src = open_source(parse_source("synthetic:calm"), fps=30)
    imgs, ticks = zip(*(src.read() for _ in range(4)))
    perf = synthetic.SyntheticPerformer("calm", fps=30)
    assert np.array_equal(imgs[2], perf.frame(2).image)
    assert np.allclose(np.diff(ticks), 1e9 / 30, atol=1)
    with pytest.raises(SourceError, match="unknown synthetic scenario"):
        open_source(parse_source("synthetic:nonesuch"))


class FakeCapture:
    """Stands in for cv2.VideoCapture on a device: records what was asked, gives its own mode."""

    def __init__(self, target, api, frames=3, mode=(320, 240, 15.0)):
        self.target, self.api, self.asked = target, api, {}
        self.frames = frames
        self.mode = mode

    def isOpened(self):
        return True

    def set(self, prop, value):
        self.asked[prop] = value
        return True

    def get(self, prop):
        w, h, fps = self.mode
        return {
            cv2.CAP_PROP_FRAME_WIDTH: w,
            cv2.CAP_PROP_FRAME_HEIGHT: h,
            cv2.CAP_PROP_FPS: fps,
            cv2.CAP_PROP_FOURCC: cv2.VideoWriter_fourcc(*"YUYV"),
        }.get(prop, 0)

    def read(self):
        if self.frames <= 0:
            return False, None
        self.frames -= 1
        return True, np.zeros((self.mode[1], self.mode[0], 3), np.uint8)

    def release(self):
        pass


def fake_device(monkeypatch, **kw):
    made = []

    def factory(target, api):
        made.append(FakeCapture(target, api, **kw))
        return made[-1]

    monkeypatch.setattr(cv2, "VideoCapture", factory)
    monkeypatch.setattr(capture.os.path, "exists", lambda p: p.startswith("/dev/video"))
    return made


def test_a_camera_is_asked_for_size_rate_and_mjpg_and_what_it_gave_is_logged(monkeypatch, caplog):
    made = fake_device(monkeypatch, frames=2)
    caplog.set_level("INFO", logger="tracker_server.capture")
    src = open_source(parse_source("webcam:0"), size=(1280, 720), fps=60)
    cap = made[0]
    assert cap.target == 0 and cap.api == cv2.CAP_V4L2
    assert cap.asked[cv2.CAP_PROP_FOURCC] == cv2.VideoWriter_fourcc(*"MJPG")
    assert (
        cap.asked[cv2.CAP_PROP_FRAME_WIDTH],
        cap.asked[cv2.CAP_PROP_FRAME_HEIGHT],
        cap.asked[cv2.CAP_PROP_FPS],
    ) == (1280, 720, 60)
    assert "gave 320x240 at 15.0 fps YUYV (asked 1280x720 at 60 fps MJPG)" in caplog.text
    assert src.fps == 15.0
    assert src.read()[0].shape == (240, 320, 3)  # the frame read while opening is not lost
    assert src.read()[0].shape == (240, 320, 3)
    with pytest.raises(SourceError, match="/dev/video0 stopped delivering frames"):
        src.read()  # unplugged mid-session: the capture thread retries


def test_a_device_that_yields_no_frames_is_an_error(monkeypatch):
    fake_device(monkeypatch, frames=0)
    monkeypatch.setattr(capture, "list_video_devices", lambda: ["/dev/video0", "/dev/video1"])
    with pytest.raises(
        SourceError,
        match=r"/dev/video1 opened but yields no frames.*"
        r"/dev/video0, /dev/video1",
    ):
        capture.DeviceSource(parse_source("v4l2:/dev/video1"), first_frame_timeout=0.1)
