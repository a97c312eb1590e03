"""Wire format: golden vectors, round trips, truncation, trailing bytes, range checks."""

import json
import math
from pathlib import Path

import msgpack
import numpy as np
import pytest

import protocol as p
from protocol.frame import HeadPose, pack_states, unpack_states
from protocol.vectors import NEUTRAL, SID, cases

VECTORS = json.loads((Path(__file__).parent / "golden" / "vectors.json").read_text())
CASES = cases()


def test_every_packet_type_has_a_golden_vector():
    kinds = {type(c).__name__ for c in CASES.values()}
    assert {
        "FramePacket",
        "CalibrationPacket",
        "Hello",
        "Welcome",
        "Auth",
        "AuthOk",
        "Subscribe",
        "Unsubscribe",
        "Recalibrate",
        "StatusRequest",
        "Status",
        "Bye",
        "Error",
    } <= kinds
    assert set(VECTORS) == set(CASES)


@pytest.mark.parametrize("name", sorted(VECTORS))
def test_golden_vector_encodes_and_decodes(name):
    data = bytes.fromhex(VECTORS[name])
    assert p.encode(CASES[name]) == data
    assert p.decode(data) == CASES[name]
    assert data[0] == 0xFC and data[1] == 2


V1_VECTORS = json.loads((Path(__file__).parent / "golden" / "vectors_v1.json").read_text())


@pytest.mark.parametrize("name", ["frame_minimal", "frame_auth", "frame_head_pose", "calibration"])
def test_v1_frames_and_calibrations_still_decode(name):
    """v1 recordings stay playable: frame and calibration layouts did not change in v2."""
    old = p.decode(bytes.fromhex(V1_VECTORS[name]))
    assert old.version == 1
    if isinstance(old, p.FramePacket):
        assert old._replace(version=2) == CASES[name]


def test_v2_welcome_requires_the_frame_counter_and_udp_port():
    body = msgpack.unpackb(bytes.fromhex(VECTORS["welcome"])[3:])
    for key in ("index", "udp"):
        partial = {k: v for k, v in body.items() if k != key}
        with pytest.raises(p.MalformedBody, match=f"missing required field '{key}'"):
            p.decode(bytes.fromhex("fc0211") + msgpack.packb(partial))
    with pytest.raises(p.FieldOutOfRange, match="field index"):
        p.decode(bytes.fromhex("fc0211") + msgpack.packb({**body, "index": -1}))


@pytest.mark.parametrize("name", sorted(VECTORS))
def test_every_truncation_is_rejected(name):
    data = bytes.fromhex(VECTORS[name])
    for n in range(len(data)):
        with pytest.raises(p.ProtocolError):
            p.decode(data[:n])


@pytest.mark.parametrize("name", sorted(VECTORS))
def test_trailing_bytes_are_rejected(name):
    data = bytes.fromhex(VECTORS[name])
    with pytest.raises(p.TrailingBytes, match="1 trailing byte"):
        p.decode(data + b"\x00")


def test_frame_sizes():
    assert len(bytes.fromhex(VECTORS["frame_minimal"])) == 32
    assert len(bytes.fromhex(VECTORS["frame_head_pose"])) == 32 + 12
    assert len(bytes.fromhex(VECTORS["frame_auth"])) == 32 + 8


def test_header_errors_name_the_value():
    good = bytes.fromhex(VECTORS["frame_minimal"])
    with pytest.raises(p.BadMagic, match=r"bad magic b'\\xab'"):
        p.decode(b"\xab" + good[1:])
    with pytest.raises(p.UnsupportedVersion, match="unsupported protocol version 9") as e:
        p.decode(good[:1] + b"\x09" + good[2:])
    assert e.value.value == 9
    with pytest.raises(p.UnknownPacketType, match="unknown packet type 0x7f"):
        p.decode(good[:2] + b"\x7f" + good[3:])
    with pytest.raises(p.Truncated, match="truncated packet header: needs 3 bytes, got 2"):
        p.decode(good[:2])


def test_hello_of_any_version_is_readable_so_peers_can_negotiate():
    future = p.Hello((2, 7), bytes(16), "future client")
    data = p.encode(future)
    assert data[1] == 7
    assert p.decode(data) == future
    with pytest.raises(p.VersionMismatch, match=r"we speak \[2\], the peer speaks \[1, 7\]"):
        p.negotiate(p.SESSION_VERSIONS, (1, 7))
    assert p.negotiate((1, 2, 3), (2, 3, 4)) == 3


def _set(data: bytes, offset: int, value: bytes) -> bytes:
    return data[:offset] + value + data[offset + len(value) :]


def test_frame_out_of_range_fields():
    good = bytes.fromhex(VECTORS["frame_minimal"])
    with pytest.raises(p.FieldOutOfRange, match=r"field q\[4\] = -128"):
        p.decode(_set(good, 12 + 4, b"\x80"))
    with pytest.raises(p.FieldOutOfRange, match="marker states = 60000"):
        p.decode(_set(good, 10, (60000).to_bytes(2, "little")))
    with pytest.raises(p.FieldOutOfRange, match="field flags = 4"):
        p.decode(_set(good, 3, bytes([good[3] | 0x04])))
    pose = bytes.fromhex(VECTORS["frame_head_pose"])
    with pytest.raises(p.FieldOutOfRange, match=r"head_pose.yaw = 200.0"):
        p.decode(_set(pose, 32, (20000).to_bytes(2, "little", signed=True)))
    with pytest.raises(p.FieldOutOfRange, match=r"head_pose.scale = 0.0"):
        p.decode(_set(pose, 42, b"\0\0"))


def test_frame_encoder_refuses_unwrapped_counters():
    f = CASES["frame_minimal"]
    with pytest.raises(p.FieldOutOfRange, match="seq = 70000"):
        p.encode(f._replace(seq=70000))
    with pytest.raises(p.FieldOutOfRange, match="epoch = 16"):
        p.encode(f._replace(epoch=16))
    with pytest.raises(p.FieldOutOfRange, match="predicted"):
        p.encode(f._replace(valid=0b1, predicted=0b10))


def test_frame_params_decode_with_missing_and_predicted_markers():
    f = p.decode(bytes.fromhex(VECTORS["frame_predicted_missing"]))
    params = f.params
    assert params[6] is None and params[11] is None
    assert all(params[i] is None for i in p.REFERENCE)
    assert f.predicted_flags()[4] and f.predicted_flags()[12]
    assert sum(f.predicted_flags()) == 2
    assert params[2] == [-1.0, pytest.approx(-1 + 2 / 19, abs=1 / 254)]
    arr = f.params_array()
    assert np.isnan(arr[6]).all() and arr[13, 1] == 1.0


def test_states_cover_every_combination():
    for valid in range(1024):
        sub = valid & 0b1010110011
        assert unpack_states(pack_states(valid, sub)) == (valid, sub)


def test_calibration_metrics_follow_design():
    c = p.decode(bytes.fromhex(VECTORS["calibration"]))
    n = NEUTRAL
    assert c.metrics.face_width == abs(n[2, 0] - n[7, 0]) == 140
    assert c.metrics.face_height == (abs(n[2, 1] - n[10, 1]) + abs(n[7, 1] - n[11, 1])) / 2
    assert c.metrics.forehead_height == (abs(n[0, 1] - n[3, 1]) + abs(n[1, 1] - n[6, 1])) / 2
    assert c.metrics.mouth_width == 60 and c.metrics.brow_separation == 32
    assert c.maxima[10] == ((140 - 60) / 2, c.metrics.face_height / 3)
    assert c.maxima[12] == (30.0, c.metrics.face_height / 3)
    assert c.maxima[3] == (16.0, c.metrics.forehead_height / 3)
    assert all(c.maxima[i] is None for i in p.REFERENCE)
    assert c.reference == (0, 1, 8, 9) and c.session_id == SID and c.time_base_us is not None


def _calibration_body():
    data = bytes.fromhex(VECTORS["calibration"])
    return data[:3], msgpack.unpackb(data[3:])


def _with_body(body, head=None):
    h = head or bytes.fromhex(VECTORS["calibration"])[:3]
    return h + msgpack.packb(body, use_bin_type=True)


def test_calibration_ignores_unknown_appended_fields():
    _, body = _calibration_body()
    body["zz_future"] = {"anything": [1, 2]}
    c = p.decode(_with_body(body))
    assert c == CASES["calibration"]
    assert c.extra == {"zz_future": {"anything": [1, 2]}}


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda b: b.update(layout=2), "field layout = 2 out of range"),
        (lambda b: b.pop("neutral"), "missing required field 'neutral'"),
        (lambda b: b["metrics"].update(mouth_width=-3.0), "metrics.mouth_width = -3.0"),
        (lambda b: b["maxima"].__setitem__(0, [1.0, 1.0]), r"maxima\[0\] = \[1.0, 1.0\]"),
        (lambda b: b.update(ref=[0, 1, 2, 3]), r"field ref = \[0, 1, 2, 3\]"),
        (lambda b: b.update(v=1), "field v = 1"),
        (lambda b: b.update(sid=b"short"), "field sid"),
        (lambda b: b["neutral"].__setitem__(3, [float("nan"), 1.0]), r"neutral\[3\]\[0\] = nan"),
        (lambda b: b.update(size=[0, 480]), r"size\[0\] = 0"),
    ],
)
def test_calibration_field_errors_are_precise(mutate, message):
    _, body = _calibration_body()
    mutate(body)
    with pytest.raises(p.ProtocolError, match=message):
        p.decode(_with_body(body))


def test_body_that_is_not_a_map_or_not_msgpack():
    head = bytes.fromhex(VECTORS["calibration"])[:3]
    with pytest.raises(p.MalformedBody, match="body must be a map, got list"):
        p.decode(head + msgpack.packb([1, 2]))
    with pytest.raises(p.MalformedBody, match="not a msgpack body"):
        p.decode(head + b"\xc1")


def test_session_field_errors():
    with pytest.raises(p.FieldOutOfRange, match="field port = 0"):
        p.decode(bytes.fromhex("fc0114") + msgpack.packb({"port": 0}))
    with pytest.raises(p.FieldOutOfRange, match="field versions = \\[\\]"):
        p.decode(bytes.fromhex("fc0110") + msgpack.packb({"versions": [], "nonce": bytes(16)}))
    with pytest.raises(p.FieldOutOfRange, match="udp_port = 70000"):
        p.encode(p.Subscribe(70000))


def test_head_pose_round_trip_within_resolution():
    pose = HeadPose(yaw=23.456, pitch=-11.111, roll=7.0, x=-63.33, y=12.06, scale=0.87654)
    f = p.FramePacket.from_params(1, 2, 3, np.zeros((14, 2)), head_pose=pose)
    got = p.decode(p.encode(f)).head_pose
    for k in ("yaw", "pitch", "roll"):
        assert abs(getattr(got, k) - getattr(pose, k)) <= 0.005
    assert abs(got.x - pose.x) <= 0.05 and abs(got.scale - pose.scale) <= 5e-5
    with pytest.raises(p.FieldOutOfRange, match="head_pose.scale"):
        HeadPose(scale=0.0).pack()


def test_zero_parameters_decode_to_exact_zero():
    f = p.decode(p.encode(p.FramePacket.from_params(0, 0, 0, np.zeros((14, 2)))))
    assert all(v == [0.0, 0.0] for i, v in enumerate(f.params) if i in p.EXPRESSION)
    assert all(math.copysign(1, x) == 1 for v in f.params if v for x in v)
