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
    on(
        "win32",
        FakeCv2(),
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
    assert out[2].startswith("webcam:2:msmf") and "Media Foundation" in out[2]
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
