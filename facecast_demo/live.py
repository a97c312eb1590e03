"""The demo proper: daemon and client as two processes over loopback, then the pictures.

The daemon (``tracker-server serve``) and the client (``animation-client``)
run as separate processes talking over loopback TCP + UDP, exactly as they
would on two machines; with a display the client opens its window (and the
performer window opens beside it), without one the applied frames are drawn
afterwards, offscreen, into a video and a contact sheet.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from facecast_demo.media import VideoOut, display_available, pick_expressive, side_by_side
from facecast_demo.options import DemoOptions
from facecast_demo.performer import (
    activity,
    init_worker,
    performer_indices,
    recorded_poses,
    worker_image,
)
from facecast_demo.report import DemoError, finish, log
from facecast_devtools import processes
from facecast_devtools.processes import Proc, read_dump

__all__ = ["count_lines", "lost_frames", "render_session", "run_live", "start_daemon"]


def start_daemon(a: DemoOptions, logs: Path) -> tuple[Proc, int]:
    """``tracker-server serve`` on the performer (or the webcam), recording what it sends."""
    source = "webcam:0" if a.webcam else f"synthetic:{a.scenario}"
    try:
        d, port = processes.start_daemon(
            ["--source", source, "--seed", str(a.seed), "--record", str(a.out / "session.stream")],
            logs / "daemon.log",
        )
    except processes.StartError as e:
        raise DemoError(str(e)) from None
    log(f"daemon: tracker-server serve --source {source} on 127.0.0.1:{port} (log {d.log_path})")
    return d, port


def run_live(a: DemoOptions) -> int:
    """Daemon and ``animation-client`` as two processes; then the pictures."""
    logs = a.out / "logs"
    dump = a.out / "frames.jsonl"
    window = a.window or (not a.headless and display_available())
    dump.unlink(missing_ok=True)  # a dump left by an earlier run must not count as frames
    daemon, port = start_daemon(a, logs)
    client = None
    try:
        cmd = [
            sys.executable,
            "-m",
            "animation_client",
            "--connect",
            f"127.0.0.1:{port}",
            "--dump-jsonl",
            str(dump),
            "--seed",
            str(a.seed),
        ]
        if not window:
            cmd.append("--no-window")
        client = Proc("client", cmd, logs / "client.log")
        log(
            f"client: animation-client --connect 127.0.0.1:{port}"
            f"{'' if window else ' --no-window'} (log {client.log_path})"
        )
        wait_end = time.monotonic() + 60
        while count_lines(dump) == 0:
            for p in (daemon, client):
                if not p.alive():
                    raise DemoError(f"the {p.name} stopped: {p.last_line()}")
            if time.monotonic() > wait_end:
                raise DemoError(f"the client applied no frame within 60 s; see {logs}")
            time.sleep(0.1)
        seconds = a.seconds if a.seconds is not None else (None if window else 10.0)
        started = time.monotonic()
        end = started + seconds if seconds is not None else float("inf")
        if window:
            log(
                "frames are flowing; close the face window (or Ctrl-C) to stop"
                + (f", or wait {seconds:g} s" if seconds is not None else "")
            )
        else:
            log(f"frames are flowing; running for {seconds:g} s (Ctrl-C stops both)")

        def keep_going() -> bool:
            if not client.alive():
                return False  # the user closed the face window
            if not daemon.alive():
                raise DemoError(f"the daemon stopped: {daemon.last_line()}")
            return time.monotonic() < end

        if window and not a.webcam:
            from facecast_demo import window as performer_window

            performer_window.run(dump, a.scenario, a.seed, keep_going)
        last_report = time.monotonic()
        while keep_going():
            now = time.monotonic()
            if now - last_report >= 2.0 and not window:
                last_report = now
                log(f"client applied {count_lines(dump)} frames")
            time.sleep(0.1)
        if not window and not client.alive():
            raise DemoError(f"the client stopped: {client.last_line()}")
        seconds = time.monotonic() - started
    finally:
        if client is not None:
            client.stop()
        daemon.stop()
    rows = read_dump(dump)
    if not rows:
        raise DemoError(f"the client applied no frames; see {logs}/daemon.log and client.log")
    log(
        f"client applied {len(rows)} frames in {seconds:.1f} s "
        f"({len(rows) / seconds:.1f}/s), lost {lost_frames(rows)} on the way"
    )
    if window:
        return 0
    return render_session(a, rows)


def count_lines(path: Path) -> int:
    """Lines in ``path`` so far (0 when it cannot be read)."""
    try:
        with open(path, "rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return 0


def lost_frames(rows: list[dict[str, Any]]) -> int:
    """Sequence numbers missing between the rows applied."""
    seqs = [r["seq"] for r in rows]
    return sum(max(0, b - a - 1) for a, b in zip(seqs, seqs[1:]))


def render_session(a: DemoOptions, rows: list[dict[str, Any]]) -> int:
    """Every applied frame: performer | cartoon | morph, to a video and a contact sheet.

    The faces are drawn by the client's own view classes on an offscreen
    (EGL) surface from the parameters the client applied, in the order it
    applied them, with the head pose the daemon sent with each frame (from
    its recording); the performer panel is the synthetic performer's frame
    that the daemon tracked to produce them. The contact sheet samples the
    expressive part of the session (after the opening neutral hold, the
    liveliest frame of each twelfth).
    """
    import pyglet

    pyglet.options["headless"] = True
    from animation_client.app import CANVAS, load_morph
    from animation_client.faces.cartoon import CartoonFace, preset
    from animation_client.faces.morph_face import MorphFace
    from animation_client.gl.view import CartoonView, FaceWindow, MorphView, NoDisplay, open_window

    texture, conf = load_morph()
    size = 360
    views = [
        CartoonView(CartoonFace(preset("standard"), rng=np.random.default_rng(a.seed))),
        MorphView(MorphFace(conf, cells=80, canvas=CANVAS), texture, CANVAS),
    ]
    try:
        win = open_window(size * 2, size, headless=True)
    except NoDisplay as e:
        raise DemoError(f"cannot draw the faces offscreen: {e}") from None
    fw = FaceWindow(win, views, size, overlay=False)
    perf = None
    if not a.webcam:
        from tracker_server.synthetic.performer import SyntheticPerformer

        perf = SyntheticPerformer(a.scenario, seed=a.seed)
    fps = perf.fps if perf is not None else 30.0
    video = VideoOut(a.out / "demo.avi", fps)
    poses = recorded_poses(a.out / "session.stream")
    params_of = [np.array([[np.nan, np.nan] if v is None else v for v in r["params"]], float) for r in rows]
    sheet_at = set(pick_expressive([activity(p, poses.get(r["seq"])) for p, r in zip(params_of, rows)], 12))
    sheet, captions = [], []
    t0 = rows[0]["t_us"]
    # Rendering the performer is the slow part: a worker process draws the frames
    # while this one draws the faces.
    pool = images = None
    if perf is not None:
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(max_workers=1, initializer=init_worker, initargs=(a.scenario, a.seed))
        indices = performer_indices(perf, rows)
        images = pool.map(worker_image, indices, chunksize=4)
    log(f"rendering {len(rows)} frames (performer | cartoon | morph) offscreen")
    wall0 = time.monotonic()
    try:
        for j, r in enumerate(rows):
            params = params_of[j]
            now = (r["t_us"] - t0) / 1e6
            fw.update(params, now, poses.get(r["seq"]))
            fw.draw(None, None, [])
            faces = fw.read()
            win.flip()
            import cv2

            faces = cv2.cvtColor(faces, cv2.COLOR_RGBA2BGR)
            cartoon, morph = faces[:, :size], faces[:, size:]
            panels, titles = [cartoon, morph], ["cartoon", "morph"]
            if images is not None:
                panels.insert(0, next(images))
                titles.insert(0, f"performer (frame {indices[j]})")
            row = side_by_side(panels, titles, height=size)
            video.write(row)
            if j in sheet_at:
                sheet.append(row)
                captions.append(f"t = {now:5.2f} s, seq {r['seq']}")
    finally:
        video.close()
        win.close()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return finish(a, sheet, captions, video, time.monotonic() - wall0)
