"""Daemon outputs: one `serve` drives a VMC and an iFacialMocap receiver at once; dead or slow receivers never stall it.

The iFacialMocap receiver here is written from the format's description
(docs/interop.md, after the public receivers cited there), not with facecast's
own parser: spaces ignored, exactly one '=', ``NAME-INT|`` blendshapes before
it, ``head#`` with six numbers after it, every entry closed by '|'.
"""

from __future__ import annotations

import errno
import logging
import math
import re
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from daemon_support import make_daemon
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from interop_support import serve, stop
from pythonosc.osc_bundle import OscBundle

from interop import blendshapes as bs
from interop import ifacialmocap as ifm
from interop.outputs import IfmFrameEncoder, OutputFrame, OutputSet, RateLimitedWarning, UdpOutput, VmcEncoder
from protocol import HeadPose
from protocol.frame import Eyes, EyeState
from protocol.layout import EXPRESSION
from tracker_server.synthetic.expressions import ExpressionScript

ROOT = Path(__file__).resolve().parent.parent
ARKIT_SIDE = re.compile(r"^[a-z][A-Za-z]+(_L|_R)?$")


def read_ifm(text: str):
    """A receiver after the published description: ({name: 0..100}, [rx, ry, rz, px, py, pz])."""
    text = text.replace(" ", "")
    assert text.count("=") == 1, "exactly one '=' separates blendshapes from poses"
    shapes_part, pose_part = text.split("=")
    assert shapes_part.endswith("|") and pose_part.endswith("|")
    shapes = {}
    for entry in shapes_part[:-1].split("|"):
        name, value = entry.rsplit("-", 1)
        assert ARKIT_SIDE.match(name), name
        assert value.isdigit() and 0 <= int(value) <= 100, entry
        shapes[name] = int(value)
    head = None
    for entry in pose_part[:-1].split("|"):
        key, nums = entry.split("#")
        vals = [float(v) for v in nums.split(",")]
        if key == "head":
            assert len(vals) == 6
            head = vals
        else:
            assert key in ("rightEye", "leftEye") and len(vals) == 3
    assert head is not None
    return shapes, head


def udp_receiver():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.1)
    return s


def collect(socks, seconds):
    got = {s: [] for s in socks}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for s in socks:
            try:
                got[s].append((time.monotonic(), s.recv(65536)))
            except TimeoutError:
                pass
    return got


@pytest.mark.slow
def test_one_serve_drives_a_vmc_and_an_ifacialmocap_receiver_at_once():
    vmc_rx, ifm_rx = udp_receiver(), udp_receiver()
    p = serve(
        "--source",
        "synthetic:demo",
        "--vmc-out",
        f"127.0.0.1:{vmc_rx.getsockname()[1]}",
        "--ifm-out",
        f"127.0.0.1:{ifm_rx.getsockname()[1]}",
    )
    try:
        # Wait for the first datagrams (the tracker calibrates first), then take 2 s.
        first = collect([vmc_rx, ifm_rx], 0.0)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not all(first.values()):
            for s, got in collect([vmc_rx, ifm_rx], 0.3).items():
                first[s] += got
        assert all(first.values()), "no datagrams from serve"
        got = collect([vmc_rx, ifm_rx], 2.0)
    finally:
        rc, err = stop(p)
        vmc_rx.close()
        ifm_rx.close()
    assert rc == 0 and "Traceback" not in err
    vmc_dg, ifm_dg = got[vmc_rx], got[ifm_rx]
    # Paced at the frame rate (30 fps), one datagram per frame to each receiver.
    for dgs in (vmc_dg, ifm_dg):
        assert 40 <= len(dgs) <= 70, len(dgs)
        gaps = np.diff([t for t, _ in dgs])
        assert np.median(gaps) > 0.015
    rotations, eyed, looked = [], [], []

    def bones(b):
        return {m.params[0] for m in b if m.address == "/VMC/Ext/Bone/Pos"}

    for _, d in vmc_dg:
        b = OscBundle(d)
        addresses = [m.address for m in b]
        assert addresses.count("/VMC/Ext/Blend/Apply") == 1 and "/VMC/Ext/OK" in addresses
        assert "/VMC/Ext/Bone/Pos" in addresses
        vals = {m.params[0]: m.params[1] for m in b if m.address == "/VMC/Ext/Blend/Val"}
        assert all(0.0 <= v <= 1.0 for v in vals.values())
        [bone] = [m.params for m in b if m.address == "/VMC/Ext/Bone/Pos" and m.params[0] == "Head"]
        assert abs(sum(q * q for q in bone[4:]) - 1) < 1e-4
        rotations.append(tuple(round(q, 4) for q in bone[4:]))
        eyed.append({"Blink_L", "eyeBlinkLeft", "eyeBlinkRight"} <= set(vals))
        looked.append({"LeftEye", "RightEye"} <= bones(b))
    heads = []
    for _, d in ifm_dg:
        shapes, head = read_ifm(d.decode("ascii"))
        # every ARKit shape but the eyes', which are sent only while the tracker measures them
        names = set(ifm.IFM_NAMES.values())
        assert {n for n in names if not n.startswith("eye")} <= set(shapes) <= names
        assert "mouthSmile_L" in shapes and "mouthLeft" in shapes
        assert "mouthSmileLeft" not in shapes
        heads.append(tuple(head))
        eyed.append({"eyeBlink_L", "eyeBlink_R"} <= set(shapes))
        looked.append("leftEye#" in d.decode())
    # Real tracking: the performer's head moves, in both outputs (the expression stays
    # near neutral in the first seconds; the weights themselves are the unit tests').
    assert len(set(rotations)) > 3 and len(set(heads)) > 3
    # The tracker measures the synthetic performer's eyes: both outputs carry them, the
    # blinks on every frame whose eyes were measured, the eye bones or rotations on those
    # whose irises were seen (not in a blink).
    assert np.mean(eyed) > 0.9 and np.mean(looked) > 0.6, (np.mean(eyed), np.mean(looked))


def test_outputs_never_slow_the_tracker_even_when_a_receiver_hangs():
    class Hanging:
        protocol = "test"
        calls = 0

        def encode(self, frame):
            Hanging.calls += 1
            time.sleep(0.5)  # a receiver (or a bug) that takes half a second per frame
            return b"x"

    daemon = make_daemon(fps=60.0)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    slow = UdpOutput("127.0.0.1", sink.getsockname()[1], Hanging())
    daemon.outputs = OutputSet([slow])
    import asyncio

    async def run():
        daemon.outputs.start()
        await daemon.start()
        await asyncio.sleep(1.2)
        processed = daemon.processed
        status = daemon.status()
        await daemon.close()
        daemon.outputs.close()
        return processed, status

    processed, status = asyncio.run(run())
    sink.close()
    assert processed >= 50  # ~60 fps while the output managed 2-3 frames
    assert Hanging.calls <= 4 and slow.stats.dropped >= 40
    assert status["outputs"][f"test 127.0.0.1:{slow.address[1]}"]["dropped"] >= 40


def test_a_dead_receiver_costs_nothing_and_failing_sends_are_reported_once(caplog):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there
    out = UdpOutput("127.0.0.1", port, VmcEncoder(), min_interval=0.0)
    frame = OutputFrame(ExpressionScript(seed=2, duration=5).params(1.0), HeadPose(), 0.0)
    out.start()
    t0 = time.perf_counter()
    for _ in range(200):
        out.offer(frame)
    offer_time = time.perf_counter() - t0
    assert wait(lambda: out.stats.sent + out.stats.dropped == 200)
    assert offer_time < 0.2  # handing over 200 frames, not sending them

    class Unreachable:  # what a pulled cable or a full buffer looks like
        def sendto(self, data, addr):
            raise OSError(errno.ENETUNREACH, "Network is unreachable")

        def close(self):
            pass

    out.sock.close()
    out.sock = Unreachable()
    with caplog.at_level(logging.WARNING, "interop.outputs"):
        for _ in range(50):
            out.offer(frame)
            time.sleep(0.002)
        assert wait(lambda: out.stats.send_errors >= 20)
        out.close()
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and "Network is unreachable (is the receiver running?)" in lines[0]


def wait(cond, timeout=5.0):
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)
    return cond()


def test_udp_output_paces_datagrams_and_bounds_its_queue():
    class Clock:
        t = 0.0

        def __call__(self):
            return self.t

    clock = Clock()
    sleeps = []

    def sleep(dt):
        sleeps.append(dt)
        clock.t += dt

    rx = udp_receiver()
    out = UdpOutput(
        "127.0.0.1", rx.getsockname()[1], IfmFrameEncoder(), min_interval=0.01, clock=clock, sleep=sleep
    )
    frame = OutputFrame(ExpressionScript(seed=2, duration=5).params(1.0), HeadPose(yaw=5), 0.0)
    for _ in range(5):  # frames arriving all at once
        assert out.send(frame) > 0
    assert sleeps == [pytest.approx(0.01)] * 4  # spaced, never a burst
    for _ in range(10):
        out.offer(frame)  # not started: the queue keeps the newest two
    assert len(out._queue) == 2 and out.stats.dropped == 8
    out.close()
    rx.close()


def test_rate_limited_warning_reports_once_per_interval_with_the_count(caplog):
    t = [0.0]
    w = RateLimitedWarning(logging.getLogger("t"), "X", interval=10, clock=lambda: t[0])
    with caplog.at_level(logging.WARNING, "t"):
        for i in range(50):
            t[0] = i * 0.5  # 25 s of failures, twice a second
            w("down")
    msgs = [r.getMessage() for r in caplog.records]
    assert msgs == [
        "X: down",
        "X: down (19 more like it since the last report)",
        "X: down (19 more like it since the last report)",
    ]


def test_output_command_line_errors_are_one_line(tmp_path, monkeypatch):
    import argparse

    real = socket.getaddrinfo

    def resolve(host, *a, **k):  # no DNS in the tests: "a.invalid" fails as a resolver would
        if host == "a.invalid":
            raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")
        return real(host, *a, **k)

    monkeypatch.setattr(socket, "getaddrinfo", resolve)

    from interop.cli import add_output_arguments, output_spec
    from interop.outputs import outputs_from_spec

    p = argparse.ArgumentParser()
    add_output_arguments(p)
    assert outputs_from_spec(output_spec(p.parse_args([]))) is None
    for argv, msg in [
        (["--vmc-out", "127.0.0.1:0"], "bad port"),
        (["--ifm-out", ":49983"], "no host"),
        (["--vmc-out", "a.invalid"], "cannot resolve"),
        (["--ifm-out", "127.0.0.1", "--ifm-out", "127.0.0.1:49983"], "given twice"),
        (["--vts", "127.0.0.1:x"], "bad port"),
        (["--vmc-out", "127.0.0.1", "--map", str(tmp_path / "none.toml")], "cannot read"),
        (["--vts", "--vts-token", str(tmp_path)], "not a regular file"),
    ]:
        with pytest.raises(ValueError, match=msg) as e:
            outputs_from_spec(output_spec(p.parse_args(argv)))
        assert "\n" not in str(e.value)
    a = p.parse_args(["--vmc-out", "127.0.0.1", "--ifm-out", "127.0.0.1", "--vts"])
    outs = outputs_from_spec(output_spec(a))
    try:
        assert [o.describe() for o in outs.outputs] == [
            "VMC 127.0.0.1:39539",
            "iFacialMocap 127.0.0.1:49983",
            "VTube Studio ws://127.0.0.1:8001",
        ]
    finally:
        outs.close()


# ------------------------------------------------------------------ iFacialMocap encoding


def test_ifm_names_sides_and_the_whole_mouth_shapes():
    assert ifm.ifm_name("mouthSmileLeft") == "mouthSmile_L"
    assert ifm.ifm_name("eyeLookInRight") == "eyeLookIn_R"
    assert ifm.ifm_name("mouthLeft") == "mouthLeft" and ifm.ifm_name("jawRight") == "jawRight"
    assert ifm.ifm_name("browInnerUp") == "browInnerUp"
    names = set(ifm.IFM_NAMES.values())
    assert len(names) == 52 and all(ARKIT_SIDE.match(n) for n in names)


def test_ifm_frame_weights_head_and_versions():
    script = ExpressionScript(seed=5, duration=10)
    params = script.params(3.0)
    pose = HeadPose(yaw=15.0, pitch=-5.0, roll=3.0)
    enc = ifm.IfmEncoder()
    shapes, head = read_ifm(enc.encode(params, pose).decode())
    w = bs.weights(params)
    assert shapes["jawOpen"] == round(100 * w["jawOpen"])
    assert shapes["mouthSmile_L"] == round(100 * w["mouthSmileLeft"])
    assert shapes["tongueOut"] == 0  # nothing observes it: zero, as the iPhone app sends
    assert not any(n.startswith("eye") for n in shapes)  # eyes not measured: not sent at all
    # The head Euler angles are the VMC Head bone's rotation, in degrees.
    q = bs.euler_to_quaternion(*head[:3])
    assert np.allclose(q, bs.head_rotation(pose), atol=1e-4)
    assert head[3:] == [0.0, 0.0, 0.0]
    # No head pose this frame: the last one is kept, not snapped to the front.
    _, head2 = read_ifm(enc.encode(params, None).decode())
    assert head2 == head
    # Version 2 uses '&'; send_unobserved = false sends only what the beads see.
    m = bs.mapping_from_dict({"ifacialmocap": {"version": 2, "send_unobserved": False}})
    text = ifm.IfmEncoder(m).encode(params, pose).decode()
    assert "&" in text.split("=")[0] and "-" not in text.split("=")[0]
    parsed, _ = ifm.parse_text(text)
    assert "eyeBlink_L" not in parsed and "jawOpen" in parsed
    # Nothing tracked: nothing sent (the receiver holds its last frame).
    assert ifm.IfmEncoder().encode(np.full((14, 2), np.nan), pose) is None


@pytest.mark.parametrize(
    "doc, msg",
    [
        ({"ifacialmocap": {"version": 3}}, "must be 1"),
        ({"ifacialmocap": {"version": True}}, "must be 1"),
        ({"ifacialmocap": {"separator": "-"}}, "unknown key ifacialmocap.separator"),
        ({"ifacialmocap": {"send_unobserved": "yes"}}, "must be a bool"),
        ({"ifacialmocap": 1}, "must be a table"),
    ],
)
def test_bad_ifacialmocap_tables_are_refused(doc, msg):
    with pytest.raises(bs.ConfigError, match=msg):
        bs.mapping_from_dict(doc, "m.toml")


finite_or_nan = st.one_of(st.floats(-3, 3), st.just(math.nan))


eye_state = st.none() | st.builds(
    EyeState, st.floats(0, 1), st.none() | st.tuples(st.floats(-63.5, 63.5), st.floats(-63.5, 63.5))
)


@settings(max_examples=150, deadline=None)
@given(
    arrays(np.float64, (14, 2), elements=finite_or_nan),
    st.none()
    | st.builds(
        HeadPose,
        st.floats(-180, 180),
        st.floats(-180, 180),
        st.floats(-180, 180),
        st.floats(-3000, 3000),
        st.floats(-3000, 3000),
        st.floats(0.01, 6),
    ),
    st.none() | st.builds(Eyes, eye_state, eye_state),
    st.lists(st.booleans(), min_size=14, max_size=14),
    st.booleans(),
)
def test_fuzz_every_frame_encodes_to_a_receivable_datagram_or_nothing(params, pose, eyes, predicted, unsure):
    data = ifm.IfmEncoder().encode(params, pose, eyes=eyes, predicted=predicted, pose_unsure=unsure)
    if data is None:
        assert not np.isfinite(params[list(EXPRESSION)]).any()
        return
    shapes, head = read_ifm(data.decode("ascii"))
    assert all(math.isfinite(v) for v in head)
    assert len(data) < 1472  # one Ethernet MTU
    if eyes is None:
        assert not [n for n in shapes if n.startswith("eye")]


def test_the_client_feeds_the_same_outputs_from_a_stream(tmp_path):
    from client_support import run_client
    from interop_support import stream_bytes

    s = tmp_path / "take.fcs"
    s.write_bytes(stream_bytes(seconds=1.5))
    rx = udp_receiver()
    box = {}
    t = threading.Thread(
        target=lambda: box.update(
            r=run_client("--stream", s, "--no-window", "--ifm-out", f"127.0.0.1:{rx.getsockname()[1]}")
        )
    )
    t.start()
    got = []
    end = time.monotonic() + 60
    while t.is_alive() and time.monotonic() < end:
        try:
            got.append(rx.recv(65536))
        except TimeoutError:
            pass
    t.join(5)
    rx.close()
    assert box["r"].returncode == 0, box["r"].stderr
    assert len(got) >= 30  # ~45 frames played at their recorded pace
    heads = {tuple(read_ifm(d.decode())[1]) for d in got}
    assert len(heads) > 3
    bad = run_client("--stream", s, "--no-window", "--ifm-out", "127.0.0.1:99999")
    assert bad.returncode == 2 and "--ifm-out" in bad.stderr and "Traceback" not in bad.stderr
