"""Pictures of a first session, for docs/first-session.md.

What a new user sees, made from a video clip standing in for the camera:

- the preview (``tracker-server preview``) while it looks for the beads and
  while it tracks them: the pictures its window shows, from the same
  :class:`~tracker_server.cli.preview.PreviewState`;
- the client's overlay (``animation-client --connect``) showing the daemon's
  state and reason, then the recalibration countdown after the R key: a real
  ``tracker-server serve`` child serving the clip, and the client's own window
  (offscreen, or on ``$DISPLAY`` such as Xvfb's) stepped here, with R pressed
  through its key handler.

``scripts/make_first_session_shots.py`` is the command line.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

__all__ = ["client_pictures", "preview_pictures", "scaled"]


def scaled(picture: np.ndarray, width: int) -> np.ndarray:
    """``picture`` ``(h, w, 3)`` scaled to ``width`` pixels wide (never up)."""
    h, w = picture.shape[:2]
    if w <= width:
        return picture
    return cv2.resize(picture, (width, round(h * width / w)), interpolation=cv2.INTER_AREA)


def _frames(clip: Path, hold: int):
    """The clip's frames as BGR arrays, each given ``hold`` times (a still camera)."""
    from tracker_server.capture.sources import EndOfSource, open_source, parse_source

    source = open_source(parse_source(f"file:{clip}"), fast=True)
    try:
        while True:
            try:
                image, _ = source.read()
            except EndOfSource:
                return
            bgr = image if isinstance(image, np.ndarray) else image.full()
            for _ in range(hold):
                yield bgr
    finally:
        source.close()


def preview_pictures(
    clip: Path, config: Path | None = None, hold: int = 1, settle: int = 10
) -> dict[str, np.ndarray]:
    """The preview's pictures of ``clip``: ``"searching"`` and ``"tracking"`` (BGR arrays).

    Parameters
    ----------
    clip : Path
        A video file standing in for the camera.
    config : Path or None
        A tracker config; None learns the bead colour, as the preview does without one.
    hold : int
        Each frame is shown this many times (a short clip of stills as a camera would).
    settle : int
        The tracking picture is the ``settle``-th tracked frame (or the last one there is).

    Returns
    -------
    dict
        ``"searching"``: the first frame looking for beads; ``"tracking"``; either
        may be missing when the clip never shows it.
    """
    from tracker_server.cli.preview import PreviewState
    from tracker_server.config import TrackerConfig, load_config
    from tracker_server.daemon.recalibration import Countdown
    from tracker_server.pipeline import Pipeline

    tracker_config = load_config(str(config)) if config else TrackerConfig(auto_colour=True)
    state = PreviewState(Pipeline(tracker_config), Countdown(3.0))
    out: dict[str, np.ndarray] = {}
    tracked = 0
    for i, image in enumerate(_frames(clip, hold)):
        picture = state.step(image, i * 33_333, i / 30)
        status = state.last.status if state.last is not None else ""
        if status == "searching" and "searching" not in out:
            out["searching"] = picture
        if status == "tracked":
            tracked += 1
            if tracked <= settle:
                out["tracking"] = picture
        if "searching" in out and tracked >= settle:
            break
    return out


def client_pictures(
    clip: Path,
    work_dir: Path,
    config: Path | None = None,
    size: int = 384,
    window: bool = False,
    timeout: float = 90.0,
    say: Callable[[str], None] = lambda s: None,
) -> dict[str, np.ndarray]:
    """The client's overlay while the daemon serves ``clip``: ``"reason"`` and ``"countdown"``.

    A ``tracker-server serve --source file:CLIP --loop`` child (its log in
    ``work_dir``) and the client's window on it (offscreen unless ``window``), stepped at 30 frames a second;
    the first picture is taken a second after the overlay shows the daemon's
    reason for not tracking (the clip's start, or where the face leaves it),
    then R is pressed and
    the second is taken while the overlay shows the countdown.

    Returns
    -------
    dict
        RGB ``(size, 2 * size, 3)`` uint8 pictures (cartoon and morph side by side).
    """
    from animation_client import app
    from animation_client.cli import parse_options
    from animation_client.input.network import NetSource
    from animation_client.playback.decoder import Decoder
    from animation_client.playback.player import Player
    from animation_client.playback.timeline import Playback
    from facecast_devtools.processes import start_daemon

    args = ["--source", f"file:{clip}", "--loop", "--recalibrate-countdown", "3"]
    if config is not None:
        args += ["--config", str(config)]
    daemon, port = start_daemon(args, work_dir / "daemon.log")
    source = None
    win = None
    try:
        shown = [] if window else ["--headless"]  # window: on $DISPLAY (Xvfb's, say)
        options = parse_options(["--connect", f"127.0.0.1:{port}", *shown, "--overlay", "--size", str(size)])
        source = app.make_source(options, None)
        assert isinstance(source, NetSource)  # --connect HOST:PORT: a daemon, not a room
        player = Player(source, Decoder(), Playback(options.playback.config()), warn=say, info=say)
        win = app.open_faces_window(
            options, player, app.load_morph(None, None, False), say_warn=say, say_info=say
        )
        from pyglet.window import key

        out: dict[str, np.ndarray] = {}
        dt = 1 / 30
        end = time.monotonic() + timeout
        pressed_at = None
        while time.monotonic() < end and len(out) < 2:
            win.update(dt)
            win.render_frame(dt)
            text = player.stats.tracker_state
            if "reason" not in out and " — " in text:
                # a second more, so the latency and rate lines have figures in them
                pressed_at = pressed_at or time.monotonic() + 1.0
                if time.monotonic() >= pressed_at:
                    out["reason"] = win.faces.read()[..., :3].copy()
                    win.on_key_press(key.R, 0)  # the client's own R: RECALIBRATE to the daemon
            elif "reason" in out and "hold a relaxed face" in text:
                out["countdown"] = win.faces.read()[..., :3].copy()
            time.sleep(dt)
        if player.fatal:
            raise RuntimeError(f"the client stopped: {player.fatal}")
        return out
    finally:
        if win is not None:
            win.close()
        if source is not None:
            source.close()
        daemon.stop()
