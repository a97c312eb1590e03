#!/usr/bin/env python3
"""Frame packet size and encode+decode throughput, against json and msgpack of the same frame.

    python scripts/bench_protocol.py [--seconds 1.0]

Everything is measured in this run on this machine; the ratios are what to compare.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import msgpack
import numpy as np

import protocol as p
from protocol.frame import Eyes, EyeState, HeadPose


def rate(fn, seconds: float, repeats: int = 5) -> float:
    """Median calls per second over ``repeats`` timed runs of about ``seconds`` / repeats each."""
    n = 1000
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    per = (time.perf_counter() - t0) / n
    n = max(1000, int(seconds / repeats / per))
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        rates.append(n / (time.perf_counter() - t0))
    return statistics.median(rates)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=1.0, help="time per measurement")
    a = ap.parse_args(argv)

    rng = np.random.default_rng(1)
    params = rng.uniform(-1, 1, (14, 2))
    pose = HeadPose(5.5, -2.0, 1.25, 12.3, -4.5, 1.02)
    frame = p.FramePacket.from_params(1234, 987_654_321, 3, params)
    framep = p.FramePacket.from_params(1234, 987_654_321, 3, params, head_pose=pose)
    eyes = Eyes(EyeState(0.82, (-6.5, 3.0)), EyeState(0.79, (-5.5, 3.0)))
    framee = p.FramePacket.from_params(1234, 987_654_321, 3, params, head_pose=pose, eyes=eyes)
    key = p.derive_connection_key(b"pre-shared key", b"\x01" * 8, bytes(16), bytes(16))
    signed = p.sign_frame(key, 1234, frame)

    # The same information, the way a quick implementation would send it.
    as_dict = {
        "seq": 1234,
        "t_us": 987_654_321,
        "epoch": 3,
        "valid": frame.valid,
        "predicted": frame.predicted,
        "params": [[round(h, 4), round(v, 4)] for h, v in params[list(p.EXPRESSION)]],
    }
    as_json = json.dumps(as_dict).encode()
    as_msgpack = msgpack.packb(as_dict)

    print("frame packet size (bytes)")
    print(f"  facecast v2                   {len(p.encode(frame)):5d}")
    print(f"  facecast v2 + head pose       {len(p.encode(framep)):5d}")
    print(f"  facecast v2 + auth tag        {len(signed):5d}")
    print(f"  facecast v2 + pose + auth     {len(p.sign_frame(key, 1, framep)):5d}")
    print(f"  facecast v2 + pose + eyes + auth {len(p.sign_frame(key, 1, framee)):2d}")
    print(f"  json (same fields)            {len(as_json):5d}")
    print(f"  msgpack (same fields)         {len(as_msgpack):5d}")

    dec, enc = p.decode, p.encode
    ours = rate(lambda: dec(enc(frame)), a.seconds)
    ours_pose = rate(lambda: dec(enc(framep)), a.seconds)
    ours_eyes = rate(lambda: dec(enc(framee)), a.seconds)
    ours_full = rate(lambda: dec(enc(frame)).params, a.seconds)
    j = rate(lambda: json.loads(json.dumps(as_dict)), a.seconds)
    m = rate(lambda: msgpack.unpackb(msgpack.packb(as_dict)), a.seconds)
    sign = rate(lambda: p.sign_frame(key, 1234, frame), a.seconds)

    print("\nencode+decode round trips per second (one core, median of 5)")
    print(f"  facecast v2                   {ours:10,.0f}")
    print(f"  facecast v2 + head pose       {ours_pose:10,.0f}")
    print(f"  facecast v2 + pose + eyes     {ours_eyes:10,.0f}")
    print(f"  facecast v2 + floats (.params){ours_full:10,.0f}")
    print(f"  json                          {j:10,.0f}   facecast is {ours / j:5.1f}x faster")
    print(f"  msgpack                       {m:10,.0f}   facecast is {ours / m:5.1f}x faster")
    print(f"  HMAC-SHA256 sign (per frame)  {sign:10,.0f}")
    print(f"\naim >= 200,000 round trips/s: {'met' if ours >= 200_000 else 'NOT met'} ({ours:,.0f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
