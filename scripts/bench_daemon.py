#!/usr/bin/env python3
"""Benchmark the tracker daemon: 1, 10 and 100 subscribed clients on loopback at 30 frames/s.

    python scripts/bench_daemon.py                 # real `tracker-server serve --source synthetic`
    python scripts/bench_daemon.py --clients 1 100 --seconds 20
    python scripts/bench_daemon.py --network-only  # test-double tracker: the network path alone

For each client count a fresh daemon runs as a subprocess; this process opens
that many TCP sessions and UDP sockets, subscribes them all, waits until every
one receives frames, then measures for --seconds. Reported:

- send jitter against the frame clock, from the daemon's status: per frame,
  the time from the frame's tick on the capture clock to the moment its last
  datagram was handed to the kernel, minus the median of that (p50, p99 of
  the absolute deviation; the daemon keeps the last 1024 frames);
- the same for the first client of each frame, and the full latency;
- daemon CPU per frame (process CPU seconds over frames sent, from the status);
- frames lost per client (frames within the common window of indices that a
  client never got).

Baselines measured in the same run: the wake-up lateness of a thread sleeping
to a 30 fps clock in this process during each measurement window (the timer
floor: how late this machine wakes any thread up), and the first client
count's CPU per frame.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from facecast_devtools.processes import wait_listening
from protocol import FrameReceiver, ProtocolError
from protocol.connection import (
    CalibrationReceived,
    ClientSession,
    ErrorReceived,
    Failed,
    Ready,
    StatusReceived,
)
from protocol.session_asyncio import Closed, SessionStream

# This checkout first for the child processes (a worktree beside the installed one).
ROOT = Path(__file__).resolve().parent.parent

FAKE_DAEMON = r"""
import asyncio, sys
sys.setswitchinterval(0.0005)
from tracker_server.daemon.network_only import make_daemon
from tracker_server.cli.serve import serve
from tracker_server.daemon.session_server import Limits
d = make_daemon(fps=30.0, limits=Limits(max_clients=256, max_pending=256),
                send_delay_ms={delay!r})
asyncio.run(serve(d))
"""


def start_daemon(args) -> tuple[subprocess.Popen, int]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if args.network_only:
        code = FAKE_DAEMON.format(delay=args.send_delay)
        cmd = [sys.executable, "-c", code]
    else:
        cmd = [
            sys.executable,
            "-m",
            "tracker_server",
            "--log-level",
            "WARNING",
            "serve",
            "--source",
            f"synthetic:{args.scenario}",
            "--fps",
            "30",
            "--listen",
            "127.0.0.1:0",
            "--max-clients",
            "256",
            "--send-delay",
            str(args.send_delay),
        ]
    p = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    port = wait_listening(p, 60)
    if port is not None:
        return p, port
    p.kill()
    raise SystemExit(f"daemon did not start: {' '.join(cmd)}")


class Client(asyncio.DatagramProtocol):
    def __init__(self):
        self.receiver = FrameReceiver()
        self.indices: list[int] = []
        self.rejected = 0
        self.statuses: asyncio.Queue = asyncio.Queue()
        self.lat_us: list[int] = []
        self.error = None

    def datagram_received(self, data, addr):
        now_us = time.time_ns() // 1000
        try:
            f = self.receiver.receive(data)
        except ProtocolError:
            self.rejected += 1
            return
        self.indices.append(f.index)
        self.lat_us.append(now_us - f.t_us)

    async def open(self, port):
        loop = asyncio.get_running_loop()
        self.stream = await SessionStream.open(
            "127.0.0.1", port, ClientSession(os.urandom(16), peer="bench-daemon")
        )
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 256 * 1024)
        sock.bind(("127.0.0.1", 0))
        self.udp_port = sock.getsockname()[1]
        self.udp, _ = await loop.create_datagram_endpoint(lambda: self, sock=sock)
        self.task = asyncio.create_task(self.read_tcp())

    async def read_tcp(self):
        """Run the session: subscribe once it is established, keep calibrations and statuses."""
        try:
            async for ev in self.stream:
                if isinstance(ev, Ready):
                    self.receiver.set_session(ev.session_id, key=ev.frame_key, first_index=ev.first_index)
                    self.stream.session.subscribe(self.udp_port)
                elif isinstance(ev, CalibrationReceived):
                    self.receiver.set_calibration(ev.packet())
                elif isinstance(ev, StatusReceived):
                    await self.statuses.put(ev.fields)
                elif isinstance(ev, Failed):
                    self.error = ev
                    print(f"bench client refused: {ev.message}", file=sys.stderr)
                elif isinstance(ev, ErrorReceived):
                    print(f"bench client: daemon error {ev.code}: {ev.reason}", file=sys.stderr)
                elif isinstance(ev, Closed) and ev.error is not None:
                    self.error = ev.error
        except ProtocolError as e:  # a calibration push that does not decode
            self.error = e

    async def status(self):
        while not self.statuses.empty():
            self.statuses.get_nowait()
        self.stream.session.request_status()
        self.stream.flush()
        return await asyncio.wait_for(self.statuses.get(), 5)

    def close(self):
        self.udp.close()
        self.stream.writer.close()
        self.task.cancel()


async def run_config(args, n: int) -> dict:
    proc, port = start_daemon(args)
    try:
        clients = [Client() for _ in range(n)]
        for c in clients:
            await c.open(port)
        deadline = time.monotonic() + 60
        while not all(c.indices for c in clients):
            if time.monotonic() > deadline:
                raise SystemExit(f"{sum(1 for c in clients if c.indices)}/{n} clients got frames")
            await asyncio.sleep(0.1)
        await asyncio.sleep(1.0)
        s0 = await clients[0].status()
        start = [len(c.indices) for c in clients]
        floor = await asyncio.to_thread(timer_floor, args.seconds)  # the same window, same machine
        s1 = await clients[0].status()
        end_idx = s1["frames"]["sent"]
        got = []
        for c, k in zip(clients, start):
            window = c.indices[k:]
            got.append(window)
        lo = max(w[0] for w in got)
        hi = min(w[-1] for w in got)
        lost = [len(set(range(lo, hi + 1)) - set(w)) for w in got]
        lat = np.concatenate([np.asarray(c.lat_us[k:]) for c, k in zip(clients, start)]) / 1e3
        frames = s1["frames"]["sent"] - s0["frames"]["sent"]
        cpu = (s1["cpu_seconds"] - s0["cpu_seconds"]) / max(frames, 1)
        rj = np.abs(lat - np.median(lat))
        for c in clients:
            c.close()
        return {
            "clients": n,
            "frames": frames,
            "window": hi - lo + 1,
            "end": end_idx,
            "fps": s1["fps"],
            "jitter": s1["send_jitter_ms"],
            "latency": s1["send_latency_ms"],
            "first": s1["fanout_first_ms"],
            "process": s1["process_ms"],
            "cpu_ms": cpu * 1e3,
            "lost_max": max(lost),
            "lost_total": sum(lost),
            "rejected": sum(c.rejected for c in clients),
            "late": s1["frames"]["late"] - s0["frames"]["late"],
            "dropped": s1["frames"]["dropped"] - s0["frames"]["dropped"],
            "rx_jitter": (float(np.percentile(rj, 50)), float(np.percentile(rj, 99))),
            "rx_latency": float(np.median(lat)),
            "floor": floor,
        }
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


def timer_floor(seconds: float, fps: float = 30.0) -> tuple[float, float]:
    """p50, p99 wake-up lateness (ms) of a thread sleeping to a frame clock, in this process."""
    period = 1.0 / fps
    t0 = time.monotonic()
    late = []
    for i in range(1, int(seconds * fps)):
        due = t0 + i * period
        d = due - time.monotonic()
        if d > 0:
            time.sleep(d)
        late.append(time.monotonic() - due)
    a = np.asarray(late) * 1e3
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def render_cost(scenario: str, n: int = 60) -> float:
    """CPU ms per frame of rendering the synthetic performer (part of the daemon's CPU)."""
    from tracker_server.synthetic.performer import SyntheticPerformer

    perf = SyntheticPerformer(scenario, fps=30.0)
    perf.frame(0)
    t0 = time.process_time()
    for i in range(1, n + 1):
        perf.frame(i)
    return (time.process_time() - t0) / n * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, nargs="+", default=[1, 10, 100])
    ap.add_argument(
        "--seconds",
        type=float,
        default=36.0,
        help="measurement window per client count (>= 34 s fills the daemon's "
        "1024-frame jitter window with steady-state frames only)",
    )
    ap.add_argument("--scenario", default="demo")
    ap.add_argument(
        "--send-delay",
        type=float,
        default=0.0,
        metavar="MS",
        help="the daemon's --send-delay (0: send as soon as tracked)",
    )
    ap.add_argument(
        "--network-only",
        action="store_true",
        help="daemon with the tests' stand-in tracker (8x8 frames): network cost only",
    )
    args = ap.parse_args(argv)
    kind = (
        "network only (stand-in tracker)" if args.network_only else f"real tracker, synthetic:{args.scenario}"
    )
    print(
        f"bench_daemon: {kind}, 30 frames/s, loopback, {args.seconds:.0f} s per run, "
        f"send delay {args.send_delay:g} ms"
    )
    print(
        "baseline per run: the timer floor, a thread in this process sleeping to a 30 fps "
        "clock during the same window (the machine's scheduling noise)"
    )
    if not args.network_only:
        print(
            f"baseline: rendering a synthetic:{args.scenario} frame costs "
            f"{render_cost(args.scenario):.2f} ms CPU (this process; the daemon's capture "
            "thread does the same)"
        )
    rows = []
    for n in args.clients:
        r = asyncio.run(run_config(args, n))
        rows.append(r)
        print(
            f"clients {n:4d}: frames {r['frames']:5d} fps {r['fps']:5.1f} | send jitter p50 "
            f"{r['jitter']['p50']:.3f} p99 {r['jitter']['p99']:.3f} ms | latency capture->last "
            f"send p50 {r['latency']['p50']:.2f} p99 {r['latency']['p99']:.2f} ms (first "
            f"p50 {r['first']['p50']:.2f}) | tracker p50 {r['process']['p50']:.2f} ms | CPU "
            f"{r['cpu_ms']:.2f} ms/frame | lost per client max {r['lost_max']} (total "
            f"{r['lost_total']} of {r['window']}x{n}) rejected {r['rejected']} | capture "
            f"dropped {r['dropped']} late {r['late']} | rx jitter p50 {r['rx_jitter'][0]:.3f} p99 "
            f"{r['rx_jitter'][1]:.3f} ms | timer floor p50 {r['floor'][0]:.3f} p99 "
            f"{r['floor'][1]:.3f} ms",
            flush=True,
        )
    base = rows[0]
    print(
        "ratios against the first run "
        f"({base['clients']} client{'s' if base['clients'] != 1 else ''}) and the timer floor:"
    )
    for r in rows:
        marginal = (
            (r["cpu_ms"] - base["cpu_ms"]) / (r["clients"] - base["clients"]) * 1e3
            if r["clients"] != base["clients"]
            else float("nan")
        )
        print(
            f"  clients {r['clients']:4d}: CPU x{r['cpu_ms'] / base['cpu_ms']:.2f} "
            f"(marginal {marginal:.1f} us per client per frame), send jitter p99 "
            f"x{r['jitter']['p99'] / max(r['floor'][1], 1e-6):.2f} of the run's timer floor "
            "p99; "
            f"aim p99 < 2 ms {'met' if r['jitter']['p99'] < 2 else 'NOT met'}, "
            f"no loss {'met' if r['lost_total'] == 0 else 'NOT met'}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
