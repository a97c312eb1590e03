"""Canonical packets of every message type; the golden vectors are their frozen encodings.

tests/golden/vectors.json holds ``encode(packet).hex()`` of each case (written by
``scripts/make_golden_vectors.py``); the suite checks that the encoder still produces
exactly those bytes, and another implementation can check its decoder against them.
"""

from __future__ import annotations

import numpy as np

import protocol as p
from protocol.frame import Eyes, EyeState, HeadPose
from protocol.layout import STANDARD_NEUTRAL

NEUTRAL = STANDARD_NEUTRAL
SID = bytes.fromhex("0123456789abcdef")
NONCE_C = bytes(range(16))
NONCE_S = bytes(range(16, 32))


def _params() -> np.ndarray:
    params = np.full((14, 2), np.nan)
    vals = np.linspace(-1.0, 1.0, 20).reshape(10, 2)
    params[list(p.EXPRESSION)] = vals
    return params


def cases() -> dict[str, object]:
    """Every case by name (``frame_minimal``, ``hello``, ...): one or more per message type."""
    params = _params()
    predicted = np.zeros(14, bool)
    predicted[[4, 12]] = True
    part = params.copy()
    part[[6, 11]] = np.nan
    frame = p.FramePacket.from_params(513, 123_456_789, 3, params)
    return {
        "frame_minimal": frame,
        "frame_predicted_missing": p.FramePacket.from_params(65535, 2**32 - 1, 15, part, predicted),
        "frame_head_pose": p.FramePacket.from_params(
            7, 1_000_000, 1, params, None, HeadPose(-12.5, 3.25, 0.5, 14.2, -7.1, 1.0625)
        ),
        "frame_auth": p.FramePacket.from_params(9, 2_000_000, 2, params)._replace(tag=bytes(range(8))),
        "frame_eyes": p.FramePacket.from_params(
            11,
            3_000_000,
            4,
            params,
            eyes=Eyes(EyeState(0.875, (-12.5, 4.0)), EyeState(0.05, None)),
        ),
        "frame_pose_unsure_eyes_auth": p.FramePacket.from_params(
            12,
            3_033_333,
            4,
            part,
            predicted,
            HeadPose(21.0, -8.5, 2.25, -3.3, 1.5, 0.95),
            eyes=Eyes(None, EyeState(1.0, (63.5, -63.5))),
            pose_unsure=True,
        )._replace(tag=bytes(range(8, 16))),
        "calibration": p.CalibrationPacket.from_neutral(
            SID,
            4,
            (640, 480),
            NEUTRAL,
            tracker="facecast-tracker",
            tracker_version="0.1.0",
            time_base_us=1_700_000_000_000_000,
        ),
        "hello": p.Hello((2,), NONCE_C, "animation-client 0.1.0"),
        "welcome": p.Welcome(
            2, SID, NONCE_S, True, "tracker-server 0.1.0", first_index=3 * 65536 + 17, udp_port=40123
        ),
        "auth": p.Auth(bytes(range(32))),
        "auth_ok": p.AuthOk(bytes(range(32, 64))),
        "subscribe": p.Subscribe(40404),
        "subscribe_ext": p.Subscribe(40405, ("eyes", "pose_unsure")),
        "unsubscribe": p.Unsubscribe(),
        "recalibrate": p.Recalibrate(),
        "status_request": p.StatusRequest(),
        "status": p.Status({"state": "tracking", "fps": 30.0, "clients": 2, "dropped": {"capture": 1}}),
        "bye": p.Bye("shutting down"),
        "error": p.Error(int(p.ErrorCode.VERSION_MISMATCH), "no version in common"),
    }


def room_cases() -> dict[str, str]:
    """Rooms' keys and proofs (protocol/rooms.py) from fixed inputs, in hex: what another
    implementation of a viewer or a performer must compute the same."""
    from .auth import derive_stream_key, sign_frame
    from .rooms import calibration_proof, derive_room_key

    psk = b"facecast room test key"
    stream_key = derive_stream_key(psk, SID)
    room_key = derive_room_key(stream_key, "show", "alice")
    cal = p.encode(cases()["calibration"])
    frame = p.FramePacket.from_params(0, 123_456_789, 3, _params())
    return {
        "psk": psk.hex(),
        "session_id": SID.hex(),
        "stream_key": stream_key.hex(),
        "room_key_show_alice": room_key.hex(),
        "room_key_show_bob": derive_room_key(stream_key, "show", "bob").hex(),
        "calibration": cal.hex(),
        "reply_nonce": NONCE_C.hex(),
        "reply_proof_index_70000": calibration_proof(room_key, NONCE_C, 70_000, cal).hex(),
        "push_proof_index_70000": calibration_proof(room_key, b"", 70_000, cal).hex(),
        "frame_index_70000_room_signed": sign_frame(room_key, 70_000, frame).hex(),
    }
