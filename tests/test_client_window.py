"""The client window's handlers: the keys and the point editor, on an offscreen window.

The window runs in a child process: pyglet's headless choice is made once per
process, before its window module is imported.
"""

from __future__ import annotations

import json
import subprocess
import sys

from client_support import ROOT, jaw, neutral_params, write_stream

CHILD = r"""
import json, sys
import pyglet
pyglet.options["headless"] = True
from pyglet.window import key, mouse

from animation_client import app
from animation_client.cli import parse_options
from animation_client.playback.decoder import Decoder
from animation_client.playback.player import Player
from animation_client.playback.timeline import Playback

stream, points = sys.argv[1], sys.argv[2]
options = parse_options(["--stream", stream, "--headless", "--fast", "--size", "96",
                         "--points", points, "--edit-points"])
said = []
texture, conf = app.load_morph(None, points, True)
player = Player(app.make_source(options, None), Decoder(), Playback(options.playback.config()),
                warn=said.append, info=said.append)
specs = app._face_specs(options, player, (texture, conf))
from animation_client.gl.view import open_window
win = open_window(96 * len(specs), 96, True, window_class=app._client_window_class,
                  player=player, views=app._make_views(specs), options=options,
                  should_stop=lambda: False, warn=said.append, info=said.append, canvas=app.CANVAS)
out = {"overlay0": win.faces.overlay}
win.update(1 / 60)
win.render_frame(1 / 60)
win.on_key_press(key.O, 0)
out["overlay1"] = win.faces.overlay
mv = win.morph_view
out["edit0"] = mv.edit
win.on_key_press(key.E, 0)
out["edit1"] = mv.edit
sel = mv.editor.selected
win.on_key_press(key.TAB, 0)
out["tab_moved"] = mv.editor.selected != sel
x, y = mv.face.to_canvas(mv.editor.points[0]) * 96 / mv.canvas
win.on_mouse_press(96 + x, 96 - y, mouse.LEFT, 0)
out["clicked"] = mv.editor.selected
old_face = mv.face
win.on_key_press(key.S, 0)
out["rebuilt"] = mv.face is not old_face
win.on_key_press(key.R, 0)
out["said"] = said
out["frames"] = win.frames
win.close()
print(json.dumps(out))
"""


def _child_result(code: str, *args) -> dict:
    """Run a client script in a child process; its last line of output, as JSON."""
    r = subprocess.run(
        [sys.executable, "-c", code, *map(str, args)], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_keys_and_point_editor(tmp_path):
    stream = tmp_path / "s.fcs"
    write_stream(stream, [(0.2, neutral_params()), (0.2, jaw(0.5))])
    points = tmp_path / "points.json"
    out = _child_result(CHILD, stream, points)
    assert out["overlay0"] is False and out["overlay1"] is True  # O, headless: off, then on
    assert out["edit0"] is False and out["edit1"] is True  # E enters edit mode
    assert out["tab_moved"]  # Tab: the next point
    assert out["clicked"] == 0  # a click picks a point
    assert out["rebuilt"] and points.exists()  # S saves and re-morphs
    assert json.loads(points.read_text())  # a points file, not junk
    assert f"saved conformation points to {points}" in out["said"]
    assert any("recalibration needs a live session" in s for s in out["said"])  # R, no daemon
    assert out["frames"] == 1


FIT_CHILD = r"""
import json, sys
import pyglet
pyglet.options["headless"] = True
from animation_client import app
from animation_client.cli import parse_options
from animation_client.input.events import State, TrackerState
from animation_client.playback.decoder import Decoder
from animation_client.playback.player import Player
from animation_client.playback.timeline import Playback

address = "connected to 192.168.100.200:7370, session d51f0c9a77e3b2c4"
reason = ("looking for beads: found 11 of 14 markers; none near your mouth corners: "
          "check the light on the lower face and that both corner beads are on")

class Source:
    live = True
    name = None
    def __init__(self):
        self.events = [State(address), TrackerState("searching", reason)]
    def poll(self, now):
        ev, self.events = self.events, []
        return ev
    def request_status(self):
        pass
    def close(self):
        pass

size = int(sys.argv[1])
options = parse_options(["--stream", "-", "--headless", "--overlay", "--size", str(size)])
player = Player(Source(), Decoder(), Playback(), warn=print, info=lambda t: None)
win = app.open_faces_window(options, player, app.load_morph())
win.update(1 / 60)
win.render_frame(1 / 60)
labels = win.faces.labels
print(json.dumps({
    "width": win.width,
    "widths": [lab.content_width for lab in labels],
    "lines": [lab.text for lab in labels],
    "caption": win.faces.state_label.text,
    "caption_width": win.faces.state_label.content_width,
}))
win.close()
"""


def test_the_overlay_says_everything_in_lines_that_fit_the_window():
    for size in (512, 200):
        out = _child_result(FIT_CHILD, size)
        assert all(w + 12 <= out["width"] - 4 for w in out["widths"]), out
        text = " ".join(ln.strip() for ln in out["lines"])
        # The whole address, session and reason: nothing cut with "...".
        assert "connected to 192.168.100.200:7370, session d51f0c9a77e3b2c4" in text
        assert "both corner beads are on" in text and "..." not in text
        # Connected, the tracker searching: the caption says so, not "no stream".
        assert out["caption"].startswith("tracker: searching — found 11 of 14 markers")
        assert out["caption_width"] <= out["width"] - 16
