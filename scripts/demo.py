#!/usr/bin/env python3
"""facecast demo: the tracker daemon on a synthetic performer and the client connected to it.

    scripts/demo                  # window if a display is there, else video + contact sheet
    scripts/demo --seconds 20     # run longer
    scripts/demo --webcam         # the first camera instead of the synthetic performer
    scripts/demo --headless       # never open a window

The daemon (``tracker-server serve``) and the client (``animation-client``)
run as separate processes talking over loopback TCP + UDP, exactly as they
would on two machines. Ctrl-C stops both.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

import numpy as np  # noqa: E402

import demo_media  # noqa: E402
import processes  # noqa: E402
from processes import Proc, read_dump  # noqa: E402

OUT = ROOT / "out" / "demo"


class DemoError(Exception):
    """Something the user can fix; printed as one line."""


def log(msg: str) -> None:
    print(f"demo: {msg}", flush=True)


def have(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


# --------------------------------------------------------------------------- tracker only

def run_tracker_only(a) -> int:
    """The fallback while daemon or client are missing: track the performer in-process.

    Prints live figures once a second and, headless, writes the performer with
    the tracked beads next to a bar chart of the 20 parameters.
    """
    from tracker_server.config import TrackerConfig
    from tracker_server.pipeline import Pipeline
    from tracker_server.synthetic.performer import SyntheticPerformer

    perf = SyntheticPerformer(a.scenario, seed=a.seed)
    pipe = Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high))
    n = int((a.seconds or 10.0) * perf.fps)
    log(f"tracking {n} frames of the synthetic performer ({a.scenario!r}) in-process "
        "(daemon or client not installed)")
    video = demo_media.VideoOut(a.out / "demo.avi", perf.fps)
    sheet_at = set(demo_media.pick_evenly(n, 12))
    sheet, captions = [], []
    counts: dict[str, int] = {}
    err, bytes_sent, t_track = [], 0, 0.0
    wall0 = last = time.monotonic()
    for i in range(n):
        f = perf.frame(i)
        t = time.perf_counter()
        r = pipe.process(f.image, f.t_us)
        t_track += time.perf_counter() - t
        counts[r.status] = counts.get(r.status, 0) + 1
        if r.packet is not None:
            import protocol
            bytes_sent += len(protocol.encode(r.packet))
        if r.params is not None:
            d = np.abs(r.params - f.params)
            err.append(np.nanmean(d))
        row = demo_media.side_by_side(
            [draw_markers(f.image, r.markers, r.predicted), param_bars(r.params, f.params)],
            [f"performer frame {i}: {r.status}", "parameters (bars: tracked, ticks: truth)"])
        video.write(row)
        if i in sheet_at:
            sheet.append(row)
            captions.append(f"t = {f.t_us / 1e6:5.2f} s")
        now = time.monotonic()
        if now - last >= 1.0 or i == n - 1:
            last = now
            log(f"{i + 1:5d} frames  {(i + 1) / t_track:7.0f} tracked frames/s of CPU  "
                f"status {counts}  mean |param error| "
                f"{(np.mean(err) if err else float('nan')):.3f}  "
                f"{bytes_sent / max(1, counts.get('tracked', 0) + counts.get('calibrated', 0)):.0f}"
                " B/frame")
    video.close()
    return finish(a, sheet, captions, video, time.monotonic() - wall0)


def draw_markers(image, markers, predicted):
    import cv2
    out = image.copy()
    for (x, y), p in zip(np.asarray(markers, float), np.asarray(predicted, bool)):
        if np.isfinite(x):
            cv2.circle(out, (round(x), round(y)), 7, (0, 165, 255) if p else (255, 255, 255), 1,
                       cv2.LINE_AA)
    return out


def param_bars(params, truth, size=(360, 360)):
    """The 10 expression markers' (h, v) as bars (tracked) with ticks (ground truth)."""
    import cv2
    import protocol
    h, w = size
    img = np.full((h, w, 3), 245, np.uint8)
    rows = [(m, ax) for m in protocol.EXPRESSION for ax in (0, 1)]
    bh = h / len(rows)
    mid = w // 2 + 30
    for k, (m, ax) in enumerate(rows):
        y = int(k * bh)
        cv2.putText(img, f"m{m} {'hv'[ax]}", (4, y + int(bh) - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    (60, 60, 60), 1, cv2.LINE_AA)
        if params is not None and np.isfinite(params[m, ax]):
            x = mid + int(params[m, ax] * (w - mid - 8))
            cv2.rectangle(img, (min(mid, x), y + 2), (max(mid, x), y + int(bh) - 2),
                          (180, 120, 40), -1)
        if truth is not None and np.isfinite(truth[m, ax]):
            x = mid + int(truth[m, ax] * (w - mid - 8))
            cv2.line(img, (x, y + 1), (x, y + int(bh) - 1), (0, 0, 200), 2)
    cv2.line(img, (mid, 0), (mid, h), (0, 0, 0), 1)
    return img


# --------------------------------------------------------------------------- processes

def start_daemon(a, logs: Path) -> tuple[Proc, int]:
    source = "webcam:0" if a.webcam else f"synthetic:{a.scenario}"
    try:
        d, port = processes.start_daemon(["--source", source, "--seed", str(a.seed),
                                          "--record", str(a.out / "session.stream")],
                                         logs / "daemon.log")
    except processes.StartError as e:
        raise DemoError(str(e)) from None
    log(f"daemon: tracker-server serve --source {source} on 127.0.0.1:{port} (log {d.log_path})")
    return d, port


def run_live(a) -> int:
    """Daemon and ``animation-client`` as two processes; then the pictures."""
    logs = a.out / "logs"
    dump = a.out / "frames.jsonl"
    window = a.window or (not a.headless and demo_media.display_available())
    dump.unlink(missing_ok=True)  # a dump left by an earlier run must not count as frames
    daemon, port = start_daemon(a, logs)
    client = None
    try:
        cmd = [sys.executable, "-m", "animation_client", "--connect", f"127.0.0.1:{port}",
               "--dump-jsonl", str(dump), "--seed", str(a.seed)]
        if not window:
            cmd.append("--no-window")
        client = Proc("client", cmd, logs / "client.log")
        log(f"client: animation-client --connect 127.0.0.1:{port}"
            f"{'' if window else ' --no-window'} (log {client.log_path})")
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
            log("frames are flowing; close the face window (or Ctrl-C) to stop"
                + (f", or wait {seconds:g} s" if seconds is not None else ""))
        else:
            log(f"frames are flowing; running for {seconds:g} s (Ctrl-C stops both)")

        def keep_going() -> bool:
            if not client.alive():
                return False  # the user closed the face window
            if not daemon.alive():
                raise DemoError(f"the daemon stopped: {daemon.last_line()}")
            return time.monotonic() < end

        if window and not a.webcam:
            import demo_window
            demo_window.run(dump, a.scenario, a.seed, keep_going)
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
    log(f"client applied {len(rows)} frames in {seconds:.1f} s "
        f"({len(rows) / seconds:.1f}/s), lost {lost_frames(rows)} on the way")
    if window:
        return 0
    return render_session(a, rows)


def count_lines(path: Path) -> int:
    try:
        with open(path, "rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return 0


def lost_frames(rows) -> int:
    seqs = [r["seq"] for r in rows]
    return sum(max(0, b - a - 1) for a, b in zip(seqs, seqs[1:]))


# --------------------------------------------------------------------------- offline render

def performer_offset(perf, rows, tries: int = 6) -> int:
    """Performer frame index minus sequence number: 0 unless frames were lost before calibration.

    The daemon numbers the packets it sends; the performer numbers the frames it
    renders. They differ by the frames captured but not sent (before the first
    calibration, or dropped). Pick the offset whose ground truth best matches
    the applied parameters, sampled across the session.
    """
    picks = [rows[i] for i in demo_media.pick_evenly(len(rows), 12)]
    best, best_err = 0, float("inf")
    for k in range(tries):
        errs = []
        for r in picks:
            truth = perf.truth(r["seq"] + k)[2]
            got = np.array([[np.nan, np.nan] if v is None else v for v in r["params"]], float)
            errs.append(np.nanmean(np.abs(got - truth)))
        e = float(np.nanmean(errs))
        if e < best_err - 1e-4:
            best, best_err = k, e
    return best


def performer_indices(perf, rows) -> list[int]:
    """The performer frame behind each applied row.

    Consecutive rows normally differ by as many performer frames as sequence
    numbers. Where more capture time passed than that, the daemon either
    captured frames it did not send (dropped, or no parameters) or its source
    stalled; the ground truth of the two candidates decides which.
    """
    if not rows:
        return []
    idx = [rows[0]["seq"] + performer_offset(perf, rows)]
    for prev, r in zip(rows, rows[1:]):
        ds = r["seq"] - prev["seq"]
        dt = round((r["t_us"] - prev["t_us"]) * perf.fps / 1e6)
        if dt <= ds:
            idx.append(idx[-1] + ds)
            continue
        got = np.array([[np.nan, np.nan] if v is None else v for v in r["params"]], float)
        errs = [np.nanmean(np.abs(got - perf.truth(idx[-1] + d)[2])) for d in (ds, dt)]
        idx.append(idx[-1] + (ds, dt)[int(np.argmin(errs))])
    return idx


_PERFORMER = None


def _init_performer(scenario: str, seed: int) -> None:
    global _PERFORMER
    from tracker_server.synthetic.performer import SyntheticPerformer
    _PERFORMER = SyntheticPerformer(scenario, seed=seed)


def _performer_image(i: int) -> np.ndarray:
    return _PERFORMER.frame(i).image


def recorded_poses(stream: Path) -> dict[int, np.ndarray]:
    """Head pose per sequence number (extended) from the daemon's recording, as playback
    carries it (rows of :func:`animation_client.playback.timeline.pose_rows`, shifts in the
    performer's face widths from the calibration); empty without a recording."""
    import protocol
    from animation_client.playback.timeline import pose_rows
    from protocol.frame import SEQ_MOD, unwrap
    out: dict[int, np.ndarray] = {}
    if not stream.exists():
        return out
    fw, last = None, None
    with open(stream, "rb") as f:
        try:
            for rec in protocol.iter_records(f):
                try:
                    pkt = protocol.decode(rec.data)
                except protocol.ProtocolError:
                    continue
                if isinstance(pkt, protocol.CalibrationPacket):
                    fw = pkt.metrics.face_width
                elif isinstance(pkt, protocol.FramePacket) and fw:
                    last = pkt.seq if last is None else unwrap(pkt.seq, last, SEQ_MOD)
                    hp = pkt.head_pose
                    if hp is not None:
                        out[last] = pose_rows(hp.roll, hp.scale, hp.x / fw, hp.y / fw, hp.yaw,
                                              hp.pitch)
        except protocol.StreamTruncated:
            pass
    return out


def activity(params: np.ndarray, pose) -> float:
    """How far a frame is from the neutral face: expression plus head motion."""
    a = float(np.nanmean(np.abs(params))) if np.isfinite(params).any() else 0.0
    if pose is not None:
        a += abs(pose[2, 0]) / 60 + abs(pose[2, 1]) / 60 + abs(pose[0, 0]) / 30 + np.abs(pose[1]).sum()
    return a


def render_session(a, rows) -> int:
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

    class _Args:
        texture = points = None
        edit_points = False
    texture, conf = load_morph(_Args)
    size = 360
    views = [CartoonView(CartoonFace(preset("standard"), rng=np.random.default_rng(a.seed))),
             MorphView(MorphFace(conf, cells=80, canvas=CANVAS), texture, CANVAS)]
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
    video = demo_media.VideoOut(a.out / "demo.avi", fps)
    poses = recorded_poses(a.out / "session.stream")
    params_of = [np.array([[np.nan, np.nan] if v is None else v for v in r["params"]], float)
                 for r in rows]
    sheet_at = set(demo_media.pick_expressive(
        [activity(p, poses.get(r["seq"])) for p, r in zip(params_of, rows)], 12))
    sheet, captions = [], []
    t0 = rows[0]["t_us"]
    # Rendering the performer is the slow part: a worker process draws the frames
    # while this one draws the faces.
    pool = images = None
    if perf is not None:
        from concurrent.futures import ProcessPoolExecutor
        pool = ProcessPoolExecutor(max_workers=1, initializer=_init_performer,
                                   initargs=(a.scenario, a.seed))
        indices = performer_indices(perf, rows)
        images = pool.map(_performer_image, indices, chunksize=4)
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
            row = demo_media.side_by_side(panels, titles, height=size)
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


# --------------------------------------------------------------------------- shared

def finish(a, sheet, captions, video, wall) -> int:
    import cv2
    if not sheet:
        raise DemoError("no frames were rendered; see the messages above")
    a.out.mkdir(parents=True, exist_ok=True)
    png = a.out / "contact_sheet.png"
    cv2.imwrite(str(png), demo_media.contact_sheet(sheet, captions, columns=2, width=1600))
    log(f"{video.frames} frames rendered in {wall:.1f} s")
    log(f"video:         {video.path}")
    log(f"contact sheet: {png}")
    # The daemon's recording of what it sent: plotted (with its capture-to-send latency),
    # and playable again through the client.
    stream = a.out / "session.stream"
    if stream.exists():
        log(f"recording:     {stream} (replay: animation-client --stream {stream})")
        if have("matplotlib"):
            from animation_client.playback import session_log
            from animation_client.playback import session_plot as plot_session
            try:
                plot = plot_session.plot(session_log.read_session(stream), a.out / "session.png",
                                         "demo: what the daemon sent")
                log(f"session plot:  {plot}")
            except (OSError, ValueError) as e:
                log(f"no session plot: {e}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="scripts/demo", description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=None,
                    help="how long to run (default: 10 headless; with a window, until it is "
                         "closed)")
    ap.add_argument("--webcam", action="store_true", help="use the first camera (webcam:0)")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--headless", action="store_true", help="never open a window")
    mode.add_argument("--window", action="store_true", help="open a window (needs a display)")
    ap.add_argument("--scenario", default="demo", help="synthetic performer scenario")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tracker-only", action="store_true",
                    help="track the synthetic performer in this process, no daemon or client")
    ap.add_argument("--out", type=Path, default=OUT, help=f"output folder (default {OUT})")
    a = ap.parse_args(argv)
    if a.seconds is not None and a.seconds <= 0:
        ap.error("--seconds must be positive")
    try:
        if a.tracker_only or not (have("tracker_server.cli.serve")
                                  and have("animation_client.input.network")):
            return run_tracker_only(a)
        return run_live(a)
    except DemoError as e:
        print(f"demo: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
