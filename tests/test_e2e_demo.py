"""scripts/demo.py headless: daemon and client over loopback, then a video and a contact sheet."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
from e2e_support import ROOT, python_env

from facecast_demo.media import read_frames


def test_headless_demo_writes_video_and_contact_sheet(tmp_path):
    env = python_env()
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    r = subprocess.run(
        [sys.executable, str(ROOT / "scripts/demo.py"), "--seconds", "2", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        env=env,
        cwd=str(ROOT),
        timeout=240,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    assert "daemon: tracker-server serve --source synthetic:demo" in out
    assert "client: animation-client --connect 127.0.0.1:" in out
    sheet_path, video_path = tmp_path / "contact_sheet.png", tmp_path / "demo.avi"
    assert f"contact sheet: {sheet_path}" in out and f"video:         {video_path}" in out
    sheet = cv2.imread(str(sheet_path))
    assert sheet is not None and sheet.shape[1] > 1000 and sheet.shape[0] > 300
    assert sheet.std() > 20  # pictures, not a blank canvas
    frames = read_frames(video_path)
    assert len(frames) >= 10
    # Three panels side by side (performer | cartoon | morph), and the faces move.
    h, w = frames[0].shape[:2]
    assert w > 2.5 * h
    diff = np.abs(frames[-1].astype(int) - frames[0].astype(int)).mean()
    assert diff > 0.5
    # Both processes were stopped cleanly: the client's counters summary is in its log.
    assert "applied" in (tmp_path / "logs" / "client.log").read_text()


def test_ctrl_c_stops_demo_and_both_processes(tmp_path):
    import signal
    import time

    env = python_env()
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    p = subprocess.Popen(
        [sys.executable, str(ROOT / "scripts/demo.py"), "--seconds", "120", "--out", str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        cwd=str(ROOT),
    )
    lines = []
    try:
        for line in p.stdout:
            lines.append(line)
            if "frames are flowing" in line:
                break
        time.sleep(1.0)
        p.send_signal(signal.SIGINT)
        p.wait(30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, "".join(lines)
    logs = tmp_path / "logs"
    daemon_log = (logs / "daemon.log").read_text()
    assert "daemon shutting down" in daemon_log  # stopped, not orphaned
    assert "applied" in (logs / "client.log").read_text()  # its exit summary


def test_webcam_without_a_camera_is_one_line(tmp_path):
    import glob

    import pytest

    if glob.glob("/dev/video*"):
        pytest.skip("this machine has a camera")
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts/demo.py"),
            "--webcam",
            "--headless",
            "--seconds",
            "2",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        env=python_env(),
        cwd=str(ROOT),
        timeout=120,
    )
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert "camera" in r.stderr or "video" in r.stderr


def test_demo_with_a_display_opens_the_client_window_and_the_performer_window(tmp_path):
    import os
    import shutil
    import time

    import pytest

    if shutil.which("Xvfb") is None:
        pytest.skip("Xvfb is not installed")
    num = 150 + os.getpid() % 100
    while os.path.exists(f"/tmp/.X{num}-lock"):  # a display another run is using
        num += 1
    xvfb = subprocess.Popen(
        ["Xvfb", f":{num}", "-screen", "0", "1600x900x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        for _ in range(100):
            if os.path.exists(f"/tmp/.X11-unix/X{num}"):
                break
            time.sleep(0.05)
        env = python_env()
        env["DISPLAY"] = f":{num}"
        env.pop("WAYLAND_DISPLAY", None)
        r = subprocess.run(
            [sys.executable, str(ROOT / "scripts/demo.py"), "--seconds", "4", "--out", str(tmp_path)],
            capture_output=True,
            text=True,
            env=env,
            cwd=str(ROOT),
            timeout=240,
        )
    finally:
        xvfb.terminate()
        xvfb.wait(10)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "close the face window" in r.stdout  # the window path was taken
    assert "--no-window" not in r.stdout
    assert not (tmp_path / "demo.avi").exists()  # nothing rendered offline
    client_log = (tmp_path / "logs" / "client.log").read_text()
    assert "connected to 127.0.0.1" in client_log and "error" not in client_log.lower()
