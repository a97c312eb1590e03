"""VMC output: OSC bytes against the specifications' examples, a real python-osc receiver on loopback, pacing, CLI."""

from __future__ import annotations

import argparse
import io
import socket
import struct
import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest
from interop_support import calibration, frames, rewrite, stream_bytes
from pythonosc import osc_server
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_bundle import OscBundle

import protocol
from animation_client import cli as client_cli
from animation_client.output import avatar_sinks as vmc
from interop import blendshapes as bs
from interop import vmc as vmc_core
from interop.measured import measured_params

# ------------------------------------------------------------------ OSC bytes


def test_osc_encoding_matches_the_osc_1_0_specification_examples():
    # OSC 1.0 spec, "Examples": the float message and the mixed-argument message.
    assert vmc_core.message("/oscillator/4/frequency", 440.0) == bytes.fromhex(
        "2f6f7363 696c6c61 746f722f 342f6672 65717565 6e637900 2c660000 43dc0000"
    )
    assert vmc_core.message("/foo", 1000, -1, "hello", 1.234, 5.678) == bytes.fromhex(
        "2f666f6f 00000000 2c696973 66660000 000003e8 ffffffff 68656c6c 6f000000 3f9df3b6 40b5b22d"
    )


# The VMC specification's messages, encoded by hand by the OSC 1.0 rules: address and
# strings NUL-terminated and padded to 4 bytes, a ',' type-tag string, big-endian
# 32-bit ints and IEEE floats.
VMC_EXAMPLES = [
    (("/VMC/Ext/Blend/Val", "Joy", 1.0), b"/VMC/Ext/Blend/Val\0\0,sf\0Joy\0\x3f\x80\x00\x00"),
    (
        ("/VMC/Ext/Blend/Val", "mouthSmileLeft", 0.5),
        b"/VMC/Ext/Blend/Val\0\0,sf\0mouthSmileLeft\0\0\x3f\x00\x00\x00",
    ),
    (("/VMC/Ext/Blend/Apply",), b"/VMC/Ext/Blend/Apply\0\0\0\0,\0\0\0"),
    (("/VMC/Ext/OK", 1), b"/VMC/Ext/OK\0,i\0\0\0\0\0\x01"),
    (("/VMC/Ext/OK", 1, 3, 0, 1), b"/VMC/Ext/OK\0,iiii\0\0\0\0\0\0\x01\0\0\0\x03\0\0\0\0\0\0\0\x01"),
    (("/VMC/Ext/T", 1.5), b"/VMC/Ext/T\0\0,f\0\0\x3f\xc0\x00\x00"),
    (
        ("/VMC/Ext/Bone/Pos", "Head", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        b"/VMC/Ext/Bone/Pos\0\0\0" + b",sfffffff\0\0\0" + b"Head\0\0\0\0" + b"\0" * 24 + b"\x3f\x80\0\0",
    ),
]


@pytest.mark.parametrize("args, expected", VMC_EXAMPLES, ids=[a[0][0] + str(len(a[0])) for a in VMC_EXAMPLES])
def test_vmc_messages_encode_as_the_specification_defines(args, expected):
    assert vmc_core.message(*args) == expected


def test_bone_type_tags_are_string_then_seven_floats():
    m = vmc_core.message("/VMC/Ext/Bone/Pos", "Head", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    assert m[20:32] == b",sfffffff\0\0\0"


def test_frame_bundle_layout():
    data = vmc_core.encode_frame({"Joy": 1.0}, ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)), 1.5)
    assert data[:16] == b"#bundle\0" + b"\0\0\0\0\0\0\0\x01"  # timetag "immediately"
    elements, pos = [], 16
    while pos < len(data):
        (n,) = struct.unpack_from(">i", data, pos)
        elements.append(data[pos + 4 : pos + 4 + n])
        pos += 4 + n
    assert pos == len(data)
    assert elements == [
        vmc_core.message("/VMC/Ext/Blend/Val", "Joy", 1.0),
        vmc_core.message("/VMC/Ext/Blend/Apply"),
        vmc_core.message("/VMC/Ext/Bone/Pos", "Head", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        vmc_core.message("/VMC/Ext/OK", 1, 3, 0, 1),
        vmc_core.message("/VMC/Ext/T", 1.5),
    ]


def test_template_encoder_gives_python_osc_bytes():
    rng = np.random.default_rng(2)
    names = [s.name for s in bs.ARKIT_SHAPES + bs.VRM_SHAPES] + ["custom_näme", "x"]
    for k in range(100):
        w = {n: float(rng.random()) for n in rng.choice(names, size=k % 30, replace=False)}
        head = None if k % 3 == 0 else (tuple(rng.normal(size=3)), tuple(rng.normal(size=4)))
        kw = dict(calibrated=bool(k % 2), tracking=bool(k % 5))
        t = float(rng.uniform(0, 1e4))
        assert vmc_core.encode_frame(w, head, t, **kw) == vmc_core.encode_frame_python_osc(w, head, t, **kw)


def test_default_frame_fits_one_datagram_and_arkit_only_one_mtu():
    p = np.zeros((14, 2))
    pose = protocol.HeadPose(yaw=3.0)
    full = vmc_core.frame_datagram(p, pose, 0.0)
    assert len(full) < vmc_core.MAX_DATAGRAM
    assert len(vmc_core.frame_datagram(p, pose, 0.0, bs.Mapping(vrm=False))) <= vmc_core.ETHERNET_PAYLOAD
    assert len(vmc_core.frame_datagram(p, pose, 0.0, bs.Mapping(arkit=False))) <= vmc_core.ETHERNET_PAYLOAD


# ------------------------------------------------------------------ a real receiver


class Recorder(Dispatcher):
    """python-osc dispatcher that also keeps every raw datagram the server hands it."""

    def __init__(self):
        super().__init__()
        self.datagrams: list[bytes] = []
        self.blend: list[tuple[str, float]] = []
        self.map("/VMC/Ext/Blend/Val", lambda addr, name, value: self.blend.append((name, value)))

    def call_handlers_for_packet(self, data, client_address):
        self.datagrams.append(bytes(data))
        return super().call_handlers_for_packet(data, client_address)

    def wait_for(self, n, timeout=10.0):
        end = time.monotonic() + timeout
        while len(self.datagrams) < n and time.monotonic() < end:
            time.sleep(0.01)
        return len(self.datagrams)


@contextmanager
def receiver():
    d = Recorder()
    srv = osc_server.BlockingOSCUDPServer(("127.0.0.1", 0), d)
    srv.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    th = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
    th.start()
    try:
        yield srv.server_address[1], d
    finally:
        srv.shutdown()
        srv.server_close()
        th.join(5)


def contents(dgram):
    b = OscBundle(dgram)
    return [(m.address, list(m.params)) for m in (b.content(i) for i in range(b.num_contents))]


def f32(x):
    return struct.unpack(">f", struct.pack(">f", x))[0]


def test_recorded_stream_arrives_one_bundle_per_frame_with_expected_names_and_values():
    data = stream_bytes(3.0)  # 2 s neutral hold, then expressions
    sent = frames(data)
    with receiver() as (port, rec):
        with vmc_core.VmcSender("127.0.0.1", port) as sender:
            st = vmc.run_vmc_out(io.BytesIO(data), sender, speed=8.0)
        assert st.frames == len(sent) == 90
        assert rec.wait_for(len(sent)) == len(sent)
    assert all(OscBundle.dgram_is_bundle(d) for d in rec.datagrams)
    for (t_us, pkt), dgram in zip(sent, rec.datagrams):
        msgs = contents(dgram)
        # a predicted (not measured) marker's shapes are left out: the receiver keeps its own
        want = bs.output_weights(measured_params(pkt.params_array(), pkt.predicted_flags()))
        n = len(want)
        assert [m[0] for m in msgs] == ["/VMC/Ext/Blend/Val"] * n + [
            "/VMC/Ext/Blend/Apply",
            "/VMC/Ext/Bone/Pos",
            "/VMC/Ext/OK",
            "/VMC/Ext/T",
        ]
        assert [a[0] for _, a in msgs[:n]] == list(want)
        assert [a[1] for _, a in msgs[:n]] == [f32(v) for v in want.values()]
        bone = msgs[n + 1][1]
        assert bone[0] == "Head"
        assert bone[4:] == pytest.approx(bs.head_rotation(pkt.head_pose), abs=1e-6)
        assert msgs[n + 2][1] == [1, 3, 0, 1]
        assert msgs[n + 3][1][0] == pytest.approx((t_us - sent[0][0]) / 1e6, abs=1e-6)
    # the dispatcher's own handler saw every value too
    assert len(rec.blend) == sum(
        len(bs.output_weights(measured_params(p.params_array(), p.predicted_flags()))) for _, p in sent
    )
    assert any(p.predicted for _, p in sent)  # the stream has some, so leaving them out was tested
    assert any(v > 0.3 for name, v in rec.blend)


def _sink(parser, argv):
    a = parser.parse_args(argv)
    return vmc.make_vmc_sink(a.vmc_out, a.vmc_map)


def test_sink_for_the_client_cli():
    ap = argparse.ArgumentParser()
    client_cli.add_vmc_arguments(ap)
    assert _sink(ap, []) is None
    cal = calibration()
    pk = [p for _, p in frames(stream_bytes(0.2, head_pose=False))]
    with receiver() as (port, rec):
        sink = _sink(ap, ["--vmc-out", f"127.0.0.1:{port}"])
        for k, p in enumerate(pk[:3]):
            sink(p, cal, 5_000_000 + k * 33_333)
        sink.close()
        assert rec.wait_for(3) == 3
    times = [contents(d)[-1][1][0] for d in rec.datagrams]
    assert times == pytest.approx([0.0, 0.033333, 0.066666], abs=1e-5)
    # no head pose in these frames: no bone message
    assert all("/VMC/Ext/Bone/Pos" not in [m[0] for m in contents(d)] for d in rec.datagrams)


def test_sink_takes_the_decoders_applied_frames():
    from animation_client.playback.decoder import AppliedFrame

    cal = calibration()
    pk = [p for _, p in frames(stream_bytes(0.2))]
    with receiver() as (port, rec):
        sink = vmc.VmcSink(vmc_core.VmcSender("127.0.0.1", port))
        for k, p in enumerate(pk[:4]):
            sink(AppliedFrame(p, k, 7_000_000_000 + k * 33_333, 0, 0.0), cal)  # decoder.sinks API
        sink.close()
        assert rec.wait_for(4) == 4
    assert [contents(d)[-1][1][0] for d in rec.datagrams] == pytest.approx(
        [0.0, 0.033333, 0.066666, 0.099999], abs=1e-5
    )
    assert contents(rec.datagrams[0])[-2] == ("/VMC/Ext/OK", [1, 3, 0, 1])


def test_sink_on_the_clients_decoder_receives_a_recorded_stream():
    import animation_client.playback.decoder as decoder_mod

    data = stream_bytes(1.0)
    with receiver() as (port, rec):
        dec = decoder_mod.Decoder()
        sink = vmc.VmcSink(vmc_core.VmcSender("127.0.0.1", port))
        dec.sinks.append(sink)
        for r in protocol.iter_records(io.BytesIO(data)):
            dec.feed(r.data, r.t_us / 1e6)
        sink.close()
        assert dec.applied == 30 and rec.wait_for(30) == 30
    first = contents(rec.datagrams[5])
    want = bs.output_weights(frames(data)[5][1].params_array())
    assert [a[0] for _, a in first[: len(want)]] == list(want)
    assert contents(rec.datagrams[-1])[-1][1][0] == pytest.approx(29 / 30, abs=1e-5)


def test_sink_time_survives_the_32_bit_timestamp_wrap():
    class Recorder:
        times = []

        def send(self, frame, calibrated=True):
            self.times.append(frame.t)

    sink = vmc.VmcSink(Recorder())
    pk = protocol.FramePacket.from_params(0, 0, 0, np.zeros((14, 2)))
    for t_us in (2**32 - 20_000, 2**32 - 10_000, 5_000, 15_000):
        sink(pk, None, t_us)
    assert sink.sender.times == pytest.approx([0.0, 0.01, 0.025, 0.035])


def test_tracking_flag_follows_the_markers():
    lost = np.full((14, 2), np.nan)
    msgs = contents(vmc_core.frame_datagram(lost, None, 0.0))
    assert msgs == [("/VMC/Ext/Blend/Apply", []), ("/VMC/Ext/OK", [1, 3, 0, 0]), ("/VMC/Ext/T", [0.0])]
    quiet = bs.Mapping(arkit=False, vrm=False)
    assert contents(vmc_core.frame_datagram(np.zeros((14, 2)), None, 0.0, quiet))[1] == (
        "/VMC/Ext/OK",
        [1, 3, 0, 1],
    )


def test_sink_rejects_bad_arguments(tmp_path):
    ap = argparse.ArgumentParser()
    client_cli.add_vmc_arguments(ap)
    with pytest.raises(ValueError, match="bad port"):
        _sink(ap, ["--vmc-out", "127.0.0.1:99999"])
    bad = tmp_path / "m.toml"
    bad.write_text("[shapes.nope]\n")
    with pytest.raises(bs.ConfigError, match="unknown shape"):
        _sink(ap, ["--vmc-out", "127.0.0.1:39539", "--vmc-map", str(bad)])


@pytest.mark.parametrize(
    "text, expected",
    [
        ("127.0.0.1:39539", ("127.0.0.1", 39539)),
        ("localhost", ("localhost", 39539)),
        ("[::1]:9000", ("::1", 9000)),
        ("192.168.1.20:39540", ("192.168.1.20", 39540)),
    ],
)
def test_host_port(text, expected):
    assert vmc_core.parse_host_port(text) == expected


@pytest.mark.parametrize("text", [":39539", "host:port", "host:0", "[::1]x", "host:70000"])
def test_bad_host_port(text):
    with pytest.raises(ValueError, match="bad"):
        vmc_core.parse_host_port(text)


# ------------------------------------------------------------------ pacing


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t

    def sleep(self, d):
        assert d > 0
        self.t += d


@pytest.fixture
def sink_socket():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    yield s.getsockname()[1]
    s.close()


def timed_sender(port, clock, **kw):
    s = vmc_core.VmcSender("127.0.0.1", port, clock=clock, sleep=clock.sleep, **kw)
    s.times = []
    real = s.send_datagram

    def send(data):
        n = real(data)
        s.times.append(clock())
        return n

    s.send_datagram = send
    return s


def test_sender_never_bursts(sink_socket):
    clock = FakeClock()
    s = timed_sender(sink_socket, clock, min_interval=0.01)
    for _ in range(10):  # ten frames handed over at the same instant
        s.send_frame(np.zeros((14, 2)), None, 0.0)
    s.close()
    gaps = np.diff(s.times)
    assert len(s.times) == 10 and gaps.min() >= 0.01 - 1e-9
    assert s.stats.sent == 10 and s.stats.waits == 9


class StallingReader(io.BytesIO):
    """A stream whose reader blocks for ``stall`` seconds (of the fake clock) at byte ``at``."""

    def __init__(self, data, clock, at, stall):
        super().__init__(data)
        self.clock, self.at, self.stall = clock, at, stall

    def read(self, n=-1):
        if self.stall and self.tell() >= self.at:
            self.clock.t += self.stall
            self.stall = 0
        return super().read(n)


def test_replay_follows_record_timestamps_and_recovers_from_a_stall(sink_socket):
    data = stream_bytes(2.0)
    recs = protocol.iter_records(io.BytesIO(data))
    at = 12 + sum(12 + len(r.data) for _, r in zip(range(21), recs))  # before frame 20
    clock = FakeClock()
    s = timed_sender(sink_socket, clock)
    st = vmc.run_vmc_out(StallingReader(data, clock, at, 3.0), s, speed=2.0, clock=clock, sleep=clock.sleep)
    s.close()
    assert st.frames == 60 and st.reanchors == 1
    gaps = np.diff(s.times)
    assert np.allclose(gaps[:19], 1 / 60, atol=1e-6)  # 30 fps at speed 2
    assert gaps[19] == pytest.approx(3.0, abs=0.02)  # the stall itself
    assert np.allclose(gaps[20:], 1 / 60, atol=1e-6)  # no catch-up burst after it


def test_replay_skips_frames_before_any_calibration_and_bad_packets(sink_socket):
    data = stream_bytes(0.5)
    no_cal = rewrite(data, lambda i, r: i != 0)
    s = vmc_core.VmcSender("127.0.0.1", sink_socket, min_interval=0)
    st = vmc.run_vmc_out(io.BytesIO(no_cal), s, speed=1000)
    assert st.frames == 0 and st.before_calibration == 15
    b = io.BytesIO()
    w = protocol.StreamWriter(b)
    for i, r in enumerate(protocol.iter_records(io.BytesIO(data))):
        w.write(b"\xfc\x01\x01garbage" if i == 3 else r.data, r.t_us)
    st = vmc.run_vmc_out(io.BytesIO(b.getvalue()), s, speed=1000)
    s.close()
    assert st.frames == 14 and st.bad_packets == 1


# ------------------------------------------------------------------ standalone command


def test_standalone_command_replays_a_file(tmp_path, capsys):
    path = tmp_path / "s.fcs"
    path.write_bytes(stream_bytes(1.0))
    with receiver() as (port, rec):
        assert (
            client_cli.replay_vmc_main(
                ["--stream", str(path), "--vmc-out", f"127.0.0.1:{port}", "--speed", "10"]
            )
            == 0
        )
        assert rec.wait_for(30) == 30
    assert "sent 30 frames" in capsys.readouterr().err


def test_standalone_command_plays_a_fap_file(tmp_path):
    from protocol.fap import stream_to_fap

    out = io.StringIO()
    stream_to_fap(io.BytesIO(stream_bytes(1.0)), out, name="t")
    p = tmp_path / "t.fap"
    p.write_text(out.getvalue())
    with receiver() as (port, rec):
        assert (
            client_cli.replay_vmc_main(["--fap", str(p), "--vmc-out", f"127.0.0.1:{port}", "--speed", "10"])
            == 0
        )
        assert rec.wait_for(30) == 30
    names = [m[0] for m in contents(rec.datagrams[-1])]
    assert "/VMC/Ext/Bone/Pos" in names


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--stream", "{missing}", "--vmc-out", "127.0.0.1:9"], "cannot read .*missing"),
        (["--stream", "{good}", "--vmc-out", "127.0.0.1:0"], "bad port"),
        (["--stream", "{good}", "--vmc-out", ""], "--vmc-out is empty"),
        (["--stream", "{good}", "--vmc-out", "no-such-host.invalid:9"], "cannot resolve"),
        (["--stream", "{good}", "--vmc-out", "127.0.0.1:9", "--map", "{badmap}"], "invalid TOML"),
        (["--stream", "{cut}", "--vmc-out", "127.0.0.1:9"], r"stream truncated .*sent 14 frames"),
        (["--stream", "{notstream}", "--vmc-out", "127.0.0.1:9"], "bad magic"),
        (["--fap", "{badfap}", "--vmc-out", "127.0.0.1:9"], "line 2: mask has 3 entries"),
    ],
)
def test_standalone_command_errors_are_one_line(tmp_path, capsys, argv, match):
    good = tmp_path / "good"
    good.write_bytes(stream_bytes(0.5))
    files = {
        "missing": tmp_path / "missing",
        "good": good,
        "badmap": tmp_path / "m.toml",
        "cut": tmp_path / "cut",
        "notstream": tmp_path / "ns",
        "badfap": tmp_path / "b.fap",
    }
    files["badmap"].write_text("[shapes\n")
    files["cut"].write_bytes(good.read_bytes()[:-5])
    files["notstream"].write_bytes(b"hello, this is not a stream")
    files["badfap"].write_text("2.1 x 25 1\n0 0 1\n0 5\n")
    argv = [a.format(**files) for a in argv]
    assert client_cli.replay_vmc_main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    import re

    assert re.search(match, err), err


def test_without_python_osc_the_cli_still_parses_and_says_what_to_install(monkeypatch, capsys):
    import sys

    for name in [m for m in sys.modules if m == "pythonosc" or m.startswith("pythonosc.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "pythonosc", None)  # import pythonosc -> ImportError
    ap = argparse.ArgumentParser()
    client_cli.add_vmc_arguments(ap)
    args = ap.parse_args(["--vmc-out", "127.0.0.1:39539"])
    with pytest.raises(vmc_core.MissingPythonOsc, match=r"pip install 'facecast\[vmc\]'"):
        vmc.make_vmc_sink(args.vmc_out, args.vmc_map)
    assert client_cli.replay_vmc_main(["--stream", "-", "--vmc-out", "127.0.0.1:39539"]) == 2
    assert "needs python-osc" in capsys.readouterr().err
