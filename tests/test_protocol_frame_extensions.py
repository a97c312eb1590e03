"""The frame packet's negotiated parts: the eyes block and the pose-unsure flag.

Covers the block's codes (round trips within resolution, every impossible code
refused with the field named), the flag's rules, SUBSCRIBE's ``ext`` list, and
the sender's per-connection variants: a receiver that did not ask for a part gets
the frame it always got, signed and verifying under its own key.
"""

import struct

import hypothesis.strategies as st
import msgpack
import numpy as np
import pytest
from hypothesis import given

import protocol as p
from protocol.auth import FrameSigner, derive_connection_key, verify_frame
from protocol.frame import (
    ALL_EXTENSIONS,
    EXTENSIONS,
    Eyes,
    EyeState,
    FrameFlag,
    HeadPose,
    extension_bits,
)
from protocol.sender import FrameSender
from protocol.vectors import SID, cases

PARAMS = np.zeros((14, 2))
POSE = HeadPose(10.0, -5.0, 1.0, 2.0, -3.0, 1.01)


def _frame(**kw):
    return p.FramePacket.from_params(5, 1000, 1, PARAMS, **kw)


def test_sizes_with_every_part():
    c = cases()
    assert len(p.encode(c["frame_eyes"])) == 32 + 6
    assert len(p.encode(c["frame_pose_unsure_eyes_auth"])) == 32 + 12 + 6 + 8 == 58


def test_eyes_round_trip_within_resolution():
    eyes = Eyes(EyeState(0.3333, (17.26, -40.1)), EyeState(0.0, (0.0, 0.0)))
    got = p.decode(p.encode(_frame(eyes=eyes))).eyes
    assert got is not None and got.right is not None and got.left is not None
    assert abs(got.right.openness - 0.3333) <= 1 / 400
    assert got.right.gaze == pytest.approx((17.26, -40.1), abs=0.25)
    assert got.left == EyeState(0.0, (0.0, 0.0))


@given(
    st.one_of(st.none(), st.floats(0, 1)),
    st.one_of(st.none(), st.tuples(st.floats(-63.5, 63.5), st.floats(-63.5, 63.5))),
    st.booleans(),
)
def test_any_eye_round_trips(openness, gaze, with_pose):
    eye = None if openness is None else EyeState(openness, gaze)
    f = _frame(eyes=Eyes(eye, EyeState(1.0)), head_pose=POSE if with_pose else None)
    got = p.decode(p.encode(f))
    assert got.eyes is not None and got.eyes.left == EyeState(1.0, None)
    if eye is None:
        assert got.eyes.right is None
    else:
        r = got.eyes.right
        assert r is not None and abs(r.openness - eye.openness) <= 1 / 400
        if gaze is None:
            assert r.gaze is None
        else:
            assert r.gaze is not None and np.allclose(r.gaze, gaze, atol=0.25)
    # the eyes block re-encodes to the same bytes (decode and encode are inverses on the wire)
    assert p.encode(got) == p.encode(f)


@pytest.mark.parametrize(
    "block, message",
    [
        (bytes([201, 0, 0]), "eyes.right.openness = 201"),
        (bytes([254, 0, 0]), "eyes.right.openness = 254"),
        (bytes([255, 0, 0]), r"eyes.right.gaze = \(0, 0\)"),
        (bytes([100, 0x80, 4]), r"eyes.right.gaze = \(-128, 4\)"),
        (bytes([100, 4, 0x80]), r"eyes.right.gaze = \(4, -128\)"),
    ],
)
def test_impossible_eye_codes_are_refused_with_the_field_named(block, message):
    good = p.encode(_frame(eyes=Eyes(EyeState(0.5), EyeState(0.5))))
    with pytest.raises(p.FieldOutOfRange, match=message):
        p.decode(good[:32] + block + good[35:])
    left = good[:35] + block + good[38:]
    with pytest.raises(p.FieldOutOfRange, match=message.replace("right", "left")):
        p.decode(left)


@pytest.mark.parametrize(
    "eye, message",
    [
        (EyeState(1.2), "eyes.right.openness = 1.2"),
        (EyeState(float("nan")), "eyes.right.openness = nan"),
        (EyeState(0.5, (64.0, 0.0)), "eyes.right.gaze.yaw = 64.0"),
        (EyeState(0.5, (0.0, float("inf"))), "eyes.right.gaze.pitch = inf"),
    ],
)
def test_encoder_refuses_what_the_block_cannot_carry(eye, message):
    with pytest.raises(p.FieldOutOfRange, match=message):
        p.encode(_frame(eyes=Eyes(eye, None)))


def test_pose_unsure_only_with_a_head_pose():
    # from_params drops the flag when there is no pose to be unsure of
    assert not _frame(pose_unsure=True).pose_unsure
    with pytest.raises(p.FieldOutOfRange, match="pose_unsure"):
        p.encode(_frame()._replace(pose_unsure=True))
    unsure = p.encode(_frame(head_pose=POSE, pose_unsure=True))
    assert unsure[3] & 0x0F == FrameFlag.HEAD_POSE | FrameFlag.POSE_UNSURE
    assert p.decode(unsure).pose_unsure
    no_pose = p.encode(_frame())
    with pytest.raises(p.FieldOutOfRange, match="only with a head pose"):
        p.decode(no_pose[:3] + bytes([no_pose[3] | 0x4]) + no_pose[4:])


def test_truncated_and_trailing_eyes_blocks():
    data = p.encode(_frame(head_pose=POSE, eyes=Eyes(EyeState(0.5), None)))
    with pytest.raises(p.Truncated, match="needs 50 bytes, got 49"):
        p.decode(data[:-1])
    with pytest.raises(p.TrailingBytes):
        p.decode(data + b"\0")


def test_without_leaves_out_only_the_named_parts():
    f = _frame(head_pose=POSE, pose_unsure=True, eyes=Eyes(None, EyeState(0.2)))
    assert f.without(0) is f
    assert f.without(FrameFlag.EYES) == f._replace(eyes=None)
    assert f.without(FrameFlag.POSE_UNSURE) == f._replace(pose_unsure=False)
    bare = f.without(ALL_EXTENSIONS)
    assert bare.head_pose == POSE and bare.eyes is None and not bare.pose_unsure
    assert len(p.encode(bare)) == 44


def test_subscribe_names_its_parts_and_old_subscribes_are_unchanged():
    assert p.encode(p.Subscribe(40404)) == p.encode(cases()["subscribe"])
    assert "ext" not in msgpack.unpackb(p.encode(p.Subscribe(40404))[3:])
    m = p.decode(p.encode(p.Subscribe(7000, ("eyes", "future_part"))))
    assert m == p.Subscribe(7000, ("eyes", "future_part"))
    assert extension_bits(m.ext) == FrameFlag.EYES  # unknown names ask for nothing
    assert extension_bits(EXTENSIONS) == ALL_EXTENSIONS


@pytest.mark.parametrize(
    "ext",
    [
        [1, 2],
        ["x" * 33],
        [""],
        ["a"] * 17,
    ],
)
def test_subscribe_with_a_bad_ext_list_is_refused(ext):
    with pytest.raises(p.FieldOutOfRange, match="field ext"):
        p.decode(bytes.fromhex("fc0214") + msgpack.packb({"port": 9, "ext": ext}))
    with pytest.raises(p.FieldOutOfRange, match="field ext = .eyes. out of range: a list"):
        p.decode(bytes.fromhex("fc0214") + msgpack.packb({"port": 9, "ext": "eyes"}))


@pytest.mark.parametrize("psk", [None, b"k" * 32])
def test_sender_gives_each_connection_the_parts_it_asked_for(psk):
    sender = FrameSender(SID, psk)
    packet = _frame(head_pose=POSE, pose_unsure=True, eyes=Eyes(EyeState(0.7, (3.0, -2.0)), EyeState(0.6)))
    out = sender.frame(packet)
    key = derive_connection_key(psk, SID, bytes(16), bytes(range(16))) if psk else None
    signer = FrameSigner(key) if key else None
    full = out.for_connection(signer)
    old = out.for_connection(signer, 0)
    eyes_only = out.for_connection(signer, FrameFlag.EYES)
    assert full is not None and old is not None and eyes_only is not None
    tag = 8 if psk else 0
    assert (len(full), len(old), len(eyes_only)) == (50 + tag, 44 + tag, 50 + tag)
    got_full, got_old, got_eyes = (p.decode(d) for d in (full, old, eyes_only))
    assert got_full.pose_unsure and got_full.eyes is not None
    assert not got_old.pose_unsure and got_old.eyes is None and got_old.head_pose == got_full.head_pose
    assert got_eyes.eyes == got_full.eyes and not got_eyes.pose_unsure
    # an older receiver's flags: only bits it knows
    assert old[3] & 0x0F & ~(FrameFlag.HEAD_POSE | FrameFlag.AUTH) == 0
    if key:
        for d in (full, old, eyes_only):
            verify_frame(key, out.index, d, p.decode(d))
    # the stream copy carries everything; each variant is encoded once
    assert p.decode(out.for_stream()).eyes == got_full.eyes
    assert out.body_for(0) is out.body_for(0)


def test_sender_without_optional_parts_sends_one_body_to_all():
    out = FrameSender(SID).frame(_frame(head_pose=POSE))
    assert out.for_connection(None, 0) is out.for_connection(None) is out.body


def test_block_struct_is_three_bytes_an_eye():
    # the layout in the module docstring and docs/protocol.md: uint8, int8, int8 per eye
    data = p.encode(_frame(eyes=Eyes(EyeState(0.5, (1.0, -1.0)), None)))
    assert struct.unpack_from("<Bbb", data, 32) == (100, 2, -2)
    assert struct.unpack_from("<Bbb", data, 35) == (255, -128, -128)
