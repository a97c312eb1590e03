#!/usr/bin/env python3
"""End-to-end figures over loopback: latency, smoothness, bytes on the wire, unpaced frame rate.

    python scripts/bench_e2e.py                 # a few minutes; prints Markdown tables
    python scripts/bench_e2e.py --seconds 12    # longer runs, steadier percentiles
    python scripts/bench_e2e.py --fps 30        # one camera rate only

What runs: the synthetic performer is rendered once per camera rate (30 and
60 fps) to a lossless FFV1 video and served from a Motion-JPEG copy (with a
restart interval per MCU row, as webcams commonly write them) by
``tracker-server serve --source file:VIDEO --loop`` (a separate process); this
process is the client, built from animation_client's own classes (network
input, decoder, jitter buffer, cartoon and morph faces on an offscreen EGL
surface, drawn at 60 Hz on the offscreen loop's clock, whose phase follows the
stream: animation_client.playback.pacing.DisplayClock) with timing hooks. Each camera rate is played twice
in the same run, in alternating short runs: with the adaptive jitter buffer
and, as the baseline, with a fixed 33 ms buffer (``--jitter-ms 33``); then both again through the
impairment relay (facecast_devtools/impairment.py, in a process of its own: 20 % loss,
0-50 ms uniform jitter, so frames also overtake each other).

* capture -> applied: the client's wall clock when the decoder hands a frame to
  the faces, minus the frame's capture time (the daemon stamps capture times
  on its wall clock; both processes share this machine's clock);
* capture -> drawn: the wall clock after the first display frame that shows a
  frame (drawn and read back, so the GPU has finished), minus its capture time;
* stages: capture -> received (tracking, sending, the network: stamped by the
  client's network thread), received -> applied (waiting for the display
  tick), applied -> drawn (buffer and rendering), time to render one display
  frame, and the garbage collector's pauses in the measured seconds;
* smoothness: the largest change of any expression parameter (normalised
  units, full range -1..1) between consecutive display frames, and its 99th
  percentile; the performer's own motion is in it too, so compare the buffers.

Bytes on the wire come from the daemon's own recording of what it sent, next
to the same performer video encoded by OpenCV in this run and the cited
per-frame sizes of other face-streaming formats (scripts/wire_formats.py).
The unpaced run serves the file ``--as-fast-as-possible`` to a client that only
decodes, baseline: the tracker alone, in this process, on the same frames.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import wire_formats  # scripts/wire_formats.py, beside this script

import protocol
from facecast_demo.media import read_frames
from facecast_devtools import processes

ROOT = Path(__file__).resolve().parent.parent

OUT = ROOT / "out" / "bench_e2e"


def say(msg: str) -> None:
    print(f"bench_e2e: {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- performer video


def make_video(out: Path, n: int, scenario: str, fps: float = 30.0) -> tuple[Path, float, tuple[int, int]]:
    from tracker_server.synthetic.performer import SyntheticPerformer, write_video

    perf = SyntheticPerformer(scenario, seed=0, fps=fps)
    path = out / f"performer_{scenario}_{n}_{fps:g}fps.avi"
    if not path.exists():
        say(f"rendering {n} frames of the synthetic performer ({scenario!r}, {fps:g} fps) to {path}")
        write_video(perf, path, codec="FFV1", n_frames=n)
    return path, perf.fps, perf.size


def mjpg_copy(frames, fps: float, path: Path) -> Path:
    """A Motion-JPEG AVI as a webcam sends it: quality 90, a restart interval per MCU row."""
    import cv2

    if not path.exists():
        h, w = frames[0].shape[:2]
        vw = cv2.VideoWriter(
            str(path),
            cv2.CAP_FFMPEG,
            cv2.VideoWriter_fourcc(*"MJPG"),
            fps,
            (w, h),
            [cv2.VIDEOWRITER_PROP_RAW_VIDEO, 1],
        )
        for f in frames:
            data = cv2.imencode(
                ".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, 90, cv2.IMWRITE_JPEG_RST_INTERVAL, -(-w // 16)]
            )[1]
            vw.write(data.reshape(1, -1))
        vw.release()
    return path


def video_sizes(frames, fps: float, out: Path, lossless: Path) -> list[tuple[str, float]]:
    """Bytes per frame of the performer video under OpenCV's encoders available here."""
    import cv2

    rows = []
    h, w = frames[0].shape[:2]
    rows.append(("raw BGR frames", float(w * h * 3)))
    rows.append(("FFV1 lossless (the tracked file itself)", lossless.stat().st_size / len(frames)))
    for fourcc, ext, name in (
        ("MJPG", "avi", "Motion JPEG (OpenCV MJPG)"),
        ("mp4v", "mp4", "MPEG-4 Part 2 (OpenCV mp4v)"),
        ("VP80", "avi", "VP8 (OpenCV VP80)"),
    ):
        path = out / f"codec_{fourcc}.{ext}"
        vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
        if not vw.isOpened():
            continue
        for f in frames:
            vw.write(f)
        vw.release()
        if path.exists() and path.stat().st_size > 0:
            rows.append((name, path.stat().st_size / len(frames)))
    return rows


# --------------------------------------------------------------------------- client side


class Timings:
    """Per-frame timing collected by the in-process client (wall-clock seconds)."""

    def __init__(self, loop_now):
        self.loop_now = loop_now  # the loop's clock, to place arrival stamps
        self.capture: dict[int, int] = {}  # index -> capture time, us
        self.received: dict[int, float] = {}  # index -> wall time off the socket
        self.arrival: dict[int, float] = {}  # index -> loop time off the socket (as played)
        self.applied: dict[int, float] = {}  # index -> wall time applied
        self.drawn: dict[int, float] = {}  # index -> wall time first drawn
        self.highest_drawn = -1
        self.lost = 0
        self.render_ms: list[float] = []  # per display frame: update, draw, read back
        self.shown: list[np.ndarray] = []  # per display frame: the parameters drawn
        self.gc_ms: list[float] = []

    def sink(self, frame, calibration) -> None:
        wall = time.time()
        self.capture[frame.index] = frame.t_us
        self.applied[frame.index] = wall
        self.arrival[frame.index] = frame.arrival
        self.received[frame.index] = wall - (self.loop_now() - frame.arrival)
        self.lost += frame.lost

    def drew(self, index: int | None, wall: float) -> None:
        if index is None or index <= self.highest_drawn:
            return
        for i in range(self.highest_drawn + 1, index + 1):
            if i in self.capture and i not in self.drawn:
                self.drawn[i] = wall
        self.highest_drawn = index

    def latencies_ms(self, which: dict[int, float]) -> np.ndarray:
        return np.array([(which[i] - self.capture[i] / 1e6) * 1e3 for i in sorted(which)])

    def between_ms(self, a: dict[int, float], b: dict[int, float]) -> np.ndarray:
        return np.array([(b[i] - a[i]) * 1e3 for i in sorted(b) if i in a])

    def jumps(self) -> np.ndarray:
        """Largest change of any expression parameter between consecutive display frames."""
        if len(self.shown) < 2:
            return np.zeros(0)
        d = np.abs(np.diff(np.array(self.shown), axis=0))
        return np.nanmax(d.reshape(len(d), -1), axis=1)

    def write_arrivals(self, path: Path) -> None:
        """capture_us, arrival_s (loop clock) per applied frame: a recorded arrival pattern."""
        with open(path, "w") as f:
            f.write("capture_us,arrival_s\n")
            for i in sorted(self.arrival):
                f.write(f"{self.capture[i]},{self.arrival[i]:.6f}\n")


class _GcTimer:
    """Durations of the garbage collector's runs, via gc.callbacks."""

    def __init__(self, out: list):
        self.out, self.t0 = out, None

    def __call__(self, phase, info):
        if phase == "start":
            self.t0 = time.perf_counter()
        elif self.t0 is not None:
            self.out.append((time.perf_counter() - self.t0) * 1e3)


def run_client(
    port: int, seconds: float, *, draw: bool, warmup: float = 1.0, fps: int = 60, delay_s: float | None = None
) -> tuple[Timings, dict]:
    """Connect, play for ``warmup + seconds``, return timings of the last ``seconds``.

    The loop is the client's headless loop (animation_client.gl.window) with timing hooks.
    """
    import gc

    from animation_client.app import RenderLead, prepare_realtime
    from animation_client.input.network import NetSource
    from animation_client.playback.decoder import Decoder
    from animation_client.playback.pacing import DisplayClock
    from animation_client.playback.player import Player
    from animation_client.playback.timeline import Playback, PlaybackConfig

    source = NetSource("127.0.0.1", port, wait=True, backoff=(0.1, 0.5), rcvbuf=1 << 22)
    decoder = Decoder()
    t0 = time.monotonic()
    timings = Timings(lambda: time.monotonic() - t0)
    player = Player(source, decoder, Playback(PlaybackConfig(delay_s=delay_s)), warn=lambda t: say(t))
    fw = win = None
    if draw:
        import pyglet

        pyglet.options["headless"] = True
        from animation_client.app import CANVAS, load_morph
        from animation_client.faces.cartoon import CartoonFace, preset
        from animation_client.faces.morph_face import MorphFace
        from animation_client.gl.view import CartoonView, FaceWindow, MorphView, open_window

        texture, conf = load_morph()
        views = [
            CartoonView(CartoonFace(preset("standard"), rng=np.random.default_rng(0))),
            MorphView(MorphFace(conf, cells=80, canvas=CANVAS), texture, CANVAS),
        ]
        win = open_window(512 * 2, 512, headless=True)
        fw = FaceWindow(win, views, 512, overlay=False)
    lead = RenderLead()
    clock = DisplayClock(1.0 / fps, start=time.monotonic() - t0)
    prepare_realtime()
    gc_timer = _GcTimer(timings.gc_ms)
    started = None
    measuring = False
    display_frames = 0
    measure_from = 0.0
    try:
        while True:
            now = time.monotonic() - t0
            if started is None and decoder.applied > 0:
                started = now
            if started is not None and now - started >= warmup and not measuring:
                decoder.sinks.append(timings.sink)
                gc.callbacks.append(gc_timer)
                measuring, measure_from = True, now
            if started is not None and now - started >= warmup + seconds:
                break
            if now > 60 + warmup + seconds:
                raise RuntimeError("no frames from the daemon within a minute")
            r0 = time.perf_counter()
            sample = player.tick(now, now + lead.lead if fw is not None else None)
            if player.fatal:
                raise RuntimeError(player.fatal)
            if fw is not None:
                fw.update(sample.params, now, sample.pose, sample.eyes)
                fw.draw(sample, player.stats, [])
                fw.read()  # waits for the GPU: the frame is really drawn
                win.flip()
                win.dispatch_events()
                lead.rendered(time.perf_counter() - r0)
                if measuring:
                    timings.render_ms.append((time.perf_counter() - r0) * 1e3)
                    timings.drew(sample.index, time.time())
                    timings.shown.append(sample.params.ravel().copy())
                    display_frames += 1
            if draw:  # ClientWindow.run_stepped's clock
                for t in player.ready:
                    clock.ready(t)
                start = clock.advance(time.monotonic() - t0)
                time.sleep(max(0.0, start - (time.monotonic() - t0)))
            else:
                time.sleep(0.0005)
    finally:
        if gc_timer in gc.callbacks:
            gc.callbacks.remove(gc_timer)
        if win is not None:
            win.close()
        source.close()
    pb = player.playback
    info = {
        "applied": len(timings.applied),
        "lost": timings.lost,
        "seconds": now - measure_from,
        "display_frames": display_frames,
        "dropped": dict(decoder.dropped),
        "delay_ms": 1e3 * pb.delay,
        "jitter_ms": 1e3 * pb.jitter,
        "extrapolated": pb.extrapolated,
        "late": pb.late,
    }
    return timings, info


# --------------------------------------------------------------------------- impairment relay


def serve_relay(target_port: int, loss: float, jitter: float, seed: int) -> int:
    """Run the impairment relay in front of ``127.0.0.1:target_port`` until stdin closes."""
    import asyncio

    from facecast_devtools.impairment import Impairment, TcpRelay, UdpImpairmentRelay

    async def main():
        udp = await UdpImpairmentRelay(
            Impairment(loss=loss, duplicate=0.0, reorder=0.0, jitter=jitter, seed=seed)
        ).start()
        tcp = await TcpRelay(("127.0.0.1", target_port), udp_relay=udp).start()
        print(f"relay listening on {tcp.port}", flush=True)
        await asyncio.get_running_loop().run_in_executor(None, sys.stdin.read)
        await tcp.close()
        udp.close()

    asyncio.run(main())
    return 0


class Relay:
    def __init__(self, target_port: int, log: Path, loss=0.20, jitter=0.050, seed=0):
        import subprocess

        log.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(log, "w")
        self.p = subprocess.Popen(
            [
                sys.executable,
                __file__,
                "--serve-relay",
                str(target_port),
                "--relay-loss",
                str(loss),
                "--relay-jitter",
                str(jitter),
                "--relay-seed",
                str(seed),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._log,
            text=True,
        )
        line = self.p.stdout.readline()
        if not line.startswith("relay listening on"):
            self.stop()
            raise RuntimeError(f"the impairment relay did not start; see {log}")
        self.port = int(line.rsplit(" ", 1)[1])

    def stop(self) -> None:
        try:
            self.p.stdin.close()
            self.p.wait(5)
        except Exception:
            self.p.kill()
            self.p.wait(5)
        self._log.close()


# --------------------------------------------------------------------------- wire


def wire_from_recording(path: Path) -> dict:
    sizes, times = [], []
    with open(path, "rb") as f:
        try:
            for rec in protocol.iter_records(f):
                if len(rec.data) >= 3 and rec.data[2] == int(protocol.PacketType.FRAME):
                    sizes.append(len(rec.data))
                    times.append(rec.t_us)
        except protocol.StreamTruncated:
            pass  # the daemon was stopped mid-write: every complete record counts
    if len(sizes) < 2:
        raise RuntimeError(f"{path}: the daemon recorded {len(sizes)} frames")
    rate = (len(times) - 1) / ((times[-1] - times[0]) / 1e6)
    return {
        "bytes": float(np.mean(sizes)),
        "min": min(sizes),
        "max": max(sizes),
        "fps": rate,
        "frames": len(sizes),
    }


def tracker_only_fps(frames, fps: float) -> float:
    """Frames per second of Pipeline.process alone on decoded frames (no I/O)."""
    from tracker_server.config import TrackerConfig
    from tracker_server.pipeline import Pipeline
    from tracker_server.synthetic.performer import SyntheticPerformer

    perf = SyntheticPerformer("demo")
    pipe = Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high))
    t = time.perf_counter()
    for i, f in enumerate(frames):
        pipe.process(f, round(i * 1e6 / fps))
    return len(frames) / (time.perf_counter() - t)


# --------------------------------------------------------------------------- main


def pct(a: np.ndarray) -> str:
    if len(a) == 0:
        return "n/a"
    p50, p99 = np.percentile(a, [50, 99])
    return f"{p50:.1f} / {p99:.1f}"


def stage_line(t: Timings) -> str:
    rec = t.latencies_ms(t.received)
    wait = t.between_ms(t.received, t.applied)
    after = t.between_ms(t.applied, t.drawn)
    return f"{pct(rec)} / {pct(wait)} / {pct(after)}"


def paced_runs(a, fps: float, rec: Path | None) -> tuple[list[str], dict | None, tuple]:
    """Adaptive and fixed-buffer clients, direct and through the relay, at one camera rate."""
    n = round(a.frames * fps / 30)
    video, vfps, size = make_video(a.out, n, a.scenario, fps)
    served = mjpg_copy(read_frames(video), vfps, a.out / f"served_{a.scenario}_{n}_{fps:g}fps.avi")
    logs = a.out / "logs"
    rows = []
    wire = None
    for network in ("loopback", "impaired"):
        extra = ["--record", str(rec)] if rec is not None and network == "loopback" else []
        say(f"paced runs at {fps:g} fps, {network}: daemon on {served.name}, client drawing offscreen")
        d, port = processes.start_daemon(
            ["--source", f"file:{served}", "--loop", *extra], logs / f"daemon_{fps:g}_{network}.log"
        )
        relay = None
        try:
            if network == "impaired":
                relay = Relay(port, logs / f"relay_{fps:g}.log", loss=0.20, jitter=0.050, seed=1)
                port = relay.port
            modes = (("fixed 33 ms", 0.033), ("adaptive", None))
            runs = {buffer: [] for buffer, _ in modes}
            # The buffers take turns in short runs, so that a busy spell of the shared
            # machine falls on both alike.
            for _ in range(a.rounds):
                for buffer, delay in modes:
                    runs[buffer].append(run_client(port, a.seconds / a.rounds, draw=True, delay_s=delay))
            for buffer, _ in modes:
                ts = [t for t, _ in runs[buffer]]
                infos = [i for _, i in runs[buffer]]
                if a.record_arrivals is not None:
                    a.record_arrivals.mkdir(parents=True, exist_ok=True)
                    ts[0].write_arrivals(
                        a.record_arrivals / f"arrivals_{fps:g}fps_{network}_{buffer.split()[0]}.csv"
                    )

                def cat(f, ts=ts):
                    return np.concatenate([f(t) for t in ts])

                drawn = cat(lambda t: t.latencies_ms(t.drawn))
                jumps = cat(lambda t: t.jumps())
                gc_ms = [g for t in ts for g in t.gc_ms]
                stages = " / ".join(
                    pct(cat(f))
                    for f in (
                        lambda t: t.latencies_ms(t.received),
                        lambda t: t.between_ms(t.received, t.applied),
                        lambda t: t.between_ms(t.applied, t.drawn),
                    )
                )
                rows.append(
                    f"| {fps:g} | {network} | {buffer} | **{pct(drawn)}** | "
                    f"{pct(cat(lambda t: t.latencies_ms(t.applied)))} | {stages} | "
                    f"{pct(cat(lambda t: np.array(t.render_ms)))} | "
                    f"{len(gc_ms)}, max {max(gc_ms, default=0):.1f} | "
                    f"{np.mean([i['delay_ms'] for i in infos]):.1f} / "
                    f"{np.mean([i['jitter_ms'] for i in infos]):.1f} | "
                    f"{np.max(jumps) if len(jumps) else float('nan'):.3f} / "
                    f"{np.percentile(jumps, 99) if len(jumps) else float('nan'):.3f} | "
                    f"{len(drawn)} ({sum(i['extrapolated'] for i in infos)} guessed ticks, "
                    f"{sum(i['late'] for i in infos)} late) |"
                )
                dropped = {}
                for i in infos:
                    for k, v in i["dropped"].items():
                        dropped[k] = dropped.get(k, 0) + v
                if dropped:
                    say(f"client dropped (by reason) at {fps:g} fps {network} {buffer}: {dropped}")
        finally:
            if relay is not None:
                relay.stop()
            d.stop()
        if extra:
            wire = wire_from_recording(rec)
    return rows, wire, (served, vfps, size, video)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--seconds", type=float, default=6.0, help="measured seconds per buffer and network (default 6)"
    )
    ap.add_argument(
        "--rounds", type=int, default=3, help="the buffers take turns in this many runs each (default 3)"
    )
    ap.add_argument("--frames", type=int, default=150, help="performer video length at 30 fps, frames")
    ap.add_argument("--fps", default="30,60", help="camera rates to serve, comma-separated")
    ap.add_argument("--scenario", default="demo")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument(
        "--record-arrivals",
        type=Path,
        metavar="DIR",
        help="write each run's arrival pattern (capture_us, arrival_s) here",
    )
    ap.add_argument("--serve-relay", type=int, metavar="PORT", help=argparse.SUPPRESS)
    ap.add_argument("--relay-loss", type=float, default=0.2, help=argparse.SUPPRESS)
    ap.add_argument("--relay-jitter", type=float, default=0.05, help=argparse.SUPPRESS)
    ap.add_argument("--relay-seed", type=int, default=0, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.serve_relay is not None:
        return serve_relay(a.serve_relay, a.relay_loss, a.relay_jitter, a.relay_seed)
    a.out.mkdir(parents=True, exist_ok=True)
    logs = a.out / "logs"
    rates = [float(x) for x in a.fps.split(",") if x.strip()]

    rec = a.out / "paced.stream"
    rec.unlink(missing_ok=True)
    table = []
    wire = None
    first = None
    for k, fps in enumerate(rates):
        rows, w, media = paced_runs(a, fps, rec if k == 0 else None)
        table += rows
        if k == 0:
            wire, first = w, media
    served, fps, size, video = first
    frames = read_frames(video)
    say(f"encoding the performer video ({len(frames)} frames) with OpenCV")
    codecs = video_sizes(frames, fps, a.out, video)
    say("tracker alone, in this process (baseline)")
    alone = tracker_only_fps(read_frames(served), fps)

    say("unpaced run: daemon --as-fast-as-possible, client decoding only")
    d, port = processes.start_daemon(
        ["--source", f"file:{served}", "--loop", "--as-fast-as-possible"], logs / "daemon_unpaced.log"
    )
    try:
        unpaced, unpaced_info = run_client(port, a.seconds, draw=False)
    finally:
        d.stop()

    e2e_fps = unpaced_info["applied"] / unpaced_info["seconds"]
    lost_pct = 100 * unpaced_info["lost"] / max(1, unpaced_info["applied"] + unpaced_info["lost"])
    per_frame = wire["bytes"]
    ip = per_frame + wire_formats.IPV4_UDP_HEADERS
    vmc = wire_formats.vmc_bundle_bytes()

    lines = []
    add = lines.append
    add(
        f"Machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the end; "
        f"performer {size[0]}x{size[1]} served from Motion JPEG, display 60 Hz, "
        f"{a.seconds:g} s measured per row in {a.rounds} alternating runs."
    )
    add("")
    add(
        "| camera fps | network | buffer | capture -> drawn p50 / p99 ms | capture -> applied "
        "p50 / p99 | stages p50 / p99: capture -> received / -> applied / -> drawn | render ms "
        "p50 / p99 | gc runs, max ms | delay / RFC 3550 jitter at the end (mean of the runs), ms | largest "
        "expression parameter jump between display frames, max / p99 | frames drawn |"
    )
    add("|---|---|---|---|---|---|---|---|---|---|---|")
    lines += table
    add("")
    add("| figure | value |")
    add("|---|---|")
    add(f"| frames sent by the daemon (paced, {fps:g} fps) | {wire['fps']:.1f} /s |")
    add(f"| UDP payload per frame | {per_frame:.1f} B (min {wire['min']}, max {wire['max']}) |")
    add(f"| with IPv4 + UDP headers | {ip:.1f} B |")
    add(
        f"| per second at {fps:g} fps, payload / with headers | {per_frame * fps / 1000:.2f} kB/s / "
        f"{ip * fps / 1000:.2f} kB/s ({ip * fps * 8 / 1000:.1f} kbit/s) |"
    )
    add(
        f"| unpaced end-to-end rate (daemon tracking, client applying) | {e2e_fps:.0f} frames/s "
        f"({lost_pct:.1f} % lost) |"
    )
    add(
        f"| baseline: tracker alone in one process | {alone:.0f} frames/s "
        f"(end to end = {e2e_fps / alone:.2f} x) |"
    )
    add("")
    add("| the same performer, per frame | bytes | x facecast payload |")
    add("|---|---|---|")
    add(f"| facecast frame packet (measured above) | {per_frame:.0f} | 1 |")
    for name, b in codecs:
        add(f"| {name}, this run | {b:,.0f} | {b / per_frame:,.0f} |")
    add(
        f"| VMC protocol bundle, 52 ARKit blendshapes (built with python-osc, this run) | "
        f"{vmc:,} | {vmc / per_frame:.0f} |"
    )
    add(
        f"| ARKit via Live Link Face UDP packet (cited minimum) | "
        f"{wire_formats.LIVE_LINK_FACE_MIN_BYTES} | "
        f"{wire_formats.LIVE_LINK_FACE_MIN_BYTES / per_frame:.1f} |"
    )
    add(
        f"| MPEG-4 FAPs with interpolation (cited, about 70 bits) | "
        f"{wire_formats.FAP_BITS_PER_FRAME / 8:.1f} | "
        f"{wire_formats.FAP_BITS_PER_FRAME / 8 / per_frame:.2f} |"
    )
    print("\n".join(lines))
    if unpaced_info["dropped"]:
        say(f"client dropped (by reason): unpaced {unpaced_info['dropped']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
