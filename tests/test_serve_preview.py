"""``serve --preview``: the daemon's newest frame in a window (or offscreen), R, and a daemon
that keeps serving at its frame rate while the preview draws."""

from __future__ import annotations

import asyncio
import time

import cv2
import numpy as np
import pytest
from daemon_support import TestClient, make_daemon
from e2e_procs import start_daemon
from xvfb_support import virtual_display

import protocol
from tracker_server.cli.serve_preview import DaemonFeed
from tracker_server.cli.tracker_view import STATUS_BGR

FPS = 30.0
# The daemon keeps serving near its frame rate while the preview draws; 0.6 of it, because on
# a loaded 2-core machine the preview's software rendering takes its share of the cores.
MIN_RATE = 0.6 * FPS


async def frames_per_second(port: int, seconds: float) -> float:
    """Frames a subscribed client receives per second, over ``seconds``."""
    c = await TestClient().connect(("127.0.0.1", port))
    assert isinstance(await c.handshake(), protocol.Welcome)
    await c.expect(protocol.CalibrationPacket, timeout=20)
    await c.subscribe()
    await c.wait_frames(3, timeout=10)
    n0, t0 = len(c.frames), time.monotonic()
    await asyncio.sleep(seconds)
    rate = (len(c.frames) - n0) / (time.monotonic() - t0)
    await c.close()
    return rate


def check_picture(path) -> None:
    """A preview picture: the camera image under a status band that says "tracking" (or
    "calibrated": a preview that drew its first frame as the daemon calibrated on it)."""
    pic = cv2.imread(str(path))
    assert pic is not None and pic.shape == (480, 640, 3)
    band = pic[:24]
    # the status line's text, in the colour of the state it names
    assert max(np.all(band == STATUS_BGR[s], axis=2).sum() for s in ("tracked", "calibrated")) > 20
    face = pic[120:360, 220:420]
    assert face.std() > 20  # the performer's face, not a blank frame


def serve_with_preview(tmp_path, *extra):
    shots = tmp_path / "shots"
    shots.mkdir()
    d, port = start_daemon(
        tmp_path,
        "--preview",
        "--screenshot-dir",
        str(shots),
        "--screenshot-every",
        "20",
        "--fps",
        str(FPS),
        *extra,
        source="synthetic:calm",
    )
    return d, port, shots


def test_offscreen_preview_draws_while_the_daemon_serves_at_its_frame_rate(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    d, port, shots = serve_with_preview(tmp_path)
    try:
        rate = asyncio.run(frames_per_second(port, 1.5))
    finally:
        rc = d.stop(timeout=15)  # SIGINT, as a user's Ctrl+C
    log = d.log_text()
    assert rc == 0 and "Traceback" not in log, log
    assert "drawn offscreen" in log and "daemon shutting down" in log
    assert rate > MIN_RATE, f"{rate:.1f} frames/s with the preview drawing; {log}"
    pictures = sorted(shots.iterdir())
    assert pictures, log
    check_picture(pictures[-1])


@pytest.mark.slow
def test_a_preview_window_under_xvfb_and_sigterm_stops_the_daemon(tmp_path, monkeypatch):
    with virtual_display() as env:
        monkeypatch.setenv("DISPLAY", env["DISPLAY"])
        d, port, shots = serve_with_preview(tmp_path)
        try:
            rate = asyncio.run(frames_per_second(port, 1.0))
        finally:
            d.p.terminate()
            rc = d.stop(timeout=15)
    log = d.log_text()
    assert rc == 0 and "Traceback" not in log and "drawn offscreen" not in log, log
    assert rate > MIN_RATE, f"{rate:.1f} frames/s with the preview drawing; {log}"
    check_picture(sorted(shots.iterdir())[-1])


@pytest.mark.asyncio
async def test_r_in_the_preview_counts_down_and_gives_clients_a_new_epoch():
    d = make_daemon(recalibrate_countdown_s=0.3)
    feed = DaemonFeed(d)
    await d.start()
    try:
        c = await TestClient().connect(d.tcp_address)
        await c.handshake()
        assert (await c.expect(protocol.CalibrationPacket)).epoch == 0
        await asyncio.sleep(0.1)
        feed.press_recalibrate(0.0)  # what the window's R key calls
        texts = set()
        end = time.monotonic() + 3
        while time.monotonic() < end and not c.calibrations[1:]:
            item = feed.view.take()
            if item is not None:
                texts.add(item.countdown)
            await asyncio.sleep(0.02)
        assert [cal.epoch for cal in c.calibrations] == [0, 1]
        assert "hold a relaxed face, looking at the camera: 1" in texts
        assert feed.view.put_count > 10 and not feed.ended
        await c.close()
    finally:
        await d.close()
