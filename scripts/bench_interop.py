#!/usr/bin/env python3
"""Cost of the interop outputs per frame, against a baseline measured in the same run.

    scripts/bench_interop.py [--frames N]

Figures: mapping (params -> weights), VMC bundle encoding through python-osc's
builders for every message (the baseline) and with python-osc-built message
templates (what VmcSender uses; identical bytes), FAP conversion and FAP text
size; datagram sizes. The daemon's outputs: iFacialMocap text and VTube Studio
injection JSON per frame (mapping included), and what the tracker thread pays
to hand a frame to three outputs, each against the VMC path (mapping +
template bundle) measured in the same run. Live Link Face: bytes and encoding
cost per frame (mapping, holding and packing included) against the VMC bundle
of the same frames, both with the eyes measured and without.
"""

from __future__ import annotations

import argparse
import time

from interop import blendshapes as bs
from interop import ifacialmocap, livelink, outputs, vmc, vtube_studio
from interop.measured import OutputFrame
from protocol import HeadPose, fap
from protocol.frame import Eyes, EyeState
from tracker_server.synthetic.expressions import ExpressionScript


def timed(fn, items):
    t = time.perf_counter()
    out = [fn(*a) for a in items]
    return (time.perf_counter() - t) / len(items), out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=600)
    a = ap.parse_args(argv)
    script = ExpressionScript(seed=1, duration=a.frames / 30 + 3)
    params = [script.params(2 + i / 30) for i in range(a.frames)]
    pose = HeadPose(yaw=5.0, pitch=-2.0, roll=1.0)
    m = bs.DEFAULT_MAPPING
    t_map, weights = timed(lambda p: bs.output_weights(p, m), [(p,) for p in params])
    head = (m.head_position, bs.head_rotation(pose, m))
    items = [(w, head, i / 30) for i, w in enumerate(weights)]
    t_osc, dg2 = timed(vmc.encode_frame_python_osc, items)
    t_tpl, dg = timed(vmc.encode_frame, items)
    assert dg == dg2, "template encoder disagrees with python-osc"
    metrics = fap.STANDARD_METRICS
    t_fap, vals = timed(lambda p: fap.frame_to_faps(p, pose, metrics), [(p,) for p in params])
    text = fap.format_fap(fap.FapFile(frames=[fap.FapFrame(i, v) for i, v in enumerate(vals)]))
    t_parse0 = time.perf_counter()
    fap.fap_to_frames(text)
    t_parse = (time.perf_counter() - t_parse0) / a.frames
    # Daemon outputs, each per frame including its own mapping call.
    t_vmc_full, _ = timed(lambda p: vmc.frame_datagram(p, pose, 0.0, m), [(p,) for p in params])
    enc = ifacialmocap.IfmEncoder(m)
    t_ifm, ifm_dg = timed(lambda p: enc.encode(p, pose), [(p,) for p in params])
    import json

    t_vts, vts_msgs = timed(
        lambda p: json.dumps(
            vtube_studio.inject_request(vtube_studio.parameter_values(p, pose, m, (640, 480)), True, 1)
        ),
        [(p,) for p in params],
    )

    class Null:
        def offer(self, frame):
            pass

    outs = outputs.OutputSet([Null(), Null(), Null()])
    import protocol

    packets = [
        protocol.FramePacket.from_params(i, i * 33_333, 0, p, head_pose=pose) for i, p in enumerate(params)
    ]
    t_offer, _ = timed(lambda k: outs.offer(k, k.t_us), [(k,) for k in packets])
    # Live Link Face against the VMC bundle of the same frames (each output's own encoder,
    # as the daemon's output threads run it), without and with the eyes measured.
    eyes = Eyes(EyeState(0.8, (6.0, -3.0)), EyeState(0.75, (5.0, -3.5)))
    rows = {}
    for label, e in (("eyes not measured", None), ("eyes measured", eyes)):
        fr = [
            (OutputFrame(p, pose, i / 30, (640, 480), eyes=e, wall_us=1_700_000_000_000_000 + i * 33_333),)
            for i, p in enumerate(params)
        ]
        # Five interleaved rounds, the best of each: on a shared machine a single pass
        # measures the neighbours as much as the code.
        t_v = t_l = float("inf")
        for _ in range(5):
            vmc_enc, ll_enc = vmc.VmcFrames(m), livelink.LiveLinkEncoder(m)
            tv, dv = timed(vmc_enc.encode, fr)
            tl, dl = timed(ll_enc.encode, fr)
            t_v, t_l = min(t_v, tv), min(t_l, tl)
        rows[label] = (t_v, len(dv[0]), t_l, len(dl[0]))
    print(f"frames                         {a.frames}")
    print(f"mapping params -> weights      {t_map * 1e6:8.1f} us/frame")
    print(f"VMC bundle, all python-osc     {t_osc * 1e6:8.1f} us/frame  (baseline)")
    print(
        f"VMC bundle, python-osc templates {t_tpl * 1e6:6.1f} us/frame  "
        f"(baseline / templates = {t_osc / t_tpl:.1f}x, identical bytes)"
    )
    print(
        f"VMC datagram                   {len(dg[0])} bytes (ARKit only "
        f"{len(vmc.frame_datagram(params[0], pose, 0, bs.Mapping(vrm=False)))}, VRM only "
        f"{len(vmc.frame_datagram(params[0], pose, 0, bs.Mapping(arkit=False)))}; "
        f"Ethernet payload {vmc.ETHERNET_PAYLOAD})"
    )
    print(
        f"VMC at 30 fps                  {len(dg[0]) * 30 / 1024:.1f} KiB/s, "
        f"{(t_map + t_tpl) * 30 * 100:.2f} % of one core"
    )
    print(f"VMC frame, mapping + bundle    {t_vmc_full * 1e6:8.1f} us/frame  (baseline for the outputs)")
    print(
        f"iFacialMocap frame + mapping   {t_ifm * 1e6:8.1f} us/frame  "
        f"({t_ifm / t_vmc_full:.2f}x VMC), {len(ifm_dg[0])} bytes"
    )
    print(
        f"VTube Studio injection + map   {t_vts * 1e6:8.1f} us/frame  "
        f"({t_vts / t_vmc_full:.2f}x VMC), {len(vts_msgs[0])} bytes of JSON"
    )
    print(
        f"hand-over to 3 outputs         {t_offer * 1e6:8.1f} us/frame  "
        f"({t_offer / t_vmc_full:.2f}x VMC; what the tracker thread pays)"
    )
    for label, (t_v, n_v, t_l, n_l) in rows.items():
        print(f"VMC frame, {label:18s}  {t_v * 1e6:8.1f} us/frame, {n_v} bytes  (baseline for Live Link)")
        print(
            f"Live Link frame, {label:18s}{t_l * 1e6:6.1f} us/frame, {n_l} bytes  "
            f"({t_l / t_v:.2f}x VMC's time, {n_l / n_v:.2f}x its bytes)"
        )
    print(f"FAP frame conversion           {t_fap * 1e6:8.1f} us/frame")
    print(f"FAP parse + back to params     {t_parse * 1e6:8.1f} us/frame")
    print(
        f"FAP text                       {len(text) / a.frames:.0f} bytes/frame "
        f"(facecast frame packet with head pose: 44 bytes; ratio {len(text) / a.frames / 44:.1f}x)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
