"""A whole room on screen: two performers in a real window (Xvfb), the overlay on, off and toggled,
offscreen with the overlay, every performer named, the grid fitted to the screen."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from nats_support import NatsServer
from room_support import publishing_daemon, stop_daemon
from xvfb_support import virtual_display

from animation_client.gl.layout import Layout, plan_layout

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
KEY = b"room key"

# Steps a real client window (not offscreen) on the room: frames with the overlay as the
# options say, then O pressed, more frames, O again; a screenshot after each phase.
CHILD = r"""
import json, sys
from pyglet.window import key
from animation_client import app
from animation_client.cli import parse_options
from animation_client.playback.decoder import Decoder

url, keyfile, out = sys.argv[1], sys.argv[2], sys.argv[3]
extra = sys.argv[4:]
options = parse_options(["--connect", url, "--psk-file", keyfile, "--size", "128", "--grid", "12",
                         "--performers", "2", *extra])
said = []
psk = app.read_psk(keyfile)
source = app.make_source(options, psk)
from animation_client.composition import room_stage
stage = room_stage(source, options, psk, None, said.append, said.append)
win = app.open_faces_window(options, stage, app.load_morph(), say_warn=said.append, say_info=said.append)
import time, cv2
result = {"overlay0": win.faces.overlay, "size": [win.width, win.height]}
def run(n):
    for _ in range(n):
        win.update(1 / 60)
        win.render_frame(1 / 60)
        win.dispatch_events()
        time.sleep(1 / 60)
t0 = time.monotonic()
while not all(stage.players) and time.monotonic() - t0 < 20:
    run(5)
run(20)
cv2.imwrite(out + "_a.png", cv2.cvtColor(win.faces.read(), cv2.COLOR_RGBA2BGR))
win.on_key_press(key.O, 0)
result["overlay1"] = win.faces.overlay
run(20)
cv2.imwrite(out + "_b.png", cv2.cvtColor(win.faces.read(), cv2.COLOR_RGBA2BGR))
win.on_key_press(key.O, 0)
win.on_key_press(key.R, 0)
run(5)
result["names"] = list(stage.names)
from animation_client.playback.overlay import overlay_lines
result["lines"] = overlay_lines(stage, None, 60.0)
result["applied"] = [p.decoder.applied for p in stage.players if p is not None]
result["said"] = said
win.close()
source.close()
print(json.dumps(result))
"""


def text_pixels(img: np.ndarray, box) -> int:
    x0, y0, x1, y1 = box
    patch = img[y0:y1, x0:x1].astype(int)
    return int((patch.min(axis=2) > 200).sum())


async def _with_two_performers(fn):
    with NatsServer().start() as srv:
        a = await publishing_daemon(srv.url, performer="alice", psk=KEY)
        b = await publishing_daemon(srv.url, performer="bob", psk=KEY)
        try:
            return await fn(srv.url)
        finally:
            await stop_daemon(a)
            await stop_daemon(b)


async def _child(env, *args, timeout=90):
    proc = await asyncio.create_subprocess_exec(
        *args, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    out, err = await asyncio.wait_for(proc.communicate(), timeout)
    return proc.returncode, out.decode(), err.decode()


@pytest.mark.asyncio
@pytest.mark.parametrize("overlay", ["--overlay", "--no-overlay"])
async def test_a_room_in_a_window_with_the_overlay_toggled(tmp_path, overlay):
    (tmp_path / "key").write_bytes(KEY)
    shot = str(tmp_path / "room")

    async def play(url):
        with virtual_display("1280x720x24") as env:
            return await _child(
                env, sys.executable, "-c", CHILD, f"{url}/show", str(tmp_path / "key"), shot, overlay
            )

    rc, out, err = await _with_two_performers(play)
    assert rc == 0, err
    assert "Traceback" not in err
    res = json.loads(out.strip().splitlines()[-1])
    assert res["overlay0"] is (overlay == "--overlay") and res["overlay1"] is (overlay != "--overlay")
    assert sorted(res["names"]) == ["alice", "bob"] and all(n > 10 for n in res["applied"])
    assert any("press R in their own preview" in s for s in res["said"])
    # The overlay: the broker and room on the room's line, each performer's session on its own.
    lines = res["lines"]
    assert lines[0].startswith("room: connected to nats://") and "/show" in lines[0], lines
    for name in ("alice", "bob"):
        assert any(ln.strip().startswith(f"performer {name}: session ") for ln in lines), lines
    # Two performers of two faces at 128 px fit a 1280 px screen side by side.
    assert res["size"] == [4 * 128, 128]
    a, b = cv2.imread(shot + "_a.png"), cv2.imread(shot + "_b.png")
    assert a.shape[:2] == (128, 512)
    # Each performer's block is named in its top left corner.
    for x0 in (0, 256):
        assert text_pixels(a, (x0, 0, x0 + 90, 24)) > 15, x0
    # O toggled the overlay: its backing darkens the bottom left corner of the one shown with it.
    with_overlay, without = (a, b) if overlay == "--overlay" else (b, a)
    corner = (slice(100, 124), slice(4, 60))
    assert with_overlay[corner].mean() < 0.6 * without[corner].mean()
    assert (np.abs(a.astype(int) - b.astype(int)).max(axis=2) > 40).sum() > 500


@pytest.mark.asyncio
async def test_a_room_from_the_command_line_in_a_window_and_offscreen(tmp_path):
    (tmp_path / "key").write_bytes(KEY)

    async def play(url):
        base = [
            str(BIN / "animation-client"),
            "--connect",
            f"{url}/show",
            "--psk-file",
            str(tmp_path / "key"),
        ]
        base += ["--grid", "12", "--performers", "2"]
        with virtual_display("1024x600x24") as env:
            # A window (overlay on by default) sized for a small screen: a grid, scaled.
            win = await _child(env, *base, "--size", "512", "--frames", "40")
        head = await _child(
            None,
            *base,
            "--size",
            "96",
            "--headless",
            "--overlay",
            "--frames",
            "60",
            "--screenshot-dir",
            str(tmp_path / "not" / "there" / "yet"),
            "--screenshot-every",
            "59",
        )
        return win, head

    (rc_w, _, err_w), (rc_h, _, err_h) = await _with_two_performers(play)
    assert rc_w == 0 and "Traceback" not in err_w, err_w
    assert "to fit 2 x 2 faces on the screen" in err_w
    assert rc_h == 0 and "Traceback" not in err_h, err_h
    img = cv2.imread(str(tmp_path / "not" / "there" / "yet" / "frame_00059.png"))
    assert img.shape[:2] == (96, 4 * 96)


def test_layouts_fit_the_screen_as_a_grid_of_performers():
    one = plan_layout(1, 2, 512, (1920, 1080))
    assert (one.width, one.height) == (1024, 512)
    two = plan_layout(2, 2, 512, (1920, 1080))
    assert two.width <= 1920 * 0.96 and two.height <= 1080 * 0.9 and (two.columns, two.rows) == (1, 2)
    assert two.size == int(1080 * 0.9) // 2  # scaled to fit, as large as it can be
    small = plan_layout(2, 2, 96, (1920, 1080))
    assert (small.columns, small.rows, small.size) == (2, 1, 96)  # a row when it fits
    eight = plan_layout(8, 2, 512, (1920, 1080))
    assert eight.width <= 1843 and eight.height <= 972 and eight.columns * eight.rows >= 8
    assert eight.size >= 200  # not 8 x 2 faces squeezed into one row
    lay = Layout(100, 2, places=3, columns=2, rows=2)
    assert lay.cell(0) == (0, 0) and lay.cell(3) == (300, 0) and lay.cell(4) == (0, 100)
    assert lay.at(310, 50)[0] == 3 and lay.at(250, 150) is None  # the fourth block is empty
    with pytest.raises(ValueError):
        plan_layout(0, 2, 512)
