"""``tracker-server preview``: see what the tracker sees, without serving.

A window shows the camera image with the beads found, their numbers, the
search regions, the calibration state and what the tracker is waiting for
("looking for beads: found 11 of 14, none near your mouth corners"). R starts
a recalibration countdown, S saves the calibration frame as your own face for
the client's morph (``--face-out``, beads painted out, points beside it), Q or
Esc quits. ``--headless`` renders offscreen
and writes screenshots (for a machine with no display, and for the tests).
"""

from __future__ import annotations

import logging
import math
import sys
from pathlib import Path

import numpy as np

from tracker_server.cli import UserError
from tracker_server.cli.preview_window import FACE_OUT, FaceKeeper
from tracker_server.cli.tracker_view import draw_tracker_view
from tracker_server.config import ConfigError, TrackerConfig, load_config
from tracker_server.daemon.recalibration import Countdown

log = logging.getLogger(__name__)
KEYS = "R recalibrate   S save my face   Q quit"


def add_arguments(p) -> None:
    p.add_argument(
        "--source",
        default="webcam:0",
        metavar="SOURCE",
        help="v4l2:/dev/videoN, webcam:N, file:PATH or synthetic[:SCENARIO] (default webcam:0)",
    )
    p.add_argument(
        "--config",
        metavar="FILE.toml",
        help="tracker config (bead colour and tracking settings); without one the "
        "bead colour is learned at calibration",
    )
    p.add_argument("--size", default="640x480", metavar="WxH", help="camera size to ask for")
    p.add_argument(
        "--fps",
        type=float,
        default=30.0,
        metavar="FPS",
        help="camera frame rate to ask for, and the synthetic source's rate",
    )
    p.add_argument(
        "--countdown",
        type=float,
        default=3.0,
        metavar="SECONDS",
        help="length of the recalibration countdown (default 3)",
    )
    p.add_argument(
        "--headless", action="store_true", help="render offscreen (no display needed); use with --frames"
    )
    p.add_argument("--frames", type=int, metavar="N", help="stop after N camera frames")
    p.add_argument("--screenshot-dir", metavar="DIR", help="write preview PNGs here (headless)")
    p.add_argument(
        "--screenshot-every",
        type=int,
        default=1,
        metavar="K",
        help="with --screenshot-dir: every K-th frame (default 1)",
    )
    p.add_argument(
        "--face-out",
        default=FACE_OUT,
        metavar="FILE.png",
        help=f"where S saves your face for the morph (default {FACE_OUT}; its points go beside it, .json)",
    )
    p.add_argument(
        "--save-face-at",
        type=int,
        action="append",
        default=[],
        metavar="FRAME",
        help="press S at this frame (headless runs and scripted checks)",
    )
    p.add_argument(
        "--recalibrate-at",
        type=int,
        action="append",
        default=[],
        metavar="FRAME",
        help="press R at this frame (headless runs and scripted checks)",
    )


class PreviewState:
    """The preview's state without a window: frames in, pictures out.

    Parameters
    ----------
    pipeline : tracker_server.pipeline.Pipeline
    countdown : Countdown
    """

    def __init__(self, pipeline, countdown: Countdown, face: FaceKeeper | None = None):
        self.pipeline = pipeline
        self.countdown = countdown
        self.face = face or FaceKeeper()
        self.last = None
        self.picture: np.ndarray | None = None
        self.frames = 0

    def press_recalibrate(self, now: float) -> None:
        self.countdown.start(now)

    def press_save(self, now: float) -> None:
        self.face.save()

    def step(self, image: np.ndarray, t_us: int, now: float) -> np.ndarray:
        """Track ``image`` and return the picture to show, ``(h, w, 3)`` uint8 BGR."""
        if self.countdown.poll(now):
            self.pipeline.request_recalibration()
        self.last = self.pipeline.process(image, t_us)
        self.face.offer(image, self.last)
        self.frames += 1
        self.picture = draw_tracker_view(image, self.last, countdown=self.countdown.text(now), keys=KEYS)
        return self.picture


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UserError(f"--size {text!r}: give WIDTHxHEIGHT, e.g. 640x480") from None
    if not (64 <= w <= 7680 and 48 <= h <= 4320):
        raise UserError(f"--size {text}: width 64..7680 and height 48..4320")
    return w, h


def _check(args) -> None:
    if args.frames is not None and args.frames < 1:
        raise UserError("--frames must be at least 1")
    if args.screenshot_every < 1:
        raise UserError("--screenshot-every must be at least 1")
    if not (math.isfinite(args.fps) and 0 < args.fps <= 240):
        raise UserError(f"--fps {args.fps}: give a frame rate in (0, 240]")
    if not (math.isfinite(args.countdown) and 0 < args.countdown <= 60):
        raise UserError(f"--countdown {args.countdown}: give 0 < seconds <= 60")
    if args.screenshot_dir:
        if not args.headless:
            raise UserError("--screenshot-dir needs --headless")
        try:
            Path(args.screenshot_dir).mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UserError(
                f"--screenshot-dir {args.screenshot_dir}: cannot create it: {e.strerror}"
            ) from None
    if args.headless and args.frames is None:
        raise UserError("--headless needs --frames N (there is nobody to close the window)")


def _open(args):
    from tracker_server.capture.sources import SourceError, open_source, parse_source

    try:
        spec = parse_source(args.source)
        return open_source(spec, size=_parse_size(args.size), fps=args.fps, fast=bool(args.headless))
    except SourceError as e:
        raise UserError(str(e)) from None


def run(args) -> int:
    _check(args)
    try:
        config = load_config(args.config) if args.config else TrackerConfig(auto_colour=True)
    except ConfigError as e:
        raise UserError(str(e)) from None
    from tracker_server.pipeline import Pipeline

    source = _open(args)
    state = PreviewState(
        Pipeline(config, fps=args.fps, realtime=True), Countdown(args.countdown), FaceKeeper(args.face_out)
    )
    try:
        if args.headless:
            return _run_headless(args, source, state)
        return _run_window(args, source, state)
    finally:
        source.close()


def _read(source):
    """The next frame as (image, t_us), or None at the end of a file."""
    from tracker_server.capture.sources import EndOfSource

    try:
        img, mono_ns = source.read()
    except EndOfSource:
        return None
    return img, mono_ns // 1000


def _run_headless(args, source, state: PreviewState) -> int:
    """Offscreen: no window is drawn, the pictures the window would show are written."""
    import cv2

    shots = Path(args.screenshot_dir) if args.screenshot_dir else None
    presses, saves = set(args.recalibrate_at), set(args.save_face_at)
    dt = 1.0 / args.fps
    for i in range(args.frames):
        got = _read(source)
        if got is None:
            break
        now = i * dt  # a stepped clock: the same pictures on every run
        if i in presses:
            state.press_recalibrate(now)
        picture = state.step(got[0], got[1], now)
        if i in saves:
            state.press_save(now)
        if shots is not None and i % args.screenshot_every == 0:
            cv2.imwrite(str(shots / f"preview_{i:05d}.png"), picture)
    _report(state)
    return 0


def _report(state: PreviewState) -> None:
    last = state.last
    if last is None:
        print("preview: no frames", file=sys.stderr)
        return
    reason = last.reason
    if reason.startswith(f"{last.status}: "):  # reasons come worded for a log line already
        reason = reason[len(last.status) + 2 :]
    text = last.status + (f": {reason}" if reason else "")
    print(f"preview: {state.frames} frames; last: {text}", file=sys.stderr)


class _CaptureFeed:
    """The window's pictures: the capture thread's newest frame, tracked on the window's thread."""

    def __init__(self, capture, state: PreviewState, frames: int | None):
        self.capture, self.state, self.frames = capture, state, frames

    def picture(self, now: float) -> np.ndarray | None:
        frame = self.capture.slot.take(timeout=0)
        if frame is None:
            return None
        return self.state.step(frame.image, frame.t_us, now)

    def press_recalibrate(self, now: float) -> None:
        self.state.press_recalibrate(now)

    def press_save(self, now: float) -> None:
        self.state.press_save(now)

    @property
    def ended(self) -> bool:
        done = self.frames is not None and self.state.frames >= self.frames
        return done or self.capture.state == "ended"


def _run_window(args, source, state: PreviewState) -> int:
    from tracker_server.cli.preview_window import has_display, run_window

    if not has_display():
        raise UserError(
            "no display (DISPLAY is not set): use --headless --frames N "
            "--screenshot-dir DIR, or run under Xvfb with DISPLAY set"
        )
    first = _read(source)
    if first is None:
        raise UserError(f"{args.source}: no frames")
    # Capture runs in its own thread so that a slow camera never holds up drawing.
    from tracker_server.capture.sources import CaptureThread, FrameClock

    capture = CaptureThread(source, lambda: _open(args), clock=FrameClock())
    capture.start()
    try:
        picture = state.step(first[0], first[1], 0.0)
        run_window(_CaptureFeed(capture, state, args.frames), picture, interval=1.0 / (2 * args.fps))
    finally:
        capture.stop()
    _report(state)
    return 0
