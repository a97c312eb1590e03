"""Drawing the faces: opaque layers go without blending, and that changes no pixel; the morph
face at rest shows its picture texel for texel."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
from client_support import ROOT

from animation_client.faces.texture import opaque_triangles


def test_opaque_triangles_are_those_clear_of_transparency_by_the_margin():
    tex = np.full((40, 40, 4), 255, np.uint8)
    tex[20, 30, 3] = 0  # one clear texel at (x 30, y 20)
    # three triangles, texel boxes: far from it, 1 texel from it, over it
    uv = np.array([[2, 2], [10, 2], [2, 10], [31, 21], [38, 21], [31, 28], [28, 18], [33, 18], [28, 23]]) / 40
    tri = np.arange(9).reshape(3, 3)
    assert opaque_triangles(tex, uv, tri, margin=2).tolist() == [True, False, False]
    assert opaque_triangles(tex, uv, tri, margin=0).tolist() == [True, True, False]
    tex[..., 3] = 255
    assert opaque_triangles(tex, uv, tri).all()


CHILD = r"""
import sys
import numpy as np
import pyglet
pyglet.options["headless"] = True
from animation_client.app import CANVAS, load_morph
from animation_client.faces.cartoon import CartoonFace, preset
from animation_client.faces.morph_face import MorphFace
from animation_client.gl.view import CartoonView, FaceWindow, MorphView, open_window
from animation_client.playback.timeline import neutral_params, pose_rows

texture, conf = load_morph()
win = open_window(256, 128, headless=True)
views = [CartoonView(CartoonFace(preset("standard"), rng=np.random.default_rng(0))),
         MorphView(MorphFace(conf, cells=40, canvas=CANVAS), texture, CANVAS)]
fw = FaceWindow(win, views, 128, overlay=True)
p = neutral_params()
p[13] = (0.1, 0.9)  # the jaw open: the mouth's inside drawn over the parted slit
p[[2, 3, 4, 5, 6, 7], 1] = -0.5
fw.update(p, 0.0, pose_rows(8.0, 1.04, 0.05, -0.03, 15.0, -8.0))

def frame():
    fw.draw(None, None, ["latency 12 ms"])  # the overlay's translucent backing too
    return fw.read()

split = frame()
from pyglet import gl
gl.glDisable = lambda cap: None  # blend everything, as before the split
blended = frame()
d = np.abs(split.astype(int) - blended.astype(int))
print(d.max(), (d > 0).sum(), int(views[1].grid.n_opaque), int(views[1].grid.n_indices))
"""


def test_drawing_opaque_layers_unblended_changes_no_pixel():
    r = subprocess.run([sys.executable, "-c", CHILD], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    most, differing, n_opaque, n_indices = map(int, r.stdout.split())
    # The painted face is opaque all over (its lips meet along a painted line): its whole
    # mesh is drawn unblended, and so are the cartoon's backdrop and the eyes' patches.
    assert 0 < n_opaque <= n_indices
    assert most == 0 and differing == 0


REST = r"""
import numpy as np
import pyglet
pyglet.options["headless"] = True
from animation_client.faces.eyes import EyeDriver
from animation_client.faces.morph_face import MorphFace
from animation_client.faces.points import load_points
from animation_client.faces.texture import load_texture
from animation_client.gl.view import FaceWindow, MorphView, open_window
from animation_client.playback.timeline import neutral_params

texture, conf = load_texture(None), load_points(None)
win = open_window(512, 512, headless=True)
view = MorphView(MorphFace(conf, cells=40, canvas=512.0), texture, 512.0, eyes=EyeDriver(np.random.default_rng(0)))
fw = FaceWindow(win, [view], 512, overlay=False)
fw.update(neutral_params(), 0.0, None, np.array([[0.8, 0.8], [0.0, 0.0], [0.0, 0.0]]))
fw.draw(None, None, [])
np.save(__import__("sys").argv[1], np.stack([fw.read()[..., :3], texture[..., :3]]))
for r in view.face.eye_regions:
    print(*r.centre, *r.radii)
"""


def test_the_morph_face_at_rest_shows_its_picture_texel_for_texel(tmp_path):
    """A 512 px picture on a 512 px panel, neutral and still: every pixel is its texel (the
    texture's upload, channel order and sampling), but for the eyes' own patches."""
    out = tmp_path / "rest.npy"
    r = subprocess.run(
        [sys.executable, "-c", REST, str(out)], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    shown, picture = np.load(out).astype(int)
    keep = np.ones(shown.shape[:2], bool)
    for line in r.stdout.split("\n"):
        if line.strip():
            cx, cy, rx, ry = map(float, line.split())
            keep[int(cy - 2 * ry) : int(cy + 2 * ry) + 1, int(cx - 2 * rx) : int(cx + 2 * rx) + 1] = False
    assert keep.mean() > 0.9
    assert np.abs(shown - picture)[keep].max() == 0
    # (the picture's red and blue differ: the comparison would see them swapped)
    assert np.abs(shown - picture[..., ::-1])[keep].max() > 50
