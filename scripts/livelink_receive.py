#!/usr/bin/env python3
"""Receive Live Link Face packets and print them as an independent decoder reads them.

    scripts/livelink_receive.py [--port 11111] [--seconds 30] [--show max:JawOpen | last]

Listens on 127.0.0.1:PORT (where Unreal would), decodes every datagram with
``pylivelinkface`` (PyPI; installed with facecast's test extra) and prints how
many arrived, from which subject and device, at what rate, then one packet in
full: every curve name and value, the head rotation and the frame time. With
``--show max:CURVE`` the packet where CURVE was highest, with ``last`` the last.
Use it to see what facecast sends (``--livelink-out 127.0.0.1:PORT``) without
Unreal, or that anything arrives at all.
"""

from __future__ import annotations

import argparse
import math
import socket
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, default=11111)
    ap.add_argument("--seconds", type=float, default=30.0, help="listen this long (default 30)")
    ap.add_argument("--show", default="last", metavar="max:CURVE|last", help="which packet to print")
    a = ap.parse_args(argv)
    try:
        from pylivelinkface import FaceBlendShape, PyLiveLinkFace
    except ImportError:
        print("livelink_receive: needs pylivelinkface: pip install pylivelinkface", file=sys.stderr)
        return 2
    names = [b.name for b in FaceBlendShape]
    if a.show != "last" and (not a.show.startswith("max:") or a.show[4:] not in names):
        print(
            f"livelink_receive: --show is last or max:CURVE, CURVE one of {', '.join(names)}", file=sys.stderr
        )
        return 2
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", a.port))
    sock.settimeout(0.5)
    packets, bad, first, end = [], 0, None, time.monotonic() + a.seconds
    while time.monotonic() < end:
        try:
            data = sock.recv(65536)
        except TimeoutError:
            continue
        try:
            ok, face = PyLiveLinkFace.decode(data)
        except Exception:  # what a broken packet does to this decoder
            bad += 1
            continue
        if not ok:
            bad += 1
            continue
        first = first or time.monotonic()
        packets.append((time.monotonic(), len(data), face))
    sock.close()
    print(f"received {len(packets)} packets ({bad} undecodable) in {a.seconds:g} s")
    if not packets:
        return 1
    span = packets[-1][0] - packets[0][0]
    rate = (len(packets) - 1) / span if span > 0 else 0.0
    _, size, face = packets[-1]
    print(f"subject {face.name!r}, device {face.uuid[1:]}, {size} bytes each, {rate:.1f} packets/s")
    if a.show.startswith("max:"):
        curve = FaceBlendShape[a.show[4:]]
        _, size, face = max(packets, key=lambda p: p[2].get_blendshape(curve))
        print(f"the packet with the highest {curve.name}:")
    fps = face.fps / face._denominator
    t = (face._frames + face._sub_frame) / fps
    hms = time.strftime("%H:%M:%S", time.gmtime(t)) + f".{int(t % 1 * 1000):03d}"
    print(
        f"frame time: frame {face._frames} + {face._sub_frame:.4f} at {face.fps}/{face._denominator} fps "
        f"= {hms} (time of day)"
    )
    for b in FaceBlendShape:
        v = face.get_blendshape(b)
        extra = f"  ({math.degrees(v):+.2f} deg)" if b.value >= 52 else ""
        print(f"  {b.value:2d} {b.name:20s} {v:8.4f}{extra}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
