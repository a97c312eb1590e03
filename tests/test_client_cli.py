"""The animation-client command line: user errors, stream files and pipes, --dump-jsonl, signals."""

import json
import os
import signal
import subprocess
import time

import pytest
from client_support import PY, ROOT, LiveSource, closed_port, jaw, neutral_params, run_client, write_stream
from xvfb_support import virtual_display


def one_line_error(r, *words):
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0].startswith("animation-client: error:")
    for w in words:
        assert w in lines[0], (w, lines[0])


@pytest.fixture(scope="module")
def stream(tmp_path_factory):
    p = tmp_path_factory.mktemp("s") / "s.fcs"
    n = write_stream(p, [(0.5, neutral_params()), (0.5, jaw(0.8))])
    return p, n


def test_missing_and_foreign_stream_files(tmp_path):
    one_line_error(run_client("--stream", tmp_path / "none.fcs", "--no-window"), "does not exist")
    bad = tmp_path / "bad.fcs"
    bad.write_bytes(b"not a stream at all")
    one_line_error(run_client("--stream", bad, "--no-window"), "not a facecast stream")


def test_bad_points_missing_texture_and_psk(tmp_path, stream):
    s, _ = stream
    pts = tmp_path / "p.json"
    pts.write_text("{broken")
    tex = ROOT / "animation_client" / "assets" / "default_face.png"
    one_line_error(
        run_client("--stream", s, "--headless", "--frames", "1", "--texture", tex, "--points", pts),
        "not valid JSON",
        str(pts),
    )
    one_line_error(
        run_client(
            "--stream", s, "--headless", "--frames", "1", "--texture", tmp_path / "no.png", "--points", pts
        ),
        "texture",
        "does not exist",
    )
    one_line_error(run_client("--stream", s, "--no-window", "--psk-file", tmp_path / "k"), "PSK file")


def test_unreachable_daemon(tmp_path):
    port = closed_port()
    one_line_error(run_client("--connect", f"127.0.0.1:{port}", "--no-window"), f"127.0.0.1:{port}", "--wait")


def test_stream_file_dump_is_every_frame_as_decoded(tmp_path, stream):
    s, n = stream
    out = tmp_path / "d.jsonl"
    r = run_client("--stream", s, "--no-window", "--fast", "--dump-jsonl", out)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["seq"] for r in rows] == list(range(n))
    assert rows[0]["t_us"] == 1_000_000 and rows[1]["t_us"] == 1_033_333
    assert rows[-1]["params"][13] == [0.0, round(0.8 * 127) / 127]
    assert rows[0]["params"][0] is None and len(rows[0]["params"]) == 14


def test_truncated_tail_warns_and_plays_every_complete_packet(tmp_path, stream):
    s, n = stream
    data = s.read_bytes()
    cut = tmp_path / "cut.fcs"
    cut.write_bytes(data[:-20])  # inside the last record
    out = tmp_path / "d.jsonl"
    r = run_client("--stream", cut, "--no-window", "--fast", "--dump-jsonl", out)
    assert r.returncode == 0
    assert "warning" in r.stderr and "truncated" in r.stderr and "Traceback" not in r.stderr
    assert len(out.read_text().splitlines()) == n - 1


def test_synthetic_pipe_headless(tmp_path):
    shots, out = tmp_path / "shots", tmp_path / "d.jsonl"
    cmd = (
        f"{PY} scripts/synthetic_stream.py --seconds 3 | {PY} -m animation_client --stream - "
        f"--headless --fast --frames 200 --size 128 --screenshot-dir {shots} "
        f"--screenshot-every 50 --dump-jsonl {out}"
    )
    r = subprocess.run(cmd, shell=True, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert len(out.read_text().splitlines()) == 90
    assert sorted(p.name for p in shots.iterdir()) == [f"frame_{i:05d}.png" for i in (0, 50, 100, 150)]


def test_sigterm_leaves_a_complete_dump(tmp_path):
    out = tmp_path / "d.jsonl"
    gen = subprocess.Popen(
        [PY, "scripts/synthetic_stream.py", "--seconds", "30", "--realtime"], cwd=ROOT, stdout=subprocess.PIPE
    )
    cli = subprocess.Popen(
        [
            PY,
            "-m",
            "animation_client",
            "--stream",
            "-",
            "--headless",
            "--size",
            "96",
            "--face",
            "cartoon",
            "--dump-jsonl",
            str(out),
        ],
        cwd=ROOT,
        stdin=gen.stdout,
        stderr=subprocess.PIPE,
        text=True,
    )
    gen.stdout.close()
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 30:
            if out.exists() and out.read_text().count("\n") >= 15:
                break
            time.sleep(0.1)
        cli.send_signal(signal.SIGTERM)
        rc = cli.wait(timeout=15)
    finally:
        for p in (cli, gen):
            if p.poll() is None:
                p.kill()
                p.wait()
    assert rc == 0, cli.stderr.read()
    text = out.read_text()
    assert text.endswith("\n")
    rows = [json.loads(line) for line in text.splitlines()]
    assert len(rows) >= 15
    assert [r["seq"] for r in rows] == list(range(len(rows)))


def test_a_window_without_a_display_says_use_headless(stream):
    s, _ = stream
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    one_line_error(run_client("--stream", s, "--frames", "1", env=env), "--headless")


def test_overlay_lines_show_state_rate_latency_and_loss():
    from client_support import calibration

    import protocol
    from animation_client.app import overlay_lines
    from animation_client.input.events import Packet, State
    from animation_client.playback.decoder import Decoder
    from animation_client.playback.player import Player
    from animation_client.playback.timeline import Playback

    events = [State("connected to 127.0.0.1:7370, session 00"), Packet(protocol.encode(calibration(t0=0)))]
    for seq in (0, 1, 2, 4, 5):  # one lost
        f = protocol.FramePacket.from_params(seq, 9_000_000 + seq * 33_333, 0, jaw(0.2))
        events.append(Packet(protocol.encode(f)))

    from animation_client.playback.timeline import PlaybackConfig

    player = Player(
        LiveSource(events),
        Decoder(),
        Playback(PlaybackConfig(delay_s=0.0333)),
        warn=lambda m: None,
        wall=lambda: 9.2,
    )
    sample = player.tick(0.0)
    text = "\n".join(overlay_lines(player, sample, 59.6, 33.3))
    assert "connected to 127.0.0.1:7370" in text
    assert "frames: 5/s" in text and "applied 5" in text
    # 9.2 s - 9.166665 s; frames captured 33, 33, 67 and 33 ms apart but arriving at once:
    # RFC 3550 jitter J += (|D| - J) / 16 over those four differences is 9.5 ms
    assert "latency from capture: 33 ms (+33 ms fixed buffer, jitter 9.5 ms)" in text
    assert "loss 16.7%" in text and "display: 60 fps" in text


@pytest.mark.parametrize("with_calibration", [False, True])
def test_the_latency_line_is_never_a_capture_time_off_the_wall_clock(with_calibration):
    # Frames whose capture times are not on the wall clock (before any calibration, or a
    # daemon whose clock is elsewhere): "n/a", not "1797302079474 ms".
    from client_support import calibration

    import protocol
    from animation_client.app import overlay_lines
    from animation_client.input.events import Packet
    from animation_client.playback.decoder import Decoder
    from animation_client.playback.player import Player
    from animation_client.playback.timeline import Playback

    events = [Packet(protocol.encode(calibration(t0=0)))] if with_calibration else []
    for seq in range(3):
        f = protocol.FramePacket.from_params(seq, 1000 + seq * 33_333, 0, jaw(0.2))
        events.append(Packet(protocol.encode(f)))
    player = Player(
        LiveSource(events), Decoder(), Playback(), warn=lambda m: None, wall=lambda: 1_797_302_079.5
    )
    sample = player.tick(0.0)
    assert player.stats.latency_ms is None
    text = "\n".join(overlay_lines(player, sample, 60.0))
    assert "latency from capture: n/a (no calibrated frame yet)" in text


def test_a_real_window_under_xvfb(stream, tmp_path):
    """The interactive loop (pyglet.app.run, window events) on a virtual X display."""
    with virtual_display() as env:
        s, _ = stream
        out = tmp_path / "d.jsonl"
        r = run_client(
            "--stream", s, "--frames", "45", "--dump-jsonl", out, "--size", "128", env=env, timeout=60
        )
        assert r.returncode == 0, r.stderr
        assert "Traceback" not in r.stderr
        assert len(out.read_text().splitlines()) >= 10


def test_fap_file_plays_through_the_client(tmp_path, stream):
    import io

    from protocol.fap import stream_to_fap

    s, n = stream
    text = io.StringIO()
    with open(s, "rb") as f:
        stream_to_fap(f, text, name="jaw test", fps=30)
    fap = tmp_path / "jaw.fap"
    fap.write_text(text.getvalue())
    out = tmp_path / "d.jsonl"
    r = run_client("--fap", fap, "--no-window", "--fast", "--dump-jsonl", out)
    assert r.returncode == 0, r.stderr
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(rows) == n
    # The jaw opening recorded in the stream comes back out of the FAP file.
    assert rows[0]["params"][13][1] == 0.0 and rows[-1]["params"][13][1] > 0.5
    bad = tmp_path / "bad.fap"
    bad.write_text("this is not\na fap file\n")
    one_line_error(run_client("--fap", bad, "--no-window"), "not a playable FAP file")
    one_line_error(run_client("--fap", tmp_path / "none.fap", "--no-window"), "cannot read FAP file")


def test_dump_onto_the_played_file_and_impossible_sizes_are_refused(tmp_path, stream):
    s, _ = stream
    before = s.read_bytes()
    one_line_error(run_client("--stream", s, "--no-window", "--dump-jsonl", s), "is the file being played")
    assert s.read_bytes() == before
    one_line_error(run_client("--fap", s, "--no-window"), "not MPEG-4 FAP text")
    for opt, value in (("--grid", "100000"), ("--size", "100000")):
        r = run_client("--stream", s, "--headless", opt, value)
        assert r.returncode == 2 and "Traceback" not in r.stderr and "is not in" in r.stderr
