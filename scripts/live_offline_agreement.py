#!/usr/bin/env python3
"""The same video served live and tracked offline: how far their expression values agree.

    scripts/live_offline_agreement.py VIDEO [--config FILE.toml] [--steps 2]

Tracks VIDEO with ``tracker-server track --jsonl`` (offline: every frame, the head model's
refinement waited for), then serves it live with ``tracker-server serve --source
file:VIDEO --record X.stream`` (paced at the video's frame rate, the refinement solved on
its own thread and taken up when ready) and decodes the recording. Each live frame packet
is matched to its video frame by its time since the calibration packet (the file source's
frames are one frame period apart; frames the live tracker skipped are simply absent), and
the quantised expression values (the packet's 14 x 2 params, in steps of 1 / SCALE) of the frames both
tracked are compared. Prints the frames matched, the share of values within ``--steps``
quantisation steps, the largest difference, and the same share for the head pose angles
within 1 degree.
"""

from __future__ import annotations

import argparse
import json
import os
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


def live(video: Path, config: Path | None, out: Path, n_frames: int, fps: float) -> list[tuple[int, object]]:
    cmd = [str(BIN), "serve", "--source", f"file:{video}", "--record", str(out)]
    cmd += ["--listen", f"127.0.0.1:{_free_port()}"]
    if config is not None:
        cmd += ["--config", str(config)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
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
    with open(out, "rb") as f:
        return [(r.t_us, decode(r.data)) for r in iter_records(f)]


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
        records = live(a.video, a.config, Path(tmp) / "live.stream", len(off), fps)
    cal_frame = next(r["frame"] for r in off if r["status"] == "calibrated")
    by_frame = {r["frame"]: r for r in off}
    t_cal = next(t for t, p in records if isinstance(p, CalibrationPacket))
    period = 1e6 / fps
    live_frames = {}
    for t, p in records:
        if isinstance(p, FramePacket) and t >= t_cal:
            live_frames[cal_frame + int(round((t - t_cal) / period))] = p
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
                "live_frames": len(live_frames),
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
