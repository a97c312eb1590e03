"""The demo's performer window: the synthetic performer frame behind what the client shows.

The client's window draws the cartoon and the morph face; this window, opened
next to it, shows the performer frame the daemon tracked to produce the
frame the client applied last (read from the client's ``--dump-jsonl`` as it
grows). Frames are rendered by a worker process, so the window stays
responsive; it shows the newest frame rendered, a frame or two behind at most.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

_PERFORMER = None


def _init(scenario: str, seed: int) -> None:
    global _PERFORMER
    from tracker_server.synthetic.performer import SyntheticPerformer
    _PERFORMER = SyntheticPerformer(scenario, seed=seed)


def _render(i: int) -> tuple[int, np.ndarray]:
    return i, _PERFORMER.frame(i).image


def _offset(rows: list[dict]) -> int:
    import demo
    return demo.performer_offset(_PERFORMER, rows)


class DumpTail:
    """New rows of a growing JSONL file, without re-reading it."""

    def __init__(self, path: Path):
        self.path, self.pos, self.rows = path, 0, []

    def poll(self) -> list[dict]:
        new = []
        try:
            with open(self.path, "rb") as f:
                f.seek(self.pos)
                for line in f:
                    if not line.endswith(b"\n"):
                        break   # half written: read it next time
                    self.pos += len(line)
                    new.append(json.loads(line))
        except (OSError, ValueError):
            pass
        self.rows += new
        return new


def run(dump: Path, scenario: str, seed: int, keep_going, size=(480, 360)) -> None:
    """Show performer frames until ``keep_going()`` is false or the window is closed."""
    import pyglet
    from pyglet import gl
    config = gl.Config(major_version=3, minor_version=3, forward_compatible=True, red_size=8,
                       green_size=8, blue_size=8, alpha_size=8, double_buffer=True)
    win = pyglet.window.Window(size[0], size[1], caption="facecast demo: performer",
                               config=config)
    # Beside the client's window (two 512 px faces, at the top left without a window
    # manager), when the screen is wide enough.
    screen_w = win.screen.width if win.screen is not None else 0
    win.set_location(1024 + 16 if screen_w >= 1024 + 16 + size[0] else 20, 0)
    label = pyglet.text.Label("waiting for frames", x=8, y=8, font_size=11,
                              color=(255, 255, 255, 255))
    state = {"image": None, "closed": False}

    @win.event
    def on_close():
        state["closed"] = True

    @win.event
    def on_draw():
        win.clear()
        if state["image"] is not None:
            state["image"].blit(0, 0, width=size[0], height=size[1])
        label.draw()

    tail = DumpTail(dump)
    k, offset_job, job = 0, None, None
    with ProcessPoolExecutor(max_workers=1, initializer=_init, initargs=(scenario, seed)) as pool:
        while keep_going() and not state["closed"]:
            tail.poll()
            if offset_job is None and len(tail.rows) >= 60:
                offset_job = pool.submit(_offset, tail.rows[:60])
            if offset_job is not None and offset_job.done() and offset_job.exception() is None:
                k = offset_job.result()
            if job is not None and job.done():
                i, img = job.result()
                h, w = img.shape[:2]
                rgb = np.ascontiguousarray(img[::-1, :, ::-1])   # BGR, top row first -> RGB up
                state["image"] = pyglet.image.ImageData(w, h, "RGB", rgb.tobytes())
                label.text = f"performer frame {i}"
                job = None
            if job is None and tail.rows:
                job = pool.submit(_render, tail.rows[-1]["seq"] + k)
            win.switch_to()
            win.dispatch_events()
            win.dispatch_event("on_draw")
            win.flip()
            time.sleep(1 / 60)
    win.close()
