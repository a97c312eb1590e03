#!/usr/bin/env python3
"""Make the faces' pictures of docs/client.md: the tracker's output on both faces, on a fresh clone.

    python scripts/make_face_shots.py [--out docs/faces]          # offscreen
    xvfb-run -a python scripts/make_face_shots.py --room          # and a room of two in a window

* ``turns.png``: the synthetic performer's head turns (yaw near +25 and -25
  degrees, pitch near +12 and -12), tracked by the tracker, on the cartoon and
  the morph, the performer's frame beside them;
* ``turns_real.png``: a real performer's head turns (tests/data/glasses_turn.avi,
  a man in glasses turning about 26 degrees and back), tracked: the frames of the
  largest yaw each way (and of the largest pitch each way, where the head pitches
  at all) on both faces, the performer's frame beside them;
* ``smile.png``: a real clip (tests/data/broad_smile.avi: the calibration frame
  and a broad smile), tracked, on the cartoon, the painted morph and the
  performer's own face made from the calibration frame;
* ``eyes.png``: a blink (eyes shut), and measured eyes looking right and up-left;
* ``own_face.png``: the own-face picture itself (beads painted out, its points
  drawn) and the morph made from it, at rest and smiling;
* ``room.png`` (``--room``, needs a display): a room of two performers (two
  daemons publishing the synthetic performer into a NATS broker) in the
  client's window.

Everything is made from the repository alone: the real clips are the tests'
fixtures (tests/data/README.md gives its source and licence).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data"
SIZE = 512


def track(frames, config, fps=30.0) -> list:
    """FrameResults of the tracker over ``frames`` (BGR images, ``fps`` a second), in order."""
    from tracker_server.pipeline import Pipeline

    pipe = Pipeline(config, fps=fps)
    return [pipe.process(img, round(i * 1e6 / fps)) for i, img in enumerate(frames)]


def rows_of(result, calibration):
    """Playback's params and pose rows of one tracked frame, as the client's player makes them."""
    from animation_client.playback.timeline import pose_rows

    hp = result.packet.head_pose
    fw = calibration.metrics.face_width
    pose = pose_rows(hp.roll, hp.scale, hp.x / fw, hp.y / fw, hp.yaw, hp.pitch) if hp else None
    return result.packet.params_array(), pose


class Faces:
    """Both faces (or a morph of another picture) in one offscreen window, stepped by hand."""

    def __init__(self, window, texture=None, conf=None, faces=("cartoon", "morph")):
        from animation_client.app import CANVAS, load_morph
        from animation_client.faces.cartoon import CartoonFace, preset
        from animation_client.faces.eyes import EyeDriver
        from animation_client.faces.morph_face import MorphFace
        from animation_client.gl.view import CartoonView, FaceWindow, MorphView

        if texture is None:
            texture, conf = load_morph()
        eyes = EyeDriver(np.random.default_rng(0))
        views = []
        for kind in faces:
            if kind == "cartoon":
                views.append(CartoonView(CartoonFace(preset("standard"), eyes=eyes)))
            else:
                views.append(
                    MorphView(MorphFace(conf, canvas=CANVAS, image=texture), texture, CANVAS, eyes=eyes)
                )
        self.window = window
        self.fw = FaceWindow(window, views, SIZE, overlay=False)
        self.t = 0.0

    def show(self, params, pose, eyes=None, settle=40):
        """The faces after ``settle`` display frames of one state (the head's smoothing settles)."""
        from animation_client.playback.timeline import PlaybackSample

        open_eyes = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]) if eyes is None else eyes
        for _ in range(settle):
            self.t += 1 / 60
            self.fw.update(params, self.t, pose, open_eyes)
        self.fw.draw(PlaybackSample(params, "playing", 1, 0.0, 1), None, [])
        return cv2.cvtColor(self.fw.read(), cv2.COLOR_RGBA2BGR)


def beside(camera, faces):
    """The camera's frame scaled to the faces' height, then the faces."""
    h = faces.shape[0]
    cam = cv2.resize(camera, (round(camera.shape[1] * h / camera.shape[0]), h), interpolation=cv2.INTER_AREA)
    return np.hstack([cam, faces])


def label(img, text):
    out = img.copy()
    cv2.rectangle(out, (0, 0), (12 + 11 * len(text), 30), (20, 20, 24), -1)
    cv2.putText(out, text, (8, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (240, 240, 240), 1, cv2.LINE_AA)
    return out


def save(path: Path, img) -> Path:
    """A picture for the docs: PNG, compressed as far as it goes."""
    cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return path


def sheet(rows, scale=0.42):
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    img = np.vstack(rows)
    return cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)


def turns(window, out: Path) -> Path:
    from tracker_server.config import TrackerConfig
    from tracker_server.synthetic.performer import SyntheticPerformer

    perf = SyntheticPerformer("turns", seed=0)
    frames = [perf.frame(i).image for i in range(300)]
    results = track(frames, TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high))
    cal = next(r.new_calibration for r in results if r.new_calibration is not None)
    faces = Faces(window)
    rows = []
    # The frames of the scenario where the tracker reads the head furthest each way.
    yaws = [(r.head_pose.yaw if r.head_pose else 0.0) for r in results]
    pitches = [(r.head_pose.pitch if r.head_pose else 0.0) for r in results]
    picks = [int(np.argmax(yaws)), int(np.argmin(yaws)), int(np.argmax(pitches)), int(np.argmin(pitches))]
    for k in picks:
        r = results[k]
        params, pose = rows_of(r, cal)
        hp = r.head_pose
        text = f"synthetic turns, frame {k}: tracked yaw {hp.yaw:+.0f}, pitch {hp.pitch:+.0f}, roll {hp.roll:+.0f}"
        rows.append(label(beside(frames[k], faces.show(params, pose)), text))
    return save(out / "turns.png", sheet(rows))


# A head that pitches less than this either way is shown by its yaw alone: a
# "largest pitch" of a degree or two is the tracker's noise, not a nod.
MIN_PITCH = 4.0


def extremes(results) -> list[int]:
    """Indices of the frames of the largest tracked yaw each way, then the largest pitch each way.

    Only sure poses count (an unsure one is a held angle, not the head's). The pitch
    frames are left out where the head pitches less than ``MIN_PITCH`` degrees that way
    or where the frame is already one of the yaw's.
    """
    sure = [k for k, r in enumerate(results) if r.head_pose is not None and not r.pose_unsure]
    if not sure:
        raise SystemExit("make_face_shots: the tracker gave no sure head pose on the clip")
    yaw = np.array([results[k].head_pose.yaw for k in sure])
    pitch = np.array([results[k].head_pose.pitch for k in sure])
    picks = [sure[int(np.argmax(yaw))], sure[int(np.argmin(yaw))]]
    for k, value in ((int(np.argmax(pitch)), pitch.max()), (int(np.argmin(pitch)), -pitch.min())):
        if value >= MIN_PITCH and sure[k] not in picks:
            picks.append(sure[k])
    return picks


def real_turns(window, out: Path) -> Path:
    from animation_client.demo.media import read_frames
    from tracker_server.config import load_config

    frames = read_frames(DATA / "glasses_turn.avi")
    if not frames:
        raise SystemExit(f"make_face_shots: no frames in {DATA / 'glasses_turn.avi'}")
    # every second frame of a 30 fps video: 15 a second, as the pose tests track it
    results = track(frames, load_config(DATA / "glasses_turn.toml"), fps=15.0)
    cal = next((r.new_calibration for r in results if r.new_calibration is not None), None)
    if cal is None:
        raise SystemExit("make_face_shots: the tracker did not calibrate on glasses_turn.avi")
    faces = Faces(window)
    rows = []
    for k in extremes(results):
        r = results[k]
        hp = r.head_pose
        yaw, pitch, roll = (round(v) + 0 for v in (hp.yaw, hp.pitch, hp.roll))  # +0, never -0
        text = f"a real turn, frame {k}: tracked yaw {yaw:+d}, pitch {pitch:+d}, roll {roll:+d}"
        rows.append(label(beside(frames[k], faces.show(*rows_of(r, cal))), text))
    return save(out / "turns_real.png", sheet(rows))


def real(window, out: Path) -> tuple[Path, Path]:
    from animation_client.faces.points import Conformation
    from facecast_common.face_picture import face_picture
    from tracker_server.config import load_config

    cap = cv2.VideoCapture(str(DATA / "broad_smile.avi"))
    frames = [cap.read()[1] for _ in range(2)]
    # Each frame held a few times, as a camera shows a face that keeps still: the tracker
    # takes the 43 frames' jump from rest to the smile in a frame or two.
    held = track([frames[0]] * 3 + [frames[1]] * 6, load_config(DATA / "broad_smile.toml"))
    results = [held[0], held[-1]]
    cal = results[0].new_calibration
    assert cal is not None, "the tracker did not calibrate on the clip's first frame"
    rgb, points = face_picture(frames[0], results[0].markers)
    own = np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)])
    own_conf = Conformation(points, (rgb.shape[1], rgb.shape[0]))
    both = Faces(window)
    mine = Faces(window, own, own_conf, faces=("morph",))
    rows = []
    for k, text in ((0, "a real clip: the calibration frame"), (1, "the broad smile, tracked")):
        params, pose = rows_of(results[k], cal)
        row = np.hstack([both.show(params, pose), mine.show(params, pose)[:, :SIZE]])
        rows.append(label(beside(frames[k], row), text + " (cartoon, painted morph, your own face)"))
    smile = save(out / "smile.png", sheet(rows))
    # The own face itself, and the morph of it at rest and smiling.
    pic = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR).copy()
    for x, y in points:
        cv2.circle(pic, (round(x), round(y)), 4, (60, 220, 60), -1, cv2.LINE_AA)
    rest = mine.show(*rows_of(results[0], cal))[:, :SIZE]
    grin = mine.show(*rows_of(results[1], cal))[:, :SIZE]
    own_path = out / "own_face.png"
    row = np.hstack(
        [
            label(
                cv2.resize(pic, (SIZE, SIZE)),
                "the calibration frame, beads painted out, points from the beads",
            ),
            rest,
            grin,
        ]
    )
    cv2.imwrite(str(own_path), sheet([row]))
    return smile, own_path


def eyes(window, out: Path) -> Path:
    from animation_client.faces.eyes import closure_of
    from animation_client.playback.timeline import neutral_params, pose_rows

    faces = Faces(window)
    rows = []
    for text, closure, gaze in (
        ("a blink: the lids shut", 1.0, (0.0, 0.0)),
        ("measured eyes looking right", closure_of(0.85), (25.0, 0.0)),
        ("measured eyes looking up and left", closure_of(0.85), (-22.0, -14.0)),
    ):
        e = np.array([[closure, closure], list(gaze), list(gaze)])
        rows.append(label(faces.show(neutral_params(), pose_rows(0, 1, 0, 0, 0, 0), e, settle=8), text))
    return save(out / "eyes.png", sheet(rows))


def room(out: Path) -> Path:
    """Two performers through a NATS broker in the client's window (a display is needed)."""
    import tempfile

    from animation_client import app
    from animation_client.cli import parse_options
    from facecast_common import processes
    from facecast_common.nats_server import NatsServer

    logs = Path(tempfile.mkdtemp(prefix="facecast-room-shot-"))  # the daemons' logs, if one fails
    daemons = []
    with NatsServer().start() as srv:
        try:
            for name, scenario in (("alice", "demo"), ("bob", "turns")):
                d, _ = processes.start_daemon(
                    [
                        "--source",
                        f"synthetic:{scenario}",
                        "--publish",
                        srv.url,
                        "--room",
                        "show",
                        "--performer",
                        name,
                    ],
                    logs / f"{name}.log",
                )
                daemons.append(d)
            options = parse_options(["--connect", f"{srv.url}/show", "--size", "384", "--performers", "2"])
            source = app.make_source(options, None)
            stage = source.make_stage(options, None, None, print, print)
            win = app.open_faces_window(options, stage, app.load_morph())
            t0 = time.monotonic()
            while time.monotonic() - t0 < 20 and not all(stage.players):
                win.update(1 / 60)
                win.render_frame(1 / 60)
                win.dispatch_events()
                time.sleep(1 / 60)
            for _ in range(120):
                win.update(1 / 60)
                win.render_frame(1 / 60)
                win.dispatch_events()
                time.sleep(1 / 60)
            img = cv2.cvtColor(win.faces.read(), cv2.COLOR_RGBA2BGR)
            win.close()
            source.close()
        finally:
            for d in daemons:
                d.stop()
    return save(out / "room.png", img)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "faces", help="where the PNGs go")
    ap.add_argument("--room", action="store_true", help="also a room of two in a window (needs a display)")
    ap.add_argument("--room-only", action="store_true", help=argparse.SUPPRESS)  # the window's own process
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("LP_NUM_THREADS", "1")
    if a.room_only:  # a real window: pyglet's headless choice is made once per process
        print(room(a.out))
        return 0
    import pyglet

    pyglet.options["headless"] = True
    from animation_client.gl.view import open_window

    window = open_window(2 * SIZE, SIZE, headless=True)
    written = [turns(window, a.out), real_turns(window, a.out), *real(window, a.out), eyes(window, a.out)]
    window.close()
    if a.room:
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            print("make_face_shots: --room needs a display (run under xvfb-run -a)", file=sys.stderr)
            return 2
        import subprocess

        r = subprocess.run([sys.executable, __file__, "--room-only", "--out", str(a.out)], check=False)
        if r.returncode:
            return r.returncode
    for p in written:
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
