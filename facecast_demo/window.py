"""The demo's performer window: the synthetic performer frame behind what the client shows.

The client's window draws the cartoon and the morph face; this window, opened
next to it, shows the performer frame the daemon tracked to produce the
frame the client applied last (read from the client's ``--dump-jsonl`` as it
grows). Frames are rendered by a worker process, so the window stays
responsive; it shows the newest frame rendered, a frame or two behind at most.

Import this module only to open the window: it imports ``pyglet.window``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pyglet

from facecast_demo.performer import init_worker, worker_frame, worker_offset


class DumpTail:
    """New rows of a growing JSONL file, without re-reading it."""

    def __init__(self, path: Path):
        self.path, self.pos = path, 0
        self.rows: list[dict[str, Any]] = []

    def poll(self) -> list[dict[str, Any]]:
        """The rows written since the last call (a half-written last line waits)."""
        new = []
        try:
            with open(self.path, "rb") as f:
                f.seek(self.pos)
                for line in f:
                    if not line.endswith(b"\n"):
                        break  # half written: read it next time
                    self.pos += len(line)
                    new.append(json.loads(line))
        except (OSError, ValueError):
            pass
        self.rows += new
        return new


class PerformerWindow(pyglet.window.Window):
    """The newest performer frame rendered, with its number; ``update`` fetches and submits.

    ``pool`` is a one-worker ProcessPoolExecutor initialised with
    :func:`facecast_demo.performer.init_worker`.
    """

    def __init__(
        self, pool: ProcessPoolExecutor, dump: Path, image_size: tuple[int, int], **window_args: Any
    ):
        super().__init__(**window_args)
        self.pool, self.image_size = pool, image_size
        self.batch = pyglet.graphics.Batch()
        self.label = pyglet.text.Label(
            "waiting for frames", x=8, y=8, font_size=11, color=(255, 255, 255, 255), batch=self.batch
        )
        self.image: Any = None
        self.closed = False
        self.tail = DumpTail(dump)
        self.offset = 0  # performer frame index minus sequence number
        self._offset_job: Future[int] | None = None
        self._job: Future[tuple[int, np.ndarray]] | None = None

    def on_close(self) -> None:
        """Closing it ends the performer view (the demo closes the window itself)."""
        self.closed = True

    def on_draw(self) -> None:
        """The frame, scaled to the window, and its caption."""
        self.clear()
        if self.image is not None:
            self.image.blit(0, 0, width=self.image_size[0], height=self.image_size[1])
        self.batch.draw()

    def update(self, dt: float) -> None:
        """Read new rows; once 60 are in, find the offset; show a finished frame, ask for the next."""
        tail, pool = self.tail, self.pool
        tail.poll()
        if self._offset_job is None and len(tail.rows) >= 60:
            self._offset_job = pool.submit(worker_offset, tail.rows[:60])
        job = self._offset_job
        if job is not None and job.done() and job.exception() is None:
            self.offset = job.result()
        if self._job is not None and self._job.done():
            i, img = self._job.result()
            h, w = img.shape[:2]
            rgb = np.ascontiguousarray(img[::-1, :, ::-1])  # BGR, top row first -> RGB up
            self.image = pyglet.image.ImageData(w, h, "RGB", rgb.tobytes())
            self.label.text = f"performer frame {i}"
            self._job = None
        if self._job is None and tail.rows:
            self._job = pool.submit(worker_frame, tail.rows[-1]["seq"] + self.offset)


def run(
    dump: Path, scenario: str, seed: int, keep_going: Callable[[], bool], size: tuple[int, int] = (480, 360)
) -> None:
    """Show performer frames until ``keep_going()`` is false or the window is closed."""
    from animation_client.gl.view import window_config

    config = window_config()
    dt = 1 / 60
    with ProcessPoolExecutor(max_workers=1, initializer=init_worker, initargs=(scenario, seed)) as pool:
        win = PerformerWindow(
            pool, dump, size, width=size[0], height=size[1], caption="facecast demo: performer", config=config
        )
        # Beside the client's window (two 512 px faces, at the top left without a window
        # manager), when the screen is wide enough.
        screen_w = win.screen.width if win.screen is not None else 0
        win.set_location(1024 + 16 if screen_w >= 1024 + 16 + size[0] else 20, 0)
        try:
            while keep_going() and not win.closed:
                win.update(dt)
                win.switch_to()
                win.dispatch_events()
                win.draw(dt)
                time.sleep(dt)
        finally:
            win.close()
