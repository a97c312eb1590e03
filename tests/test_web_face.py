"""The browser's cartoon is the Python client's: the same vertices, the same picture.

The page's cartoon (web/src/cartoon.js) is derived from the parameters as
animation_client/faces/cartoon.py derives it. Here both make the same frames (three
conformations, the mouth shut and open, head poses) and every vertex of every layer
must agree; then headless chromium draws a frame and the Python client draws it with
OpenGL (offscreen), and the two pictures must match within the anti-aliasing of the
edges. A change to either face that the other does not follow fails here.
"""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import sys

import numpy as np
from web_support import DIST_TEST, ROOT, Browser, need_browser, shot_path

from animation_client.faces.cartoon import CartoonFace, preset
from animation_client.faces.head import HeadMotion


def _frames():
    rng = np.random.default_rng(5)
    out = []
    for k in range(9):
        p = np.full((14, 2), np.nan)
        p[[2, 3, 4, 5, 6, 7, 10, 11, 12, 13]] = rng.uniform(-1, 1, (10, 2)) if k else 0.0
        if k == 4:
            p[13] = (0.0, 0.9)  # the mouth open: teeth and tongue
        if k == 5:
            p[[3, 11]] = np.nan  # missing markers stay neutral
        pose = None
        if k >= 3:
            pose = [
                [float(rng.uniform(-40, 40)), float(rng.uniform(-0.2, 0.2))],
                [float(rng.uniform(-0.4, 0.4)), float(rng.uniform(-0.3, 0.3))],
                [float(rng.uniform(-50, 50)), float(rng.uniform(-30, 30))],
            ]
        out.append((p, pose, ("standard", "narrow", "wide")[k % 3]))
    return out


def _json_params(p):
    return [None if np.isnan(r).all() else [None if np.isnan(x) else float(x) for x in r] for r in p]


def test_every_vertex_of_every_layer_is_the_python_cartoons():
    if shutil.which("node") is None or not (DIST_TEST / "face.mjs").exists():
        need_browser()  # the same set-up builds both: say what is missing
    frames = _frames()
    text = "".join(
        json.dumps({"params": _json_params(p), "pose": pose, "preset": pr}) + "\n" for p, pose, pr in frames
    )
    r = subprocess.run(
        ["node", str(DIST_TEST / "face.mjs")], input=text, capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == len(frames)
    opened = 0
    for (p, pose, pr), line in zip(frames, lines):
        js = json.loads(line)
        face = CartoonFace(preset(pr), rng=np.random.default_rng(0))
        py = face.frame(p, 0.0, HeadMotion().update(pose, 0.0))
        assert [q.name for q in py] == [q["name"] for q in js]
        opened += "teeth" in [q.name for q in py]
        for a, b in zip(py, js):
            assert list(a.colour[:3]) == b["colour"], a.name
            ta, tb = a.triangles.ravel(), np.asarray(b["tris"], float)
            assert ta.shape == tb.shape, a.name
            np.testing.assert_allclose(tb, ta, atol=1e-6, err_msg=f"{pr} {a.name}")
    assert opened >= 1


PY_RENDER = r"""
import json, sys
import numpy as np
import pyglet
pyglet.options["headless"] = True
from animation_client.faces.cartoon import CartoonFace, preset
from animation_client.gl.view import CartoonView, FaceWindow, open_window
f = json.loads(sys.argv[1])
p = np.array([[np.nan, np.nan] if r is None else r for r in f["params"]], float)
win = open_window(512, 512, headless=True)
fw = FaceWindow(win, [CartoonView(CartoonFace(preset("standard"), rng=np.random.default_rng(0)))], 512, overlay=False)
fw.update(p, 0.0, None if f["pose"] is None else np.array(f["pose"]))
fw.draw(None, None, [])
np.save(sys.argv[2], fw.read()[..., :3])
"""


async def test_a_screenshot_of_the_page_matches_the_python_clients_face_for_the_same_frame(tmp_path):
    need_browser()
    p = np.full((14, 2), np.nan)
    p[[2, 3, 4, 5, 6, 7]] = [[0.1, -0.6], [0.0, -0.7], [-0.1, -0.5], [0.1, -0.5], [0.0, -0.7], [-0.1, -0.6]]
    p[[10, 11, 12, 13]] = [[-0.3, -0.5], [0.3, -0.5], [0.0, -0.2], [0.0, 0.8]]  # a smile, the mouth open
    pose = [[6.0, 0.03], [0.05, -0.02], [14.0, -6.0]]
    frame = {"params": _json_params(p), "pose": pose}
    r = subprocess.run(
        [sys.executable, "-c", PY_RENDER, json.dumps(frame), str(tmp_path / "py.npy")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    py = np.load(tmp_path / "py.npy").astype(int)
    from web_support import DIST

    async with Browser() as b:
        page = await b.page(f"file://{DIST / 'index.html'}#noblink")
        await page.evaluate("([p, q]) => facecast.still(p, q)", [frame["params"], pose])
        shot = shot_path("face_match_browser.png")
        url = await page.evaluate("document.querySelector('canvas').toDataURL('image/png')")
        shot.write_bytes(base64.b64decode(url.split(",", 1)[1]))  # the canvas's own pixels
    import cv2

    web = cv2.imread(str(shot))[..., ::-1].astype(int)
    cv2.imwrite(str(shot_path("face_match_python.png")), py[..., ::-1].astype(np.uint8))
    assert web.shape == py.shape == (512, 512, 3)
    d = np.abs(web - py).max(axis=2)
    # Edges differ by their anti-aliasing (Canvas smooths them, the client's GL does not):
    # a pixel-wide band, never a misplaced part.
    far = (d > 48).mean()
    assert far < 0.01, f"{100 * far:.2f} % of the pixels differ by more than 48 levels"
    assert d.mean() < 2.5
    # and the picture is the face: the mouth is open (its interior colour is there in both)
    interior = (np.abs(py - (96, 18, 36)).max(axis=2) < 4).sum()
    assert interior > 200 and (np.abs(web - (96, 18, 36)).max(axis=2) < 4).sum() > 0.8 * interior
