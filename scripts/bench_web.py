#!/usr/bin/env python3
"""The browser viewer's figures on loopback: capture to drawn, frame rate, bytes, cost per viewer.

    python scripts/bench_web.py                  # a few minutes; prints Markdown tables
    python scripts/bench_web.py --seconds 10 --viewers 100

1. **In the browser.** The synthetic performer is rendered to video and served
   from a Motion-JPEG copy by ``tracker-server serve --source file:VIDEO --loop
   --web 127.0.0.1:0`` (a separate process), as scripts/bench_e2e.py does; headless
   chromium (Debian's, through Playwright) opens the page with ``#measure``. Capture
   to drawn uses bench_e2e's clock method: the page's wall clock
   (``performance.timeOrigin + performance.now()``) after the first display frame
   that shows a frame, read back (one pixel: the canvas has really drawn it), minus
   the frame's capture time, which the daemon stamps on its wall clock (one
   machine, one clock). The page's frame rate is the display loop's
   (requestAnimationFrame) with no throttling and with Chromium's CPU throttling
   at 4x (DevTools' ``Emulation.setCPUThrottlingRate``, its "mid-range phone"
   preset). Baseline in the same run against the same daemon: the Python client
   (bench_e2e's instrumented client, drawing offscreen at 60 Hz).
2. **Bytes per frame** over the WebSocket: the payload the page received per
   message, plus the 2-byte WebSocket header of a short unmasked message, plus
   TCP/IPv4 headers with timestamps (52 bytes) when each frame is its own segment.
3. **Server cost per viewer.** The daemon's network path alone (its stand-in
   tracker at 30 fps, as ``bench_daemon.py --network-only``) with no viewer, then
   100 UDP clients and 100 WebSocket viewers (the page's session, from Python), in
   alternating rounds: the daemon's CPU per frame (its status' ``cpu_seconds``
   over frames sent), the send jitter against the frame clock from its status
   (UDP: to the last datagram; WebSocket: to the last viewer's write), and what
   the clients measured (arrival minus capture).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import bench_daemon  # scripts/bench_daemon.py and bench_e2e.py, beside this script
import bench_e2e
import numpy as np

import protocol
from facecast_devtools.browser import CHROMIUM, CHROMIUM_ARGS
from protocol.connection import ClientSession, Ready

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "out" / "bench_web"
TCP_IP_HEADERS = 52
WS_HEADER = 2


def say(msg: str) -> None:
    print(f"bench_web: {msg}", file=sys.stderr, flush=True)


def pct(a) -> str:
    a = np.asarray(a, float)
    if not len(a):
        return "n/a"
    p50, p99 = np.percentile(a, [50, 99])
    return f"{p50:.1f} / {p99:.1f}"


# --------------------------------------------------------------------------- 1. the browser


def start_serve(video: Path, log: Path) -> tuple[subprocess.Popen, int, str]:
    import re

    cmd = [sys.executable, "-m", "tracker_server", "serve", "--source", f"file:{video}", "--loop"]
    cmd += ["--listen", "127.0.0.1:0", "--web", "127.0.0.1:0"]
    p = subprocess.Popen(cmd, cwd=ROOT, stderr=open(log, "w"), stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        text = log.read_text()
        m = re.search(r"viewer page on (http://\S+/)", text)
        port = re.search(r"listening on [\d.]+:(\d+)", text)
        if m and port:
            return p, int(port.group(1)), m.group(1)
        if p.poll() is not None:
            break
        time.sleep(0.1)
    p.kill()
    raise SystemExit(f"the daemon did not start; see {log}")


async def browser_runs(url: str, seconds: float) -> dict:
    from playwright.async_api import async_playwright

    out: dict = {}
    profile = tempfile.mkdtemp(prefix="facecast-bench-chromium-")
    try:
        async with async_playwright() as pw:
            ctx = await pw.chromium.launch_persistent_context(
                profile,
                executable_path=CHROMIUM,
                args=list(CHROMIUM_ARGS),
                headless=True,
                viewport={"width": 560, "height": 600},
            )
            page = await ctx.new_page()
            await page.goto(url + "#measure")
            deadline = time.monotonic() + 60
            while not await page.evaluate("facecast.stats().places[0]?.applied > 30"):
                if time.monotonic() > deadline:
                    raise SystemExit("the page got no frames within a minute")
                await page.wait_for_timeout(100)
            cdp = await ctx.new_cdp_session(page)
            for rate in (1, 4):
                await cdp.send("Emulation.setCPUThrottlingRate", {"rate": rate})
                await page.wait_for_timeout(1500)  # settle
                await page.evaluate("facecast.takeDrawn()")
                await page.evaluate("facecast.takeDrawMs()")
                s0 = await page.evaluate("facecast.stats()")
                fps = []
                t_end = time.monotonic() + seconds
                while time.monotonic() < t_end:
                    await page.wait_for_timeout(500)
                    fps.append(await page.evaluate("facecast.fps()"))
                drawn = (await page.evaluate("facecast.takeDrawn()"))[0]
                draw_ms = await page.evaluate("facecast.takeDrawMs()")
                s1 = await page.evaluate("facecast.stats()")
                lat = [wall - cap / 1e3 for _, cap, wall in drawn]
                out[rate] = {
                    "drawn_ms": lat,
                    "fps": fps,
                    "frames": s1["places"][0]["applied"] - s0["places"][0]["applied"],
                    "draw_ms": draw_ms,
                    "bytes": (s1["frameBytes"] - s0["frameBytes"]) / max(1, s1["frames"] - s0["frames"]),
                    "dropped": s1["places"][0]["dropped"],
                }
            await ctx.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)  # the browser profile is this run's alone
    return out


# --------------------------------------------------------------------------- 3. cost per viewer

DAEMON = r"""
import asyncio, sys
from tracker_server.cli.serve import serve
from tracker_server.daemon.network_only import make_daemon
from tracker_server.daemon.session_server import Limits
d = make_daemon(fps=30.0, limits=Limits(max_clients=256, max_pending=256))
d.web_address = ("127.0.0.1", 0)
async def main():
    await d.start()
    print(f"tracker-server: listening on 127.0.0.1:{d.port} web {d.web_address[1]}", file=sys.stderr, flush=True)
    await asyncio.Event().wait()
asyncio.run(main())
"""


class WebViewer:
    """The page's session from Python: ClientSession's messages, one per WebSocket message."""

    def __init__(self):
        self.receiver = protocol.FrameReceiver()
        self.indices: list[int] = []
        self.lat_us: list[int] = []

    async def open(self, port: int):
        import websockets

        self.ws = await websockets.connect(f"ws://127.0.0.1:{port}/stream", max_queue=None)
        self.session = ClientSession(os.urandom(16), peer="bench-web")
        self.session.start()
        await self._flush()
        self.task = asyncio.create_task(self.run())

    async def _flush(self):
        for m in protocol.MessageReader().feed(self.session.data_to_send()):
            await self.ws.send(m)

    async def run(self):
        try:
            async for data in self.ws:
                now_us = time.time_ns() // 1000
                if data[2] == 0x01:
                    try:
                        f = self.receiver.receive(data)
                    except protocol.ProtocolError:
                        continue
                    self.indices.append(f.index)
                    self.lat_us.append(now_us - f.t_us)
                    continue
                for ev in self.session.receive_data(protocol.frame_message(data)):
                    if isinstance(ev, Ready):
                        self.receiver.set_session(ev.session_id, key=ev.frame_key, first_index=ev.first_index)
                        self.session.subscribe(1)
                    elif hasattr(ev, "packet") and data[2] == 0x02:
                        self.receiver.set_calibration(ev.packet())
                await self._flush()
        except Exception:
            pass

    def close(self):
        self.task.cancel()


async def cost_round(kind: str, n: int, seconds: float) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen([sys.executable, "-c", DAEMON], env=env, stderr=subprocess.PIPE, text=True)
    line = p.stderr.readline()
    if "listening" not in line:
        p.kill()
        raise SystemExit(f"the stand-in daemon did not start: {line}")
    port, web = int(line.split(":")[2].split()[0]), int(line.split()[-1])
    try:
        probe = bench_daemon.Client()
        await probe.open(port)  # asks for the status; it subscribes too (one UDP client in every round)
        clients = [WebViewer() if kind == "web" else bench_daemon.Client() for _ in range(n)]
        for c in clients:
            await c.open(web if kind == "web" else port)
        deadline = time.monotonic() + 60
        while not all(c.indices for c in clients) or not probe.indices:
            if time.monotonic() > deadline:
                raise SystemExit(f"{kind}: {sum(1 for c in clients if c.indices)}/{n} viewers got frames")
            await asyncio.sleep(0.1)
        await asyncio.sleep(1.0)
        s0 = await probe.status()
        k0 = [len(c.lat_us) for c in clients]
        await asyncio.sleep(seconds)
        s1 = await probe.status()
        lat = (
            np.concatenate([np.asarray(c.lat_us[k:], float) for c, k in zip(clients, k0)] or [np.zeros(0)])
            / 1e3
        )
        frames = s1["frames"]["sent"] - s0["frames"]["sent"]
        jitter = s1["web"]["send_jitter_ms"] if kind == "web" else s1["send_jitter_ms"]
        for c in clients:
            c.close()
        probe.close()
        return {
            "kind": kind,
            "n": n,
            "cpu_ms": 1e3 * (s1["cpu_seconds"] - s0["cpu_seconds"]) / max(frames, 1),
            "jitter": jitter,
            "rx": lat,
            "frames": frames,
            "dropped": s1.get("web", {}).get("frames_dropped_behind", 0),
        }
    finally:
        p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()


# --------------------------------------------------------------------------- main


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="measured seconds per row (default 8)")
    ap.add_argument("--viewers", type=int, default=100, help="viewers of each kind (default 100)")
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds of the cost runs (default 2)")
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()[0]

    video, fps, _ = bench_e2e.make_video(a.out, 150, "demo", 30.0)
    served = bench_e2e.mjpg_copy(bench_e2e.read_frames(video), fps, a.out / "served_demo_150_30fps.avi")
    say(f"serving {served.name} with --web; the page in headless chromium")
    d, port, url = start_serve(served, a.out / "daemon.log")
    try:
        web = asyncio.run(browser_runs(url, a.seconds))
        say("baseline: the Python client against the same daemon, drawing offscreen")
        timings, info = bench_e2e.run_client(port, a.seconds, draw=True)
        py_drawn = timings.latencies_ms(timings.drawn)
    finally:
        d.terminate()
        d.wait(10)

    say(f"server cost: no viewer, {a.viewers} UDP clients, {a.viewers} WebSocket viewers, {a.rounds} rounds")
    rows: dict[str, list[dict]] = {"none": [], "udp": [], "web": []}
    for _ in range(a.rounds):
        for kind, n in (("none", 0), ("udp", a.viewers), ("web", a.viewers)):
            rows[kind].append(asyncio.run(cost_round(kind, n, a.seconds)))

    lines = [
        f"Machine: {os.cpu_count()} CPUs, load average {load0:.1f} at the start and "
        f"{os.getloadavg()[0]:.1f} at the end; {a.seconds:g} s measured per row.",
        "",
        "| viewer | CPU throttling | capture -> drawn p50 / p99 ms | display frame rate, median (min) | script per display frame p50 / p99 ms | frames drawn |",
        "|---|---|---|---|---|---|",
    ]
    for rate in (1, 4):
        w = web[rate]
        lines.append(
            f"| browser (headless chromium, Canvas 2D) | {rate}x | **{pct(w['drawn_ms'])}** | "
            f"{np.median(w['fps']):.0f} ({min(w['fps'])}) fps | {pct(w['draw_ms'])} | {len(w['drawn_ms'])} |"
        )
    lines.append(
        f"| baseline: Python client (OpenGL offscreen, 60 Hz) | - | {pct(py_drawn)} | 60 Hz clock | "
        f"{pct(timings.render_ms)} (update, draw, read back) | {len(py_drawn)} |"
    )
    b = web[1]["bytes"]
    lines += [
        "",
        "| bytes per frame over the WebSocket | value |",
        "|---|---|",
        f"| facecast frame packet (the page's payload per frame message) | {b:.1f} B |",
        f"| with the WebSocket header ({WS_HEADER} B) | {b + WS_HEADER:.1f} B |",
        f"| with TCP/IPv4 headers, one segment a frame ({TCP_IP_HEADERS} B) | {b + WS_HEADER + TCP_IP_HEADERS:.1f} B |",
        f"| per second at 30 fps, on the wire | {(b + WS_HEADER + TCP_IP_HEADERS) * 30 / 1000:.2f} kB/s |",
        "",
        "| daemon (network path, 30 fps) | CPU per frame, ms (rounds) | per viewer, us a frame | send jitter p50 / p99 ms | clients' arrival - capture p50 / p99 ms | frames dropped for viewers behind |",
        "|---|---|---|---|---|---|",
    ]
    base = np.mean([r["cpu_ms"] for r in rows["none"]])
    for kind, name in (
        ("none", "no viewer (baseline)"),
        ("udp", f"{a.viewers} UDP clients"),
        ("web", f"{a.viewers} WebSocket viewers"),
    ):
        rs = rows[kind]
        cpu = [r["cpu_ms"] for r in rs]
        per = (np.mean(cpu) - base) / a.viewers * 1e3 if kind != "none" else 0.0
        jit = " ; ".join(f"{r['jitter']['p50']:.2f} / {r['jitter']['p99']:.2f}" for r in rs)
        rx = pct(np.concatenate([r["rx"] for r in rs])) if kind != "none" else "-"
        lines.append(
            f"| {name} | {np.mean(cpu):.3f} ({', '.join(f'{c:.3f}' for c in cpu)}) | "
            f"{per:.1f} | {jit} | {rx} | {sum(r['dropped'] for r in rs)} |"
        )
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
