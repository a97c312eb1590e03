"""Windows and macOS code paths, run here with stand-ins: capture backends, camera lists, the event loop, Ctrl+C.

OpenCV is replaced by a fake module whose cameras open only on the backends
a test allows, and the platform by a patched ``capture_backend.current_platform``.
"""

from __future__ import annotations

import asyncio
import signal
import sys
import types

import numpy as np
import pytest
from daemon_support import make_daemon

import tracker_server.capture.frames  # noqa: F401 - binds the real OpenCV before a stand-in replaces it
from tracker_server.capture import backend as capture_backend
from tracker_server.capture import sources as capture
from tracker_server.capture.sources import SourceError, parse_source
from tracker_server.cli import cameras as cameras_command
from tracker_server.cli import serve as serve_command


class FakeCv2(types.ModuleType):
    CAP_ANY, CAP_V4L2, CAP_DSHOW, CAP_AVFOUNDATION, CAP_MSMF = 0, 200, 700, 1200, 1400
    CAP_PROP_FRAME_WIDTH, CAP_PROP_FRAME_HEIGHT, CAP_PROP_FPS, CAP_PROP_FOURCC = 3, 4, 5, 6
    CAP_PROP_CONVERT_RGB = 16

    def __init__(self, works=(), cameras=()):
        super().__init__("cv2")
        self.works = set(works)  # (index, api) pairs that open
        self.opened = []  # every (target, api) tried

        fake = self

        class VideoCapture:
            def __init__(self, target, api=0):
                fake.opened.append((target, api))
                self.ok = (target, api) in fake.works
                self.props = {3: 640.0, 4: 480.0, 5: 30.0, 6: 0.0}

            def isOpened(self):
                return self.ok

            def release(self):
                self.ok = False

            def set(self, prop, value):
                self.props[prop] = float(value)
                return True

            def get(self, prop):
                return self.props.get(prop, 0.0)

            def read(self):
                return self.ok, np.zeros((480, 640, 3), np.uint8) if self.ok else None

        self.VideoCapture = VideoCapture

    @staticmethod
    def VideoWriter_fourcc(*chars):
        return sum(ord(c) << (8 * i) for i, c in enumerate(chars))


def fake_enumerator(by_api):
    """cv2_enumerate_cameras.enumerate_cameras stand-in: {api: [(index, name)]}."""

    def enumerate_cameras(api):
        return [
            types.SimpleNamespace(index=i, name=n, path="", vid=0, pid=0, backend=api)
            for i, n in by_api.get(api, [])
        ]

    return enumerate_cameras


@pytest.fixture
def on(monkeypatch):
    def set_platform(name, cv2=None, cameras=None):
        monkeypatch.setattr(capture_backend, "current_platform", lambda: name)
        if cv2 is not None:
            monkeypatch.setitem(sys.modules, "cv2", cv2)
        mod = types.ModuleType("cv2_enumerate_cameras")
        mod.enumerate_cameras = fake_enumerator(cameras or {})
        monkeypatch.setitem(sys.modules, "cv2_enumerate_cameras", mod)

    return set_platform


def test_windows_tries_directshow_then_media_foundation(on):
    cv2 = FakeCv2(works={(0, FakeCv2.CAP_MSMF)})
    on("win32", cv2)
    src = capture.DeviceSource(parse_source("webcam:0"))
    try:
        assert cv2.opened == [(0, FakeCv2.CAP_DSHOW), (0, FakeCv2.CAP_MSMF)]
        assert "Media Foundation" in src.description and "/dev/video" not in src.description
        img, _ = src.read()
        assert img.shape == (480, 640, 3)
    finally:
        src.close()
    cv2.opened.clear()
    cv2.works = {(0, FakeCv2.CAP_DSHOW)}
    capture.DeviceSource(parse_source("webcam:0")).close()
    assert cv2.opened == [(0, FakeCv2.CAP_DSHOW)]  # DirectShow first, and enough


def test_a_named_backend_is_the_only_one_tried(on):
    cv2 = FakeCv2(works={(1, FakeCv2.CAP_MSMF), (1, FakeCv2.CAP_DSHOW)})
    on("win32", cv2)
    capture.DeviceSource(parse_source("webcam:1:msmf")).close()
    assert cv2.opened == [(1, FakeCv2.CAP_MSMF)]


def test_macos_uses_avfoundation_and_names_the_camera_permission(on):
    cv2 = FakeCv2(works={(0, FakeCv2.CAP_AVFOUNDATION)})
    on("darwin", cv2)
    capture.DeviceSource(parse_source("webcam:0")).close()
    assert cv2.opened == [(0, FakeCv2.CAP_AVFOUNDATION)]
    cv2.works = set()
    with pytest.raises(
        SourceError,
        match=r"tried AVFoundation; macOS asks once per app for camera "
        r"access.*Privacy & Security > Camera",
    ):
        capture.DeviceSource(parse_source("webcam:0"))


def test_a_camera_that_opens_nowhere_names_the_backends_tried_and_the_cameras_present(on):
    cv2 = FakeCv2(works=())
    on("win32", cv2, cameras={FakeCv2.CAP_DSHOW: [(0, "Integrated Camera"), (1, "USB Video")]})
    with pytest.raises(SourceError) as e:
        capture.DeviceSource(parse_source("webcam:3"))
    msg = str(e.value)
    assert "could not open video device camera 3: it is busy" in msg
    assert "(tried DirectShow, Media Foundation; on Windows check Settings > Privacy" in msg
    assert "webcam:0 (Integrated Camera), webcam:1 (USB Video)" in msg
    assert "/dev/video" not in msg and "\n" not in msg


def test_linux_keeps_v4l2_and_its_device_check(on):
    cv2 = FakeCv2(works={(0, FakeCv2.CAP_V4L2)})
    on("linux", cv2)
    import os

    if os.path.exists("/dev/video0"):
        pytest.skip("this machine has a camera")
    with pytest.raises(SourceError, match="/dev/video0 does not exist"):
        capture.DeviceSource(parse_source("webcam:0"))
    assert cv2.opened == []


@pytest.mark.parametrize(
    "text, msg",
    [
        ("webcam:", "unknown source"),
        ("webcam:x", "webcam:N"),
        ("webcam:0:quicktime", "unknown capture backend"),
    ],
)
def test_bad_webcam_specs_are_one_line_errors(text, msg):
    with pytest.raises(SourceError, match=msg):
        parse_source(text)


def test_camera_list_per_platform_and_the_cameras_command(on, capsys):
    # Webcams 0 and 2 open (through their own backends) and report their current mode; 1 is busy.
    cv2 = FakeCv2(works={(0, FakeCv2.CAP_DSHOW), (2, FakeCv2.CAP_MSMF)})
    on(
        "win32",
        cv2,
        cameras={
            FakeCv2.CAP_DSHOW: [(0, "Integrated Camera"), (1, "USB Video")],
            FakeCv2.CAP_MSMF: [(0, "Integrated Camera"), (2, "Depth Cam")],
        },
    )
    cams = capture_backend.list_cameras()
    assert [c["source"] for c in cams] == ["webcam:0", "webcam:1", "webcam:2:msmf"]
    assert cameras_command.run(types.SimpleNamespace(json=False)) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["webcam:0", "Integrated", "Camera", "(DirectShow)"]
    assert out[1] == (
        "  current mode: 640x480 @ 30 fps (the mode it opens in; the sizes and rates a camera "
        "offers are listed on Linux only)"
    )
    assert (
        out[3].startswith("  (modes unknown: ") and "camera 1 did not open (tried DirectShow, Media" in out[3]
    )
    assert out[4].startswith("webcam:2:msmf") and "Media Foundation" in out[4]
    assert out[5].startswith("  current mode: 640x480 @ 30 fps") and len(out) == 6  # no mark, no legend
    assert (2, FakeCv2.CAP_DSHOW) not in cv2.opened  # webcam:2:msmf is asked through its own backend
    on("darwin", FakeCv2(), cameras={FakeCv2.CAP_AVFOUNDATION: [(0, "FaceTime HD Camera")]})
    assert capture_backend.list_cameras() == [
        {"index": 0, "name": "FaceTime HD Camera", "api": "AVFoundation", "source": "webcam:0"}
    ]
    on("win32", FakeCv2(), cameras={})
    assert cameras_command.run(types.SimpleNamespace(json=False)) == 1
    assert "no cameras found through DirectShow, Media Foundation" in capsys.readouterr().err


def test_platform_backend_table():
    assert capture_backend.platform_apis("linux") == ("v4l2",)
    assert capture_backend.platform_apis("win32") == ("dshow", "msmf")
    assert capture_backend.platform_apis("darwin") == ("avfoundation",)
    assert capture_backend.platform_apis("freebsd14") == ("any",)


def test_windows_event_loop_serves_the_daemon_and_ctrl_c_stops_it(monkeypatch):
    # Windows loops cannot take signal handlers: NotImplementedError, as on Windows.
    def refuse(*a, **k):
        raise NotImplementedError

    monkeypatch.setattr(asyncio.SelectorEventLoop, "add_signal_handler", refuse)
    daemon = make_daemon(fps=60.0)
    seen = {}

    async def main():
        loop = asyncio.get_running_loop()
        seen["loop"] = type(loop)
        # Ctrl+C half a second in, delivered as Windows delivers it: to the Python handler.
        loop.call_later(0.5, signal.raise_signal, signal.SIGINT)
        return await serve_command.serve(daemon)

    before = signal.getsignal(signal.SIGINT)
    rc = serve_command.run_loop(main(), platform="win32")
    assert rc == 0 and issubclass(seen["loop"], asyncio.SelectorEventLoop)
    assert daemon.state == "closed" and daemon.processed > 5  # the UDP reader and frames worked
    assert signal.getsignal(signal.SIGINT) is before  # the handler is put back


def test_stop_signal_fallback_outside_the_main_thread_installs_nothing():
    import threading

    out = {}

    def run():
        loop = asyncio.new_event_loop()
        try:
            restore = serve_command.install_stop_signals(loop, lambda: None)
            restore()
            out["ok"] = True
        finally:
            loop.close()

    t = threading.Thread(target=run)
    t.start()
    t.join(5)
    assert out == {"ok": True}


def test_the_key_file_hint_works_without_bash(tmp_path):
    from tracker_server.cli import UserError

    with pytest.raises(UserError) as e:
        serve_command.read_psk(tmp_path / "missing")
    assert "/dev/urandom" not in str(e.value) and "secrets.token_urlsafe" in str(e.value)


CAMS = [
    {"index": 0, "name": "Integrated Camera", "api": "DirectShow", "source": "webcam:0"},
    {"index": 1, "name": "USB Video", "api": "DirectShow", "source": "webcam:1"},
    {"index": 2, "name": "USB Video HD", "api": "Media Foundation", "source": "webcam:2:msmf"},
]


def test_a_camera_is_found_by_its_name():
    assert capture_backend.find_camera("integrated", CAMS) == "webcam:0"
    assert capture_backend.find_camera("usb video", CAMS) == "webcam:1"  # the exact name wins
    assert capture_backend.find_camera("HD", CAMS) == "webcam:2:msmf"
    with pytest.raises(ValueError, match="no camera has that name .*webcam:1 USB Video"):
        capture_backend.find_camera("Logitech", CAMS)
    with pytest.raises(ValueError, match="2 cameras match"):
        capture_backend.find_camera("usb", CAMS)
    with pytest.raises(ValueError, match="none found"):
        capture_backend.find_camera("any", [])


def test_webcam_name_sources_resolve_through_the_camera_list(monkeypatch):
    monkeypatch.setattr(capture_backend, "list_cameras", lambda *a, **k: CAMS)
    assert parse_source("webcam:Integrated Camera") == capture.SourceSpec("webcam", "0")
    assert parse_source("webcam:USB Video HD") == capture.SourceSpec("webcam", "2:msmf")
    with pytest.raises(SourceError, match="no camera has that name"):
        parse_source("webcam:Logitech")
    assert parse_source("webcam:1") == capture.SourceSpec("webcam", "1")  # numbers as before


MJPG, YUYV = (int.from_bytes(t, "little") for t in (b"MJPG", b"YUYV"))


@pytest.fixture
def fake_linuxpy(monkeypatch):
    """Stands in for linuxpy.video.device: ``{node: {fourcc: {(w, h): [fps]}}}`` or an exception."""
    import enum
    from fractions import Fraction

    def install(devices):
        kinds = enum.Enum("Kinds", "DISCRETE CONTINUOUS STEPWISE")
        ns = types.SimpleNamespace

        class Info:
            def __init__(self, formats):
                self.formats = formats

            def buffer_formats(self, buffer_type):
                assert buffer_type == "capture"
                return [ns(pixel_format=f, description="") for f in self.formats]

            def format_frame_sizes(self, fmt):
                return [ns(type=kinds.DISCRETE, info=ns(width=w, height=h)) for w, h in self.formats[fmt]]

            def fps_intervals(self, fmt, w, h):
                return [
                    ns(type=kinds.DISCRETE, min_fps=Fraction(r), max_fps=Fraction(r))
                    for r in self.formats[fmt][(w, h)]
                ]

        class Device:
            def __init__(self, node):
                self.node = node

            def __enter__(self):
                found = devices.get(self.node, FileNotFoundError(2, "No such file or directory"))
                if isinstance(found, Exception):
                    raise found
                self.info = Info(found)
                return self

            def __exit__(self, *exc):
                return False

        device = types.ModuleType("linuxpy.video.device")
        device.Device, device.FrameSizeType, device.FrameIntervalType = Device, kinds, kinds
        device.BufferType = ns(VIDEO_CAPTURE="capture")
        video = types.ModuleType("linuxpy.video")
        video.device = device
        for name, mod in (("linuxpy", types.ModuleType("linuxpy")), ("linuxpy.video", video)):
            monkeypatch.setitem(sys.modules, name, mod)
        monkeypatch.setitem(sys.modules, "linuxpy.video.device", device)

    return install


def test_linux_cameras_list_their_modes_grouped_and_the_one_serve_gets(on, fake_linuxpy, capsys):
    import errno
    import json

    cv2 = FakeCv2(works={(2, FakeCv2.CAP_V4L2)})
    on(
        "linux",
        cv2,
        cameras={
            FakeCv2.CAP_V4L2: [
                (0, "Integrated Camera"),
                (1, "Integrated Camera"),
                (2, "Capture"),
                (3, "Locked"),
            ]
        },
    )
    fake_linuxpy(
        {
            "/dev/video0": {
                MJPG: {(640, 480): [30, 60], (1920, 1080): [30], (1280, 720): [30]},
                YUYV: {(640, 480): ["30000/1001"], (1280, 720): [10]},
            },
            "/dev/video1": {},  # the camera's metadata node
            "/dev/video2": OSError(errno.EBUSY, "Device or resource busy"),
            "/dev/video3": PermissionError(errno.EACCES, "Permission denied"),
        }
    )
    assert cameras_command.run(types.SimpleNamespace(json=False)) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[:3] == [
        "webcam:0  Integrated Camera (V4L2)",
        "  MJPG 1920x1080 1280x720 @ 30 fps; 640x480* @ 30, 60 fps",
        "  YUYV 1280x720 @ 10 fps; 640x480 @ 29.97 fps",
    ]
    assert out[4].startswith("  (modes unknown: /dev/video1 offers no video capture formats")
    assert out[6] == (
        "  current mode: 640x480 @ 30 fps (the mode it opens in; /dev/video2 could not be asked "
        "for its modes: Device or resource busy)"
    )
    assert out[8].startswith(
        "  (modes unknown: /dev/video3 could not be asked for its modes: Permission denied (add"
    )
    assert "camera 3 did not open (tried V4L2)" in out[8]
    assert out[9].startswith(
        "* the mode tracker-server serve opens with its defaults (MJPG near 640x480 at 30 fps"
    )

    assert cameras_command.run(types.SimpleNamespace(json=True)) == 0
    cams = json.loads(capsys.readouterr().out)
    assert {"index", "name", "api", "source", "modes"} <= set(cams[0])
    assert cams[0]["modes_kind"] == "offered" and len(cams[0]["modes"]) == 5
    assert {"format": "YUYV", "width": 640, "height": 480, "fps": [29.97]} in cams[0]["modes"]
    assert {"format": "MJPG", "width": 640, "height": 480, "fps": [30, 60]} in cams[0]["modes"]
    assert cams[0]["tracking_mode"] == {"format": "MJPG", "width": 640, "height": 480, "fps": 30}
    assert [c["modes_kind"] for c in cams[1:]] == ["unknown", "current", "unknown"]
    assert cams[2]["modes"] == [{"format": None, "width": 640, "height": 480, "fps": [30]}]
    assert cams[2]["tracking_mode"] is None and "busy" in cams[2]["modes_note"]


def test_without_linuxpy_a_linux_camera_says_its_current_mode(on, monkeypatch):
    on("linux", FakeCv2(works={(0, FakeCv2.CAP_V4L2)}))
    monkeypatch.setitem(sys.modules, "linuxpy", None)  # import fails as when it is not installed
    got = capture_backend.camera_modes({"index": 0, "name": "Cam", "api": "V4L2", "source": "webcam:0"})
    assert got["modes_kind"] == "current" and got["modes"][0]["width"] == 640
    assert "linuxpy is not installed" in got["modes_note"]


def test_the_mode_serve_gets_is_the_drivers_nearest():
    def modes(fmt, *sizes):
        return [{"format": fmt, "width": w, "height": h, "fps": [15, 30]} for w, h in sizes]

    pick = capture_backend.tracking_mode
    # Nearest size by the area the two rectangles do not share (as UVC drivers choose).
    assert pick(modes("MJPG", (1280, 720), (320, 240))) == {
        "format": "MJPG",
        "width": 320,
        "height": 240,
        "fps": 30,
    }
    assert pick(modes("MJPG", (1280, 720), (320, 240)), size=(1280, 720), fps=25)["fps"] == 30
    both = modes("YUYV", (640, 480)) + modes("MJPG", (1920, 1080))
    assert pick(both)["format"] == "MJPG"
    assert pick(both, mjpg=False)["format"] == "YUYV"  # what OpenCV opens without the MJPG request
    assert pick(modes("H264", (640, 480))) is None  # nothing the tracker reads directly


def test_the_marked_mode_is_what_serve_asks_for_by_default():
    import argparse

    p = argparse.ArgumentParser()
    serve_command.add_arguments(p)
    args = p.parse_args([])
    assert serve_command.parse_size(args.size) == cameras_command.SERVE_SIZE
    assert (args.fps, not args.no_mjpg) == (cameras_command.SERVE_FPS, cameras_command.SERVE_MJPG)
