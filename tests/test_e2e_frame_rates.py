"""60 and 120 fps cameras end to end: capture, tracking, wire and client at the camera's rate,
and the rate the camera really gives reported."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
from e2e_procs import read_dump, start_client, start_daemon, wait_rows

from tracker_server.synthetic.performer import SyntheticPerformer


def motion_jpeg_file(path, fps, n=24):
    """A Motion-JPEG AVI at ``fps`` of the synthetic performer, with restart markers as a
    webcam writes them (one interval per MCU row), written frame by frame undecoded."""
    perf = SyntheticPerformer("calm", fps=fps, n_frames=n)
    w = cv2.VideoWriter(
        str(path),
        cv2.CAP_FFMPEG,
        cv2.VideoWriter_fourcc(*"MJPG"),
        fps,
        perf.size,
        [cv2.VIDEOWRITER_PROP_RAW_VIDEO, 1],
    )
    assert w.isOpened()
    for f in perf:
        data = cv2.imencode(
            ".jpg", f.image, [cv2.IMWRITE_JPEG_QUALITY, 90, cv2.IMWRITE_JPEG_RST_INTERVAL, perf.size[0] // 16]
        )[1]
        w.write(data.reshape(1, -1))
    w.release()
    return path


@pytest.mark.parametrize("fps", [60, 120])
@pytest.mark.slow
async def test_a_fast_camera_is_tracked_sent_and_played_at_its_rate(tmp_path, fps):
    video = motion_jpeg_file(tmp_path / f"camera_{fps}.avi", fps)
    daemon, port = start_daemon(tmp_path, "--loop", source=f"file:{video}")
    client, dump = start_client(tmp_path, port, "--fps", "60")
    try:
        await wait_rows(dump, 3 * fps, 60, (daemon, client))
    finally:
        client.stop()
        daemon.stop()
    rows = read_dump(dump)
    t = np.array([r["t_us"] for r in rows], float)
    seq = np.array([r["seq"] for r in rows])
    # Capture times one camera period apart; the client applied nearly every frame sent
    # (a loaded machine may drop a few at capture or on the way).
    period = np.median(np.diff(t) / np.diff(seq))
    assert period == pytest.approx(1e6 / fps, rel=0.05)
    assert len(rows) >= 0.8 * (seq[-1] - seq[0] + 1)
    rate = len(rows) / ((t[-1] - t[0]) / 1e6)
    assert rate >= 0.75 * fps
    log = daemon.log_text()
    assert f"{fps} fps, Motion JPEG decoded where tracked" in log
    m = re.search(r"delivers ([\d.]+) frames/s \(it reports ([\d.]+)\)", log)
    assert m, log[-2000:]
    assert float(m.group(2)) == fps and float(m.group(1)) == pytest.approx(fps, rel=0.2)
