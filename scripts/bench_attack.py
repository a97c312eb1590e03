#!/usr/bin/env python3
"""Attacks with figures: the daemon's handshakes under message batching, rooms, VTube Studio.

    python scripts/bench_attack.py                  # stand-in tracker (network path alone)
    python scripts/bench_attack.py --real           # the real daemon on the synthetic performer
    python scripts/bench_attack.py --attackers 16 --handshakes 100
    python scripts/bench_attack.py --case names     # a room viewer and 20,000 made-up names
    python scripts/bench_attack.py --case relay     # a keyed performer relayed under other names
    python scripts/bench_attack.py --case vts       # the tracker while a VTS server floods it
    python scripts/bench_attack.py --case texture   # a small texture that declares gigapixels
    python scripts/bench_attack.py --case mjpeg     # Motion JPEG restart markers that lie
    python scripts/bench_attack.py --case times     # forged capture times without a key

The room and VTube Studio cases are in scripts/bench_attack_rooms_vts.py, the lying inputs in
scripts/bench_attack_inputs.py; PYTHONPATH=OTHER_CHECKOUT measures another checkout's code.

Each attacker connects, sends HELLO and then thousands of STATUS_REQUESTs in
single 64 KiB writes, reads whatever comes back and reconnects, for the whole
measurement. Meanwhile a well-behaved client opens fresh sessions one after
another and times HELLO -> WELCOME. The baseline is the same handshakes with no
attacker, measured in the same run against the same daemon. Figures only; the
behaviour is asserted in tests/test_daemon_attacks.py.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import time

import numpy as np
from bench_daemon import start_daemon  # scripts/bench_daemon.py, beside this script

import protocol
from protocol import MessageReader, frame_message

HELLO = frame_message(protocol.encode(protocol.Hello(nonce=bytes(16), peer="bench")))
ASK = frame_message(protocol.encode(protocol.StatusRequest()))
BATCH = HELLO + ASK * ((65536 - len(HELLO)) // len(ASK))


async def handshake_ms(port: int) -> float:
    t0 = time.perf_counter()
    try:
        r, w = await asyncio.wait_for(asyncio.open_connection("127.0.0.1", port), 10)
    except (TimeoutError, OSError):
        return float("inf")
    w.write(frame_message(protocol.encode(protocol.Hello(nonce=os.urandom(16), peer="bench"))))
    mr = MessageReader()
    try:
        while True:
            data = await asyncio.wait_for(r.read(65536), 10)
            if not data:
                return float("inf")
            for chunk in mr.feed(data):
                if isinstance(protocol.decode(chunk), protocol.Welcome):
                    return (time.perf_counter() - t0) * 1e3
    except (TimeoutError, OSError):
        return float("inf")  # no WELCOME within 10 s (counted as over 100 ms)
    finally:
        w.close()


async def attacker(port: int, stop: asyncio.Event, tally: dict) -> None:
    while not stop.is_set():
        try:
            r, w = await asyncio.open_connection("127.0.0.1", port)
        except OSError:
            tally["refused"] += 1
            await asyncio.sleep(0.01)
            continue
        tally["connections"] += 1
        w.write(BATCH)
        w.write(ASK * 4096)
        tally["requests"] += len(BATCH) // len(ASK) + 4096
        try:
            while not stop.is_set():
                data = await asyncio.wait_for(r.read(1 << 20), 2)
                if not data:
                    break
                tally["reply_bytes"] += len(data)
        except (TimeoutError, ConnectionError):
            pass
        w.close()


async def measure(port: int, n: int) -> list[float]:
    out = []
    for _ in range(n):
        out.append(await handshake_ms(port))
        await asyncio.sleep(0.02)
    return out


def summary(ms: list[float]) -> str:
    a = np.asarray(ms)
    a = np.where(np.isfinite(a), a, 10_000.0)  # a handshake that never completed: 10 s
    return (
        f"p50 {np.percentile(a, 50):7.2f} ms  p99 {np.percentile(a, 99):7.2f} ms  "
        f"max {a.max():7.2f} ms  over 100 ms: {(a > 100).sum()} of {len(a)}"
    )


async def attack(port: int, n: int, seconds: float) -> None:
    """The attackers, in their own process (as they would be on their own machine)."""
    stop = asyncio.Event()
    tally = dict(connections=0, requests=0, reply_bytes=0, refused=0)
    tasks = [asyncio.create_task(attacker(port, stop, tally)) for _ in range(n)]
    await asyncio.sleep(seconds)
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    print(" ".join(f"{k}={v}" for k, v in tally.items()), flush=True)


async def run(port: int, args) -> int:
    base = await measure(port, args.handshakes)
    seconds = 1.0 + args.handshakes * 0.15
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        __file__,
        "--attack-port",
        str(port),
        "--attackers",
        str(args.attackers),
        "--attack-seconds",
        str(seconds),
        stdout=asyncio.subprocess.PIPE,
    )
    await asyncio.sleep(0.8)  # the attack is under way
    t0 = time.monotonic()
    under = await measure(port, args.handshakes)
    took = time.monotonic() - t0
    out, _ = await proc.communicate()
    if proc.returncode:
        raise SystemExit("the attacker process failed")
    tally = {k: int(v) for k, v in (kv.split("=") for kv in out.decode().split())}
    print(
        f"daemon: {'real tracker' if args.real else 'stand-in tracker'}, "
        f"{args.attackers} attackers, {args.handshakes} fresh handshakes per phase"
    )
    print(f"  baseline (no attack)  {summary(base)}")
    print(f"  under attack          {summary(under)}")
    p99 = [np.percentile(np.where(np.isfinite(x), x, 10_000.0), 99) for x in (under, base)]
    print(f"  ratio p99 attack/baseline: {p99[0] / p99[1]:.2f}")
    print(
        f"  attack: {tally['connections']} connections, {tally['requests']:,} STATUS_REQUESTs "
        f"sent in {seconds:.1f} s (handshakes measured over {took:.1f} s of it), "
        f"{tally['reply_bytes']:,} bytes of replies received"
    )
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--case",
        choices=("handshake", "names", "relay", "vts", "texture", "mjpeg", "times"),
        default="handshake",
        help="which attack (default: handshakes under message batching)",
    )
    ap.add_argument("--names", type=int, default=20_000, help="--case names: made-up names")
    ap.add_argument("--seconds", type=float, default=6.0, help="--case vts: seconds per phase")
    ap.add_argument("--real", action="store_true", help="the real tracker daemon (synthetic)")
    ap.add_argument("--attackers", type=int, default=8)
    ap.add_argument("--handshakes", type=int, default=60)
    ap.add_argument("--attack-port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--attack-seconds", type=float, default=10.0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.attack_port:
        asyncio.run(attack(args.attack_port, args.attackers, args.attack_seconds))
        return 0
    if args.case in ("texture", "mjpeg", "times"):
        from bench_attack_inputs import run_case as run_input_case

        return run_input_case(args.case)
    if args.case != "handshake":
        from bench_attack_rooms_vts import run_case

        return run_case(args.case, args)
    dargs = argparse.Namespace(network_only=not args.real, send_delay=0.0, scenario="demo")
    proc, port = start_daemon(dargs)
    try:
        return asyncio.run(run(port, args))
    finally:
        proc.terminate()
        proc.wait(10)


if __name__ == "__main__":
    sys.exit(main())
