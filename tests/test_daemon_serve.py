"""`tracker-server serve`: the real command end to end on the synthetic performer, and its errors."""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from daemon_support import TestClient

import protocol
from tracker_server.cli import UserError
from tracker_server.cli import serve as serve_command

ROOT = Path(__file__).resolve().parent.parent


def args_for(*argv):
    p = argparse.ArgumentParser()
    serve_command.add_arguments(p)
    return p.parse_args(list(argv))


def test_defaults_are_the_synthetic_source_on_localhost():
    a = args_for()
    assert a.source == "synthetic" and serve_command.parse_listen(a.listen) == ("127.0.0.1", 7370)


@pytest.mark.parametrize(
    "listen, msg", [("example.com:80", "not an IP address"), ("127.0.0.1:99999", "port must be")]
)
def test_bad_listen_addresses_are_refused(listen, msg):
    with pytest.raises(UserError, match=msg):
        serve_command.parse_listen(listen)


def test_empty_or_unreadable_key_files_are_refused(tmp_path):
    empty = tmp_path / "key"
    empty.write_text("\n")
    with pytest.raises(UserError, match="is empty"):
        serve_command.run(args_for("--psk-file", str(empty)))
    with pytest.raises(UserError, match="cannot read it"):
        serve_command.run(args_for("--psk-file", str(tmp_path / "missing")))


def test_a_missing_camera_is_a_one_line_error_naming_it():
    with pytest.raises(UserError, match=r"/dev/video9 does not exist; .*video devices"):
        serve_command.run(args_for("--source", "v4l2:/dev/video9"))
    with pytest.raises(UserError, match="unknown source"):
        serve_command.run(args_for("--source", "camera0"))


def test_a_broken_config_is_reported(tmp_path):
    bad = tmp_path / "beads.toml"
    bad.write_text("[markers]\nhsv_low = [1, 2]\n")
    with pytest.raises(UserError, match="beads.toml"):
        serve_command.run(args_for("--source", "synthetic:calm", "--config", str(bad)))


def start_serve(*argv):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen(
        [sys.executable, "-m", "tracker_server", "serve", *argv],
        env=env,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    lines = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        line = p.stderr.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(r"listening on ([\d.]+):(\d+)", line)
        if m:
            return p, (m.group(1), int(m.group(2))), lines
    p.kill()
    raise AssertionError("serve did not start:\n" + "".join(lines))


@pytest.mark.asyncio
@pytest.mark.slow
async def test_serve_end_to_end_on_the_synthetic_performer_with_a_key(tmp_path):
    key = tmp_path / "key"
    key.write_text("a shared secret\n")
    rec = tmp_path / "run.stream"
    p, addr, _ = start_serve(
        "--source", "synthetic:calm", "--listen", "127.0.0.1:0", "--psk-file", str(key), "--record", str(rec)
    )
    try:
        c = await TestClient(b"a shared secret").connect(addr)
        w = await c.handshake()
        assert isinstance(w, protocol.Welcome) and w.auth
        cal = await c.expect(protocol.CalibrationPacket, timeout=20)
        assert cal.session_id == w.session_id and cal.image_size == (640, 480)
        await c.subscribe()
        # past the performer's 2 s neutral start (whose parameters are exactly zero)
        await c.wait_frames(100, timeout=30)
        assert all(f.packet.tag is not None and f.calibrated for f in c.frames)
        assert c.receiver.lost <= 2  # the real tracker may drop a frame; the network does not
        moving = {tuple(f.packet.q) for f in c.frames}
        assert len(moving) > 5  # the performer's expression changes: real tracking, not a stub
        st = await c.request_status()
        assert st["clients"]["subscribed"] == 1 and st["state"] == "running"
        assert st["tracking"] in ("tracked", "calibrated") and st["auth"] is True
        assert st["fps"] > 0  # frames flow (the rate itself is scripts/bench_daemon.py's)
        p.send_signal(signal.SIGTERM)
        bye = await c.expect(protocol.Bye, timeout=10)
        assert "shutting down" in bye.reason
        rc = await asyncio.to_thread(p.wait, 15)
        assert rc == 0
        await c.close()
    finally:
        if p.poll() is None:
            p.kill()
    assert os.stat(rec).st_mode & 0o777 == 0o600  # signed frames of a person: owner only
    with open(rec, "rb") as f:
        packets = list(protocol.iter_stream(f))
    r = protocol.FrameReceiver(b"a shared secret")
    r.set_calibration(protocol.decode(packets[0]))
    accepted = [r.receive(d) for d in packets[1:]]
    assert len(accepted) >= 45 and r.rejected == {} and r.lost == 0
    assert {f.index for f in c.frames} <= {a.index for a in accepted}


@pytest.mark.slow
def test_serve_exits_cleanly_on_sigint_and_reports_a_busy_port(tmp_path):
    p, addr, _ = start_serve("--source", "synthetic:calm", "--listen", "127.0.0.1:0")
    earlier = tmp_path / "earlier.stream"
    earlier.write_bytes(b"an earlier recording")
    try:
        q = subprocess.run(
            [
                sys.executable,
                "-m",
                "tracker_server",
                "serve",
                "--source",
                "synthetic:calm",
                "--listen",
                f"{addr[0]}:{addr[1]}",
                "--record",
                str(earlier),
            ],
            env=dict(os.environ, PYTHONPATH=str(ROOT)),
            capture_output=True,
            text=True,
            timeout=60,
            cwd=ROOT,
        )
        assert q.returncode == 2
        err = q.stderr.strip().splitlines()[-1]
        assert "cannot listen on" in err and "Traceback" not in q.stderr
        # The failed start did not touch the recording of the same name.
        assert earlier.read_bytes() == b"an earlier recording"
        assert sorted(x.name for x in tmp_path.iterdir()) == ["earlier.stream"]
        p.send_signal(signal.SIGINT)
        assert p.wait(15) == 0
    finally:
        if p.poll() is None:
            p.kill()


@pytest.mark.asyncio
@pytest.mark.slow
async def test_a_file_source_that_ends_says_bye_and_exits(tmp_path):
    import cv2
    import numpy as np

    clip = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"FFV1"), 10, (64, 48))
    for i in range(30):
        w.write(np.full((48, 64, 3), 40 + i, np.uint8))
    w.release()
    p, addr, _ = start_serve("--source", f"file:{clip}", "--listen", "127.0.0.1:0")
    try:
        c = await TestClient().connect(addr)
        assert isinstance(await c.handshake(), protocol.Welcome)
        st = await c.request_status()
        assert st["source"] == f"file:{clip}" and st["tracking"] in ("none", "searching", "dropped")
        bye = await c.expect(protocol.Bye, timeout=15)
        assert bye.reason == "end of source"
        assert await asyncio.to_thread(p.wait, 15) == 0
        await c.close()
    finally:
        if p.poll() is None:
            p.kill()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--fps", "0"], "--fps must be a frame rate in (0, 1000], got 0.0"),
        (["--seed", "-1"], "--seed must be a non-negative whole number, got -1"),
        (["--source", "file:{clip}", "--record", "{clip}"], "is the file source itself"),
    ],
)
def test_serve_option_errors_are_one_line(tmp_path, argv, message):
    clip = tmp_path / "clip.avi"
    clip.write_bytes(b"not really a video")
    argv = [a.format(clip=clip) for a in argv]
    q = subprocess.run(
        [sys.executable, "-m", "tracker_server", "serve", *argv],
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert q.returncode == 2 and "Traceback" not in q.stderr
    assert message in q.stderr.strip().splitlines()[-1]
    assert clip.read_bytes() == b"not really a video"


def test_serve_learns_the_bead_colour_and_keeps_it_with_write_config(tmp_path):
    # A real face with no config: serve learns the colour at calibration as track does, says
    # so once, and --write-config keeps it in a TOML that calibrates the same face next time.
    import cv2

    from tracker_server.config import load_config
    from tracker_server.pipeline import Pipeline

    clip = ROOT / "tests" / "data" / "green_smile.avi"
    out = tmp_path / "mine.toml"
    p, _, lines = start_serve(
        "--source", f"file:{clip}", "--loop", "--listen", "127.0.0.1:0", "--write-config", str(out)
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not any("written to" in x for x in lines):
            line = p.stderr.readline()
            if not line:
                break
            lines.append(line)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    err = "".join(lines) + err
    assert p.returncode == 0, err
    assert err.count("learned bead colour") == 1 and "written to" in err
    config = load_config(out)
    assert not config.auto_colour and config.hsv_low != (50, 120, 70)
    ok, image = cv2.VideoCapture(str(clip)).read()
    assert ok
    assert Pipeline(config).process(image, 0).status == "calibrated"


def test_write_config_may_not_overwrite_the_config_or_go_nowhere(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[markers]\nhsv_low = [50, 120, 70]\nhsv_high = [74, 255, 255]\n")
    with pytest.raises(UserError, match="is the --config itself"):
        serve_command.run(args_for("--config", str(cfg), "--write-config", str(cfg)))
    with pytest.raises(UserError, match="does not exist"):
        serve_command.run(args_for("--write-config", str(tmp_path / "no" / "x.toml")))
    assert cfg.read_text().startswith("[markers]")


@pytest.mark.slow
def test_record_video_keeps_the_frames_for_tracking_again(tmp_path):
    # The take is kept as a video that `track` calibrates and tracks offline; the file is
    # the performer's face, so it is readable by its owner only.
    import stat

    import cv2

    video = tmp_path / "take.avi"
    p, _, lines = start_serve(
        "--source", "synthetic:calm", "--listen", "127.0.0.1:0", "--record-video", str(video)
    )
    try:
        time.sleep(2.5)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, "".join(lines) + err
    assert "video recording" in err and stat.S_IMODE(video.stat().st_mode) == 0o600
    cap = cv2.VideoCapture(str(video))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, first = cap.read()
    assert ok and first.shape == (480, 640, 3) and n >= 20
    out = tmp_path / "again.jsonl"
    from tracker_server import cli

    assert cli.main(["track", str(video), "--jsonl", str(out)]) == 0
    statuses = [json.loads(x)["status"] for x in out.read_text().splitlines()]
    assert statuses[0] == "calibrated" and statuses.count("tracked") >= n - 5


def test_record_video_into_a_missing_folder_is_one_line(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        serve_command.run(args_for("--record-video", str(tmp_path / "no" / "take.avi")))


@pytest.mark.parametrize(
    "host, loop",
    [
        ("127.0.0.1", True),
        ("127.3.4.5", True),
        ("::1", True),
        ("localhost", True),
        ("0.0.0.0", False),
        ("::", False),
        ("192.0.2.7", False),
    ],
)
def test_listening_beyond_loopback_without_a_key_is_what_the_warning_is_for(host, loop):
    # the daemon warns at start for every address that is not loopback when it has no key
    assert serve_command._loopback(host) is loop
