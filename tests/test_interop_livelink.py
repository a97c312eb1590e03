"""Live Link Face output (Unreal, MetaHumans): the packet against two independent decoders, the one
mapping table, head and eye rotations, the frame time, held and faded values, options, the daemon
and the client.

The decoders: ``pylivelinkface`` from PyPI (a test dependency; what Python users of Live Link Face
read packets with) and :func:`read_livelink` below, written from the documented layout
(docs/interop.md cites it) and stricter: it checks every length and the packet's exact size.
"""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from interop_support import frames as stream_frames
from interop_support import serve, stop
from pylivelinkface import FaceBlendShape, PyLiveLinkFace

import protocol
from interop import blendshapes as bs
from interop import livelink as ll
from interop.measured import FADE_S, HOLD_S, OutputFrame
from protocol import HeadPose
from protocol.frame import Eyes, EyeState
from tracker_server.synthetic.expressions import ExpressionScript, channels_to_params

ROOT = Path(__file__).resolve().parent.parent
WALL = 1_700_000_000_000_000  # 2023-11-14 22:13:20 UTC, in microseconds

# The 61 values as Unreal's EARFaceBlendShape lists them (the layout's documentation).
UNREAL_ORDER = [b.name for b in FaceBlendShape]


def read_livelink(data: bytes) -> dict:
    """A receiver written from the documented layout: every length checked, nothing left over."""
    assert data[0] == 6, "packet version 6"
    off = 1
    strings = []
    for _ in range(2):
        (n,) = struct.unpack_from(">i", data, off)
        assert 0 < n <= 256
        strings.append(data[off + 4 : off + 4 + n].decode("utf-8"))
        off += 4 + n
    number, sub, num, den = struct.unpack_from(">ifii", data, off)
    off += 16
    assert data[off] == 61
    values = struct.unpack_from(">61f", data, off + 1)
    assert len(data) == off + 1 + 61 * 4, "nothing after the curves"
    assert all(math.isfinite(v) for v in values)
    return {
        "device": strings[0],
        "subject": strings[1],
        "frame": number,
        "subframe": sub,
        "rate": Fraction(num, den),
        "curves": dict(zip(UNREAL_ORDER, values)),
    }


def pascal(name: str) -> str:
    return name[0].upper() + name[1:]


def frame(params=None, pose=None, t=0.0, **kw):
    p = channels_to_params({}) if params is None else params
    return OutputFrame(np.asarray(p, float), pose, t, wall_us=kw.pop("wall_us", WALL), **kw)


def test_pylivelinkface_decodes_the_packet_fields_and_every_curve():
    p = ExpressionScript(seed=3, duration=10).params(4.0)
    eyes = Eyes(EyeState(0.3, (12.0, 6.0)), EyeState(0.95, (8.0, -4.0)))
    enc = ll.LiveLinkEncoder(subject="Ada")
    data = enc.encode(frame(p, HeadPose(yaw=20.0, pitch=-10.0, roll=5.0), eyes=eyes))
    assert len(data) == 270 + 36 + 3
    ok, face = PyLiveLinkFace.decode(data)
    assert ok and face.name == "Ada" and face.fps == 60 and face._denominator == 1
    assert face.uuid == "$" + enc.device_id and len(enc.device_id) == 36  # its '$' is the length byte
    mine = read_livelink(data)
    assert mine["subject"] == "Ada" and mine["device"] == enc.device_id and mine["rate"] == 60
    assert face._frames == mine["frame"] and face._sub_frame == pytest.approx(mine["subframe"])
    for b in FaceBlendShape:
        assert face.get_blendshape(b) == pytest.approx(mine["curves"][b.name]), b.name
    # The ARKit curves are the mapping's weights (the table VMC and iFacialMocap use).
    w = bs.weights(p, eyes=eyes)
    for name in ll.ARKIT_ORDER:
        want = w[name] if name in w else 0.0  # nothing observes the others: at rest
        assert mine["curves"][pascal(name)] == pytest.approx(want, abs=1e-6), name
    assert mine["curves"]["JawOpen"] > 0.05 or mine["curves"]["MouthSmileLeft"] > 0.05


def test_the_curves_follow_the_one_mapping_table_and_its_tuning(tmp_path):
    # One table: a TOML tuning changes VMC's jawOpen and Live Link's JawOpen alike.
    p = channels_to_params({"jaw": 0.5})
    doc = tmp_path / "m.toml"
    doc.write_text("[shapes.jawOpen]\nfull = 0.3\n\n[shapes.mouthSmileLeft]\nenabled = false\n")
    m = bs.load_mapping(doc)
    for mapping in (bs.DEFAULT_MAPPING, m):
        got = read_livelink(ll.LiveLinkEncoder(mapping).encode(frame(p)))["curves"]
        assert got["JawOpen"] == pytest.approx(bs.output_weights(p, mapping)["jawOpen"], abs=1e-6)
    assert read_livelink(ll.LiveLinkEncoder(m).encode(frame(p)))["curves"]["MouthSmileLeft"] == 0.0
    assert ll.CURVES[:52] == tuple(n[0].lower() + n[1:] for n in UNREAL_ORDER[:52])
    assert ll.CURVES[52:] == tuple(UNREAL_ORDER[52:])


@pytest.mark.parametrize(
    "pose, curve, sign",
    [
        # yaw > 0 turns the face to image right: the performer's own left (ARKit yaw > 0)
        (HeadPose(yaw=20.0), "HeadYaw", +1),
        (HeadPose(pitch=15.0), "HeadPitch", +1),  # chin down
        # roll > 0 (clockwise in the image) tilts to the performer's left shoulder: ARKit roll < 0
        (HeadPose(roll=10.0), "HeadRoll", -1),
    ],
)
def test_head_rotation_in_radians_in_the_arkit_face_frame(pose, curve, sign):
    deg = max(abs(pose.yaw), abs(pose.pitch), abs(pose.roll))
    got = read_livelink(ll.LiveLinkEncoder().encode(frame(pose=pose)))["curves"]
    assert got[curve] == pytest.approx(sign * math.radians(deg), abs=1e-6)
    others = {"HeadYaw", "HeadPitch", "HeadRoll"} - {curve}
    assert all(got[o] == pytest.approx(0.0, abs=1e-7) for o in others)
    mirrored = read_livelink(ll.LiveLinkEncoder(bs.Mapping(mirror=True)).encode(frame(pose=pose)))
    flip = -1 if curve in ("HeadYaw", "HeadRoll") else 1
    assert mirrored["curves"][curve] == pytest.approx(flip * got[curve], abs=1e-6)
    gains = bs.mapping_from_dict({"livelink": {"yaw": -1.0, "pitch": 0.5, "roll": -1.0}})
    tuned = read_livelink(ll.LiveLinkEncoder(gains).encode(frame(pose=pose)))["curves"][curve]
    assert tuned == pytest.approx({"HeadYaw": -1, "HeadPitch": 0.5, "HeadRoll": -1}[curve] * got[curve])


def test_measured_eyes_become_blinks_looks_and_eye_rotations():
    # The performer's right eye (image left) half shut and turned to the performer's left and
    # down; the left eye open, its iris not seen.
    eyes = Eyes(EyeState(0.45, (16.0, 9.0)), EyeState(1.0, None))
    got = read_livelink(ll.LiveLinkEncoder().encode(frame(eyes=eyes)))["curves"]
    assert got["EyeBlinkRight"] == pytest.approx((0.55 - 0.1) / 0.7, abs=1e-6)
    assert got["EyeBlinkLeft"] == 0.0
    assert got["EyeLookInRight"] == pytest.approx((16 - 2) / 38, abs=1e-6)  # towards the nose
    assert got["EyeLookOutRight"] == 0.0
    assert got["EyeLookDownRight"] == pytest.approx((9 - 2) / 33, abs=1e-6)
    assert got["RightEyeYaw"] == pytest.approx(math.radians(16.0), abs=1e-6)
    assert got["RightEyePitch"] == pytest.approx(math.radians(9.0), abs=1e-6)
    assert got["LeftEyeYaw"] == 0.0 and got["LeftEyeRoll"] == 0.0  # never measured: at rest


def test_values_not_measured_are_held_then_faded_to_rest():
    enc = ll.LiveLinkEncoder()
    open_turned = Eyes(EyeState(0.1, (20.0, 0.0)), EyeState(0.1, (20.0, 0.0)))
    smile = channels_to_params({"smile": 1.0})
    pose = HeadPose(yaw=25.0)
    seen = read_livelink(enc.encode(frame(smile, pose, 0.0, eyes=open_turned)))["curves"]
    blink, look, yaw, smile_w = (
        seen["EyeBlinkLeft"],
        seen["LeftEyeYaw"],
        seen["HeadYaw"],
        seen["MouthSmileRight"],
    )
    assert blink > 0.9 and look > 0.3 and yaw > 0.4 and smile_w > 0.5
    predicted = tuple(i == 10 for i in range(14))  # m10: the performer's right mouth corner
    curves = {}
    for t in (0.1, HOLD_S, HOLD_S + FADE_S / 2, HOLD_S + FADE_S + 0.05):
        f = frame(smile, pose, t, eyes=None, predicted=predicted, pose_unsure=True)
        curves[t] = read_livelink(enc.encode(f))["curves"]
    held, half, gone = curves[0.1], curves[HOLD_S + FADE_S / 2], curves[HOLD_S + FADE_S + 0.05]
    assert held["EyeBlinkLeft"] == pytest.approx(blink) and held["LeftEyeYaw"] == pytest.approx(look)
    assert curves[HOLD_S]["EyeBlinkLeft"] == pytest.approx(blink)
    assert half["EyeBlinkLeft"] == pytest.approx(blink / 2, abs=1e-5)
    assert half["MouthSmileRight"] == pytest.approx(smile_w / 2, abs=1e-5)
    assert gone["EyeBlinkLeft"] == 0.0 and gone["LeftEyeYaw"] == 0.0 and gone["MouthSmileRight"] == 0.0
    assert gone["MouthSmileLeft"] == pytest.approx(seen["MouthSmileLeft"])  # measured all along
    # The unsure head is never faded: held still at the last sure pose...
    assert all(c["HeadYaw"] == pytest.approx(yaw) for c in curves.values())
    # ...and eased onto the measured pose once the tracker is sure again.
    t1 = HOLD_S + FADE_S + 0.1
    back = read_livelink(enc.encode(frame(smile, HeadPose(yaw=-5.0), t1)))["curves"]["HeadYaw"]
    later = read_livelink(enc.encode(frame(smile, HeadPose(yaw=-5.0), t1 + 0.3)))["curves"]["HeadYaw"]
    assert back == pytest.approx(yaw) and later == pytest.approx(math.radians(-5.0), abs=1e-6)


def test_frame_time_is_the_capture_time_of_day_at_the_rate():
    enc = ll.LiveLinkEncoder(fps=60)
    local_day = (WALL / 1e6 + time.localtime(WALL / 1e6).tm_gmtoff) % 86400
    got = read_livelink(enc.encode(frame(wall_us=WALL + 25_000)))
    assert got["rate"] == 60
    assert got["frame"] + got["subframe"] == pytest.approx((local_day + 0.025) * 60, abs=1e-3)
    ntsc = read_livelink(ll.LiveLinkEncoder(fps=29.97).encode(frame()))
    assert ntsc["rate"] == Fraction(30000, 1001)
    # No Unix-epoch capture time (a replayed FAP file): anchored once on the wall clock.
    anchored = ll.LiveLinkEncoder(fps=30, clock=lambda: WALL / 1e6)
    a = read_livelink(anchored.encode(frame(t=0.0, wall_us=None)))
    b = read_livelink(anchored.encode(frame(t=1.0, wall_us=None)))
    assert (b["frame"] + b["subframe"]) - (a["frame"] + a["subframe"]) == pytest.approx(30.0, abs=1e-3)
    assert 0.0 <= a["subframe"] < 1.0


@pytest.mark.parametrize(
    "subject, fps, match",
    [
        ("", 60, "give 1 to 64 printable characters"),
        ("a\nb", 60, "printable"),
        ("x" * 65, 60, "64"),
        ("ok", 0, "1 to 240"),
        ("ok", 1000, "1 to 240"),
        ("ok", math.nan, "1 to 240"),
    ],
)
def test_bad_subject_or_rate_is_one_line(subject, fps, match):
    with pytest.raises(ValueError, match=match) as e:
        ll.LiveLinkEncoder(subject=subject, fps=fps)
    assert "\n" not in str(e.value)


def test_command_line_options_and_their_errors():
    import argparse

    from interop.cli import add_output_arguments, output_spec
    from interop.outputs import outputs_from_spec

    p = argparse.ArgumentParser()
    add_output_arguments(p)
    for argv, msg in [
        (["--livelink-out", "127.0.0.1:0"], "bad port"),
        (["--livelink-out", "127.0.0.1", "--livelink-out", "127.0.0.1:11111"], "given twice"),
        (["--livelink-out", "127.0.0.1", "--livelink-subject", ""], "--livelink-subject"),
        (["--livelink-out", "127.0.0.1", "--livelink-fps", "0"], "--livelink-fps"),
    ]:
        with pytest.raises(ValueError, match=msg) as e:
            outputs_from_spec(output_spec(p.parse_args(argv)))
        assert "\n" not in str(e.value)
    argv = ["--livelink-out", "127.0.0.1", "--livelink-subject", "Face1"]
    outs = outputs_from_spec(output_spec(p.parse_args(argv)))
    try:
        [o] = outs.outputs
        assert o.describe() == "Live Link 127.0.0.1:11111" and o.encoder.subject == "Face1"
    finally:
        outs.close()


finite_or_nan = st.one_of(st.floats(-3, 3), st.just(math.nan))
eye = st.none() | st.builds(
    EyeState,
    st.floats(0, 1),
    st.none() | st.tuples(st.floats(-63.5, 63.5), st.floats(-63.5, 63.5)),
)


@settings(max_examples=150, deadline=None)
@given(
    arrays(np.float64, (14, 2), elements=finite_or_nan),
    st.none() | st.builds(HeadPose, st.floats(-180, 180), st.floats(-180, 180), st.floats(-180, 180)),
    st.none() | st.builds(Eyes, eye, eye),
    st.booleans(),
    st.lists(st.booleans(), min_size=14, max_size=14),
)
def test_fuzz_every_frame_is_one_readable_packet(params, pose, eyes, unsure, predicted):
    enc = ll.LiveLinkEncoder(bs.Mapping(head_gain=(1e6, 1.0, 1.0)))
    for t in (0.0, 0.5):
        data = enc.encode(frame(params, pose, t, eyes=eyes, pose_unsure=unsure, predicted=tuple(predicted)))
        got = read_livelink(data)
        assert len(data) == 314 and all(0 <= got["curves"][n] <= 1 for n in UNREAL_ORDER[:52])
        assert PyLiveLinkFace.decode(data)[0]


def udp_receiver():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    return s


def receive(rx, until, seconds=60.0):
    got, end = [], time.monotonic() + seconds
    while time.monotonic() < end and not until(got):
        try:
            got.append(rx.recv(65536))
        except TimeoutError:
            pass
    return got


@pytest.mark.slow
def test_serve_sends_a_real_face_to_unreal_as_live_link_face(tmp_path):
    # A real face from a video file, tracked by the daemon, read by pylivelinkface; every packet
    # is the daemon's own frame (its recording) through the one mapping, at its capture time.
    rx = udp_receiver()
    clip = ROOT / "tests" / "data" / "surprise.avi"
    record = tmp_path / "take.fcs"
    p = serve(
        "--source",
        f"file:{clip}",
        "--loop",
        "--config",
        clip.with_suffix(".toml"),
        "--record",
        record,
        "--livelink-out",
        f"127.0.0.1:{rx.getsockname()[1]}",
        "--livelink-subject",
        "Surprise",
    )
    try:
        got = receive(rx, lambda g: len(g) >= 20)
    finally:
        rc, err = stop(p)
        rx.close()
    assert rc == 0 and "Traceback" not in err, err
    assert len(got) >= 20, err
    faces = [PyLiveLinkFace.decode(d) for d in got]
    assert all(ok and f.name == "Surprise" and f.fps == 60 for ok, f in faces)
    mine = [read_livelink(d) for d in got]
    assert len({m["device"] for m in mine}) == 1
    # The same frames, in the same order, as the daemon recorded for its clients.
    sent = [pkt for _, pkt in stream_frames(record.read_bytes())][: len(mine)]
    assert len(sent) == len(mine)
    enc = ll.LiveLinkEncoder(subject="Surprise")
    t0 = sent[0].t_us
    for m, pkt in zip(mine, sent):
        dt = ((pkt.t_us - t0) % protocol.frame.TIME_MOD) / 1e6
        want = read_livelink(enc.encode(OutputFrame.from_packet(pkt, dt)))["curves"]
        assert m["curves"] == pytest.approx(want, abs=1e-6)
        # the frame time is the capture time: it advances as the packets' capture times do
        step = (m["frame"] + m["subframe"]) - (mine[0]["frame"] + mine[0]["subframe"])
        assert step == pytest.approx(dt * 60, abs=1e-2)
    assert any(abs(m["curves"]["HeadYaw"]) > 0 for m in mine)  # the real head pose, not a 0
    # The tracker measures this clip's eyes, wide open and looking at the camera: no blink,
    # and the eyes turned a little at most.
    assert all(m["curves"]["EyeBlinkLeft"] == 0.0 for m in mine)
    assert all(abs(m["curves"]["LeftEyeYaw"]) < 0.35 for m in mine)


@pytest.mark.slow
def test_the_client_sends_live_link_from_a_stream(tmp_path):
    from client_support import run_client
    from interop_support import stream_bytes

    s = tmp_path / "take.fcs"
    s.write_bytes(stream_bytes(seconds=1.5))
    rx = udp_receiver()
    box = {}
    args = ("--stream", s, "--no-window", "--livelink-out", f"127.0.0.1:{rx.getsockname()[1]}")
    t = threading.Thread(target=lambda: box.update(r=run_client(*args, "--livelink-fps", "30")))
    t.start()
    got = receive(rx, lambda g: not t.is_alive() and len(g) > 0, seconds=90)
    t.join(5)
    rx.close()
    assert box["r"].returncode == 0, box["r"].stderr
    assert len(got) >= 30
    decoded = [read_livelink(d) for d in got]
    assert {d["subject"] for d in decoded} == {"facecast"} and {d["rate"] for d in decoded} == {30}
    assert len({round(d["curves"]["HeadYaw"], 5) for d in decoded}) > 3  # the recorded head moves
