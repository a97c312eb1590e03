"""Lying-input cases of scripts/bench_attack.py (figures only; behaviour is asserted in
tests/test_client_limits.py, tests/test_daemon_frames.py and tests/test_client_playback.py).

``texture``: a 66 kB JPEG whose frame header, after 64 KiB of metadata, declares
30000x20000 pixels, loaded as a texture; peak memory. ``mjpeg``: Motion JPEG frames with one
restart interval dropped or split, tracked after intact ones; how far the beads move and how
many frames are counted damaged. ``times``: without a key, a forged frame from the daemon's
address every 15 frames with a capture time ahead; the share of display ticks that play and
that show the forged face.

Each figure is of the code it runs: ``PYTHONPATH=OTHER_CHECKOUT python scripts/bench_attack.py
--case ...`` measures another checkout the same way.
"""

from __future__ import annotations

import resource
import subprocess
import sys

import numpy as np

from facecast_devtools.hostile_files import jpeg_declaring

TEXTURE_CHILD = """
import resource, sys
from animation_client.faces.texture import load_texture
try:
    img = load_texture(sys.argv[1]); r = f"decoded to {img.shape[1]}x{img.shape[0]}"
except Exception as e:
    r = f"refused: {str(e)[:90]}"
print(r, "|", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024)
"""


def texture_case() -> None:
    import tempfile

    with tempfile.TemporaryDirectory(prefix="bench-texture-") as d:
        path = f"{d}/bomb.jpg"
        data = jpeg_declaring(30_000, 20_000, 66_000)
        with open(path, "wb") as f:
            f.write(data)
        out = subprocess.run([sys.executable, "-c", TEXTURE_CHILD, path], capture_output=True, text=True)
        what, _, peak = out.stdout.strip().rpartition("|")
        print(f"texture: a {len(data) / 1000:.0f} kB JPEG declaring 30000x20000 after 64 KiB of metadata")
        print(f"  {what.strip()}; peak memory of the loading process {peak.strip()} MB")


def _intervals(data: bytes):
    from tracker_server.capture import frames

    lay = frames.jpeg_layout(data)
    a = np.frombuffer(data, np.uint8)
    at = np.flatnonzero((a[:-1] == 0xFF) & ((a[1:] & 0xF8) == 0xD0))
    return lay.scan_at, [int(x) for x in at if x >= lay.scan_at]


def _damage(data: bytes, k: int, how: str) -> bytes:
    scan, at = _intervals(data)
    start = scan if k == 0 else at[k - 1] + 2
    if how == "drop":  # an interval lost, as a USB chunk is
        return data[:start] + data[at[k] + 2 :]
    mid = (start + at[k]) // 2  # a marker inserted in the middle of an interval
    while data[mid - 1] == 0xFF:
        mid += 1
    return data[:mid] + bytes((0xFF, 0xD0 + (k & 7))) + data[mid:]


def mjpeg_case() -> None:
    import cv2

    from tracker_server.capture.frames import FrameError, JpegFrame
    from tracker_server.config import TrackerConfig
    from tracker_server.pipeline import Pipeline
    from tracker_server.synthetic.performer import SyntheticPerformer

    perf = SyntheticPerformer("calm", size=(640, 480), n_frames=16)
    cfg = TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high)
    p = [cv2.IMWRITE_JPEG_QUALITY, 85, cv2.IMWRITE_JPEG_RST_INTERVAL, 40]
    data = [cv2.imencode(".jpg", f.image, p)[1].tobytes() for f in perf]
    print("Motion JPEG 640x480, one restart interval per MCU row; frame 10 damaged at 9 places")
    for how in ("drop", "split"):
        worst, damaged, n = 0.0, 0, 0
        for k in range(2, 28, 3):
            n += 1
            pipe, ref = Pipeline(cfg, session_id=b"benchjpg"), Pipeline(cfg, session_id=b"benchjpg")
            for i, d in enumerate(data[:10]):
                pipe.process(JpegFrame(d), i * 33_333)
                ref.process(JpegFrame(d), i * 33_333)
            truth = ref.process(JpegFrame(data[10]), 333_330)
            try:
                got = pipe.process(JpegFrame(_damage(data[10], k, how)), 333_330)
            except FrameError:
                damaged += 1  # refused when wrapped: what the source skips and counts
                continue
            if got.status != "tracked":
                damaged += "damaged" in got.reason
                continue
            worst = max(worst, float(np.nanmax(np.abs(got.markers - truth.markers))))
        verb = "dropped" if how == "drop" else "split by a marker"
        print(f"  interval {verb}: beads moved up to {worst:.2f} px; frames counted damaged {damaged} of {n}")


def times_case() -> None:
    import protocol
    from animation_client.playback.decoder import Decoder
    from animation_client.playback.timeline import Playback
    from protocol.layout import STANDARD_NEUTRAL
    from tracker_server.synthetic.expressions import channels_to_params

    def jaw(v):
        return channels_to_params({"jaw": v})

    cal = protocol.CalibrationPacket.from_neutral(
        b"benchtim",
        0,
        (640, 480),
        STANDARD_NEUTRAL,
        tracker="bench",
        tracker_version="1",
        time_base_us=1_000_000,
    )
    print("without a key: a forged frame (next index, capture time ahead) every 15 genuine ones, 30 fps")
    for ahead in (0.3, 1.0, 1.9):
        d, pb = Decoder(), Playback()
        d.feed(protocol.encode(cal), 0.0)
        seq, t_us = 0, 1_000_000
        ticks = playing = forged = 0
        for k in range(180):
            now = k / 30
            out = []
            if k % 15 == 14:
                fake = protocol.FramePacket.from_params(seq & 0xFFFF, t_us + int(ahead * 1e6), 0, jaw(0.9))
                out += d.feed(protocol.encode(fake), now, datagram=True)
            real = protocol.FramePacket.from_params(seq & 0xFFFF, t_us, 0, jaw(0.2))
            out += d.feed(protocol.encode(real), now + 0.001, datagram=True)
            for f in out:
                pb.push(f.index, f.t_us, f.packet.params_array(), now + 0.001)
            seq, t_us = seq + 1, t_us + 33_333
            for tick in (now + 0.004, now + 0.021):
                if tick >= 1.0:
                    s = pb.sample(tick)
                    ticks += 1
                    playing += s.state == "playing"
                    forged += s.params[13, 1] > 0.6 * jaw(0.9)[13, 1]
        print(
            f"  {ahead:.1f} s ahead: playing {100 * playing / ticks:.0f} % of display ticks, "
            f"the forged face shown on {100 * forged / ticks:.0f} %"
        )


def run_case(case: str) -> int:
    {"texture": texture_case, "mjpeg": mjpeg_case, "times": times_case}[case]()
    return 0


__all__ = ["jpeg_declaring", "resource", "run_case"]
