#!/usr/bin/env python3
"""Benchmark rooms: one performer through a NATS broker to 1, 100 and 1,000 subscriptions.

    python scripts/bench_nats.py                       # 30 and 60 fps; 1, 100, 1000 subscriptions
    python scripts/bench_nats.py --subs 1 100 --fps 30 --seconds 5 --topology single

For every (topology, fps, subscriptions) a fresh publisher runs as a subprocess:
the daemon with the tests' stand-in tracker (8x8 frames, so the tracker's cost
does not mix in), signing frames with a key and publishing them with
``--publish``-equivalent settings into a real ``nats-server`` on loopback. One
subscription is a viewer process of its own; the rest are spread over
``--procs`` subscriber processes (each one NATS connection holding its share
of subscriptions to the performer's frame subject, every subscription getting
every frame). In the same run, this
process holds a direct session with the same daemon and receives its UDP
datagrams: the baseline.

Reported per run: capture -> received latency p50/p99 (the frame's capture
timestamp against the receiving process's clock when the message is handed
to the subscription; same machine, same clock) through the broker, over all
subscriptions and for the one viewer that is a process of its own holding a
single subscription, as a real viewer does (the others share 4 processes, so
each also waits for the Python callbacks of its neighbours), and over direct
UDP; frames per subscription; frames lost (gaps in the sequence within
each subscription's window, summed over all); publisher drops. Topology
``single`` is one server; ``cluster`` is three servers joined by routes, the
publisher on node 1 and the subscriber processes alternating between nodes 2
and 3 (the one-subscription viewer on node 3), so every frame crosses a route.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from facecast_devtools.processes import wait_listening

# This checkout first for the child processes (a worktree beside the installed one).
ROOT = Path(__file__).resolve().parent.parent

FRAME = struct.Struct("<3xBHI")  # flags/epoch, seq, capture time (protocol.md, frame offsets 3..9)
KEY = b"bench key"

PUBLISHER = r"""
import asyncio, sys
sys.setswitchinterval(0.0005)
from tracker_server.daemon.network_only import make_daemon
from protocol import rooms
from tracker_server.daemon.room_publisher import RoomPublisher
from tracker_server.cli.serve import serve
from tracker_server.daemon.session_server import Limits
d = make_daemon(fps={fps!r}, psk={key!r}, limits=Limits(max_clients=8, max_pending=8))
d.room = RoomPublisher(rooms.parse_server_url({url!r}), "bench", "p1", session_id=d.session_id,
                       psk={key!r})
asyncio.run(serve(d))
"""


# ---------------------------------------------------------------------------- subscriber process


async def subscriber(url: str, subject: str, n: int) -> None:
    """Hold ``n`` subscriptions; 'go' on stdin starts the window, 'stop' ends it; JSON out."""
    import nats

    nc = await nats.connect(url, pending_size=1 << 20)
    recs = [[] for _ in range(n)]
    live = [False]

    def make_cb(rec):
        async def cb(msg):
            if live[0]:
                now = time.time_ns() // 1000
                _, seq, t = FRAME.unpack_from(msg.data)
                rec.append((seq, (now - t) % (1 << 32)))

        return cb

    for rec in recs:
        await nc.subscribe(subject, cb=make_cb(rec), pending_msgs_limit=1 << 16)
    await nc.flush()
    print("ready", flush=True)
    loop = asyncio.get_running_loop()
    await loop.run_in_executor(None, sys.stdin.readline)
    live[0] = True
    await loop.run_in_executor(None, sys.stdin.readline)
    live[0] = False
    await nc.close()
    lat, counts, lost, disorder = [], [], 0, 0
    for rec in recs:
        counts.append(len(rec))
        seqs = [s for s, _ in rec]
        for a, b in zip(seqs, seqs[1:]):
            d = (b - a) % 65536
            if d == 0 or d > 32768:
                disorder += 1
            else:
                lost += d - 1
        lat.extend(v for _, v in rec)
    a = np.asarray(lat, float) / 1e3 if lat else np.zeros(1)
    # Percentiles of a sample of at most 100k (enough for p99 and cheap to send).
    if len(a) > 100_000:
        a = np.random.default_rng(0).choice(a, 100_000, replace=False)
    print(
        json.dumps({"counts": counts, "lost": lost, "disorder": disorder, "lat_ms": np.round(a, 3).tolist()}),
        flush=True,
    )


# ---------------------------------------------------------------------------- the direct baseline


class DirectClient(asyncio.DatagramProtocol):
    """A direct session with the daemon (HELLO, AUTH, SUBSCRIBE) recording UDP arrivals."""

    def __init__(self):
        self.rec: list[tuple[int, int]] = []
        self.live = False

    def datagram_received(self, data, addr):
        if self.live and len(data) >= 10:
            now = time.time_ns() // 1000
            _, seq, t = FRAME.unpack_from(data)
            self.rec.append((seq, (now - t) % (1 << 32)))

    async def open(self, port: int):
        from protocol.connection import ClientSession, Failed, Ready
        from protocol.session_asyncio import SessionStream

        stream = await SessionStream.open(
            "127.0.0.1", port, ClientSession(os.urandom(16), psk=KEY, peer="bench-nats", handshake_timeout=10)
        )
        self.w = stream.writer
        ready = None
        async for ev in stream:
            if isinstance(ev, Failed):
                raise SystemExit(f"the direct client's session failed: {ev.message}")
            if isinstance(ev, Ready):
                ready = ev
                break
        if ready is None:
            raise SystemExit("the direct client's session failed: connection closed")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sock.bind(("127.0.0.1", 0))
        self.udp, _ = await asyncio.get_running_loop().create_datagram_endpoint(lambda: self, sock=sock)
        stream.session.subscribe(sock.getsockname()[1])
        stream.flush()
        self._drain = asyncio.create_task(self._read(stream))

    async def _read(self, stream):
        async for _ in stream:  # what the daemon pushes is not measured here
            pass

    def close(self):
        self.udp.close()
        self.w.close()
        self._drain.cancel()


# ---------------------------------------------------------------------------- one run


def start_publisher(url: str, fps: float) -> tuple[subprocess.Popen, int]:
    code = PUBLISHER.format(fps=fps, key=KEY, url=url)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen([sys.executable, "-c", code], env=env, stderr=subprocess.PIPE, text=True)
    port = wait_listening(p, 30)
    if port is not None:
        return p, port
    p.kill()
    raise SystemExit("the publisher did not start")


def pcts(a) -> tuple[float, float]:
    a = np.asarray(a, float)
    return (float(np.percentile(a, 50)), float(np.percentile(a, 99))) if len(a) else (0.0, 0.0)


async def run_one(servers, fps: float, subs: int, procs: int, seconds: float) -> dict:
    pub_url = servers[0].url
    sub_urls = [s.url for s in servers[1:]] or [pub_url]
    pub, port = start_publisher(pub_url, fps)
    # One subscription is a viewer of its own (a process holding only it, on the last node);
    # the others are the load, spread over ``procs`` processes.
    load = subs - 1
    procs = max(1, min(procs, load)) if load else 0
    share = [load // procs + (1 if i < load % procs else 0) for i in range(procs)] + [1]
    children = []
    direct = DirectClient()
    try:
        for i, n in enumerate(share):
            c = await asyncio.create_subprocess_exec(
                sys.executable,
                __file__,
                "--role",
                "sub",
                "--url",
                sub_urls[-1] if i == len(share) - 1 else sub_urls[i % len(sub_urls)],
                "--subject",
                "facecast.bench.f.p1",
                "--n",
                str(n),
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                limit=1 << 26,
            )
            children.append(c)
        for c in children:
            line = await asyncio.wait_for(c.stdout.readline(), 30)
            assert line.strip() == b"ready", line
        await direct.open(port)
        await asyncio.sleep(1.0)  # every path running before the window opens
        for c in children:
            c.stdin.write(b"go\n")
        direct.live = True
        await c.stdin.drain()
        await asyncio.sleep(seconds)
        direct.live = False
        for c in children:
            c.stdin.write(b"stop\n")
        results = [json.loads((await asyncio.wait_for(c.stdout.readline(), 60)).decode()) for c in children]
        for c in children:
            await c.wait()
    finally:
        direct.close()
        for c in children:
            if c.returncode is None:
                c.kill()
        pub.terminate()
        try:
            pub.wait(10)
        except subprocess.TimeoutExpired:
            pub.kill()
    counts = [n for r in results for n in r["counts"]]
    lat = np.concatenate([np.asarray(r["lat_ms"]) for r in results])
    dseq = [s for s, _ in direct.rec]
    dlost = sum(((b - a) % 65536) - 1 for a, b in zip(dseq, dseq[1:]))
    return {
        "fps": fps,
        "subs": subs,
        "procs": procs,
        "broker": pcts(lat),
        "viewer": pcts(results[-1]["lat_ms"]),
        "direct": pcts([v / 1e3 for _, v in direct.rec]),
        "frames_min": min(counts),
        "frames_max": max(counts),
        "direct_frames": len(direct.rec),
        "lost": sum(r["lost"] for r in results),
        "disorder": sum(r["disorder"] for r in results),
        "direct_lost": dlost,
    }


async def main_async(args) -> None:
    from facecast_devtools.nats_server import NatsServer, start_cluster

    print(
        f"bench_nats: {args.seconds:g} s per run, subscriptions over up to {args.procs} "
        f"processes, signed 40-byte frames, {os.cpu_count()} cores",
        flush=True,
    )
    print(
        "| topology | fps | subscriptions | load processes | broker, all subscriptions p50 / p99 "
        "(ms) | broker, the one-subscription viewer p50 / p99 (ms) | direct UDP p50 / p99 (ms) "
        "| frames per subscription | lost (broker / direct) | out of order |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for topo in args.topology:
        servers = [NatsServer().start()] if topo == "single" else start_cluster(3)
        try:
            for fps in args.fps:
                for subs in args.subs:
                    r = await run_one(servers, fps, subs, args.procs, args.seconds)
                    b, f, d = r["broker"], r["viewer"], r["direct"]
                    print(
                        f"| {topo} | {fps:g} | {subs} | {r['procs']} | {b[0]:.2f} / {b[1]:.2f} "
                        f"| {f[0]:.2f} / {f[1]:.2f} | {d[0]:.2f} / {d[1]:.2f} | {r['frames_min']}-{r['frames_max']} "
                        f"(direct {r['direct_frames']}) | {r['lost']} / {r['direct_lost']} "
                        f"| {r['disorder']} |",
                        flush=True,
                    )
        finally:
            for s in servers:
                s.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--role", default="bench", choices=("bench", "sub"), help=argparse.SUPPRESS)
    ap.add_argument("--url", help=argparse.SUPPRESS)
    ap.add_argument("--subject", help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--subs", type=int, nargs="+", default=[1, 100, 1000])
    ap.add_argument("--fps", type=float, nargs="+", default=[30.0, 60.0])
    ap.add_argument("--procs", type=int, default=4, help="subscriber processes (default 4)")
    ap.add_argument("--seconds", type=float, default=5.0, help="measurement window per run")
    ap.add_argument("--topology", nargs="+", default=["single", "cluster"], choices=("single", "cluster"))
    args = ap.parse_args()
    if args.role == "sub":
        asyncio.run(subscriber(args.url, args.subject, args.n))
    else:
        asyncio.run(main_async(args))


if __name__ == "__main__":
    main()
