#!/usr/bin/env python3
"""The same video served live and tracked offline: how far their expression values agree.

    scripts/live_offline_agreement.py VIDEO [--config FILE.toml] [--steps 2]

Tracks VIDEO with ``tracker-server track --jsonl`` (offline: every frame, the head model's
refinement waited for), then serves it live with ``tracker-server serve --source
file:VIDEO --record X.stream`` (paced at the video's frame rate, the refinement solved on
its own thread) and decodes the recording. Each live frame packet is matched to its video
frame exactly, not by rounding its time: the file source reads every frame of the video in
turn and stamps it with its pacer's tick, which is a whole number of frame periods after
the last one unless the source stalled and re-anchored its clock. So between two packets
whose capture times differ by a whole number m of periods the video moved on m frames;
across a re-anchor it moved on one frame plus the frames the tracker never took, which
the daemon counts and logs at exit ("N not tracked"). Frames the tracker did not take
that no whole-period gap explains are shared among the re-anchor gaps only when there is
one such gap; otherwise the packets after the first uncertain gap are left out (counted
as ``unmatched``). The quantised expression values (the packet's 14 x 2 params, in
steps of 1 / SCALE) of the frames both tracked are compared. Prints the frames matched,
the share of values within ``--steps`` quantisation steps, the largest difference, the
same share for the head pose angles within 1 degree, the live head model stages taken
up late, and the load.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from protocol import iter_records
from protocol.calibration import CalibrationPacket
from protocol.frame import SCALE, FramePacket
from protocol.packets import decode

BIN = Path(sys.executable).parent / "tracker-server"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def offline(video: Path, config: Path | None, out: Path) -> list[dict]:
    cmd = [str(BIN), "track", str(video), "--jsonl", str(out)]
    if config is not None:
        cmd += ["--config", str(config)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return [json.loads(line) for line in out.read_text().splitlines() if line.strip()]


def live(video: Path, config: Path | None, out: Path, n_frames: int, fps: float) -> tuple[list, dict]:
    """The recording's (record time, packet) pairs and the daemon's closing counts."""
    cmd = [str(BIN), "serve", "--source", f"file:{video}", "--record", str(out)]
    cmd += ["--listen", f"127.0.0.1:{_free_port()}"]
    if config is not None:
        cmd += ["--config", str(config)]
    log = out.with_suffix(".log").open("w+b")  # a file, not a pipe nobody drains while it runs
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=log, start_new_session=True)
    try:
        # the video plays once at its own rate; then the recording stops growing
        deadline = time.monotonic() + 120 + 3 * n_frames / fps
        size, still = -1, 0
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.5)
            now = out.stat().st_size if out.exists() else 0
            still = still + 1 if now == size and now > 0 else 0
            size = now
            if still >= 8:  # 4 s without a packet
                break
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    log.seek(0)
    err = log.read().decode(errors="replace")
    log.close()
    m = re.search(
        r"(\d+) frames captured, (\d+) tracked, (\d+) not tracked .*?, (\d+) head model stages", err
    )
    if m is None:
        raise SystemExit("the daemon did not log its closing counts:\n" + err[-2000:])
    counts = dict(zip(("captured", "tracked", "not_tracked", "late_stages"), map(int, m.groups())))
    with open(out, "rb") as f:
        return [(r.t_us, decode(r.data)) for r in iter_records(f)], counts


def video_frames(packets: list[FramePacket], first: int, fps: float, not_tracked: int) -> list[int | None]:
    """The video frame of each live packet (None where it cannot be told exactly).

    ``packets`` in order from the calibration frame's, which is video frame ``first``;
    ``not_tracked`` the frames the daemon captured but never tracked."""
    period_us = 1e6 / fps
    gaps, uncertain = [], []
    for a, b in zip(packets, packets[1:]):
        dt = (b.t_us - a.t_us) % 2**32  # wire times wrap
        m = round(dt / period_us)
        if m >= 1 and abs(dt - m * period_us) <= 2.0:  # on the pacer's grid: m frames on
            gaps.append(m)
        else:  # the source re-anchored its clock: one frame on, and frames never tracked
            gaps.append(1)
            uncertain.append(len(gaps) - 1)
    unexplained = not_tracked - sum(g - 1 for g in gaps)
    if unexplained > 0 and len(uncertain) == 1:
        gaps[uncertain[0]] += unexplained
        uncertain = []
    out: list[int | None] = [first]
    for i, g in enumerate(gaps):
        stop = unexplained > 0 and i >= uncertain[0] if uncertain else False
        out.append(None if stop or out[-1] is None else out[-1] + g)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("video", type=Path)
    ap.add_argument("--config", type=Path)
    ap.add_argument("--steps", type=int, default=2)
    a = ap.parse_args(argv)
    cap = cv2.VideoCapture(str(a.video))
    fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
    cap.release()
    with tempfile.TemporaryDirectory() as tmp:
        off = offline(a.video, a.config, Path(tmp) / "off.jsonl")
        records, counts = live(a.video, a.config, Path(tmp) / "live.stream", len(off), fps)
    cal_frame = next(r["frame"] for r in off if r["status"] == "calibrated")
    by_frame = {r["frame"]: r for r in off}
    i_cal = next(i for i, (_, p) in enumerate(records) if isinstance(p, CalibrationPacket))
    packets = [p for _, p in records[i_cal:] if isinstance(p, FramePacket)]
    live_frames = {}
    for k, p in zip(video_frames(packets, cal_frame, fps, counts["not_tracked"]), packets):
        if k is not None:
            live_frames[k] = p
    diffs, pose_d = [], []
    for k, p in live_frames.items():
        o = by_frame.get(k)
        if o is None or o["status"] != "tracked" or o["params"] is None or p.params is None:
            continue
        for lv, ov in zip(p.params, o["params"]):
            if lv is None or ov is None:
                continue
            diffs.extend(round(abs(x - y) * SCALE) for x, y in zip(lv, ov))  # quantisation steps
        if p.head_pose is not None and o.get("head_pose"):
            hp = o["head_pose"]
            pose_d.extend(abs(getattr(p.head_pose, n) - hp[n]) for n in ("yaw", "pitch", "roll"))
    d = np.array(diffs)
    if not len(d):
        print("no frame tracked both live and offline")
        return 1
    within = float((d <= a.steps).mean())
    pd = np.array(pose_d)
    print(
        json.dumps(
            {
                "video": a.video.name,
                "offline_tracked": sum(r["status"] == "tracked" for r in off),
                "live_packets": len(packets),
                "live_frames_matched": len(live_frames),
                "unmatched": len(packets) - len(live_frames),
                "daemon": counts,
                "values": int(len(d)),
                f"within_{a.steps}_steps": round(within, 4),
                "max_steps": int(d.max()),
                "pose_within_1_deg": round(float((pd <= 1.0).mean()), 4) if len(pd) else None,
                "load": [round(v, 1) for v in os.getloadavg()],
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
