"""Every output sends only what was measured: a frame with the eyes not measured, a predicted mouth
corner and an unsure head pose, read back in each output's own format (docs/interop.md, "What
each output sends when something was not measured").

The frame before it is fully measured: eyes, every marker, a sure pose. Each test reads the
datagram (or injection) as the receiving app would and checks what the docs say: the values
that were measured, the ones left out (or held and faded, for Live Link), the head held still.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from pythonosc.osc_bundle import OscBundle
from test_interop_livelink import read_livelink

from interop import blendshapes as bs
from interop import ifacialmocap as ifm
from interop import livelink as ll
from interop import vmc
from interop import vtube_studio as vts
from interop.measured import EASE_S, HOLD_S, HeadHold, HoldFade, OutputFrame, measured_params
from protocol import HeadPose
from protocol.frame import Eyes, EyeState
from tracker_server.synthetic.expressions import channels_to_params

# A smile with the jaw a little open: the corner shapes, jawOpen and the brows all have values.
FACE = channels_to_params({"smile": 0.8, "jaw": 0.3, "brow_l": 0.5, "brow_r": 0.5})
EYES = Eyes(EyeState(0.2, (10.0, 6.0)), EyeState(0.9, (10.0, 6.0)))  # right eye half shut
SURE = HeadPose(yaw=12.0, pitch=-4.0, roll=3.0)
UNSURE = HeadPose(yaw=-30.0, pitch=20.0, roll=-15.0)  # a doubtful fit, far from the last one
CORNER = 10  # m10: the performer's right mouth corner (image left, unmirrored)
PREDICTED = tuple(i == CORNER for i in range(14))

# Shapes that read the right mouth corner (m10), and shapes that do not.
CORNER_SHAPES = {
    "mouthSmileRight",
    "mouthFrownRight",
    "mouthStretchRight",
    "cheekSquintRight",
    "mouthPucker",
    "mouthFunnel",
    "mouthLeft",
    "mouthRight",
}
MEASURED_SHAPES = {"mouthSmileLeft", "jawOpen", "browInnerUp", "browOuterUpLeft", "mouthUpperUpLeft"}


def measured_frame(t=0.0):
    return OutputFrame(FACE, SURE, t, (640, 480), eyes=EYES, wall_us=1_700_000_000_000_000)


def doubtful_frame(t=0.1):
    """The eyes not measured, m10 predicted, the pose unsure."""
    return OutputFrame(
        FACE,
        UNSURE,
        t,
        (640, 480),
        eyes=None,
        pose_unsure=True,
        predicted=PREDICTED,
        wall_us=1_700_000_000_100_000,
    )


def test_the_shapes_of_a_predicted_marker_are_exactly_those_reading_it():
    w = bs.weights(measured_params(FACE, PREDICTED))
    unknown = {n for n, v in w.items() if v != v and n in bs.SHAPES and not n.startswith("eye")}
    unknown -= {"Blink", "Blink_L", "Blink_R", "LookLeft", "LookRight", "LookUp", "LookDown"}
    arkit_unknown = unknown & {s.name for s in bs.ARKIT_SHAPES}
    assert arkit_unknown == CORNER_SHAPES
    assert all(w[n] == w[n] for n in MEASURED_SHAPES)
    # ...unless the user asked for estimates too
    assert np.isfinite(measured_params(FACE, PREDICTED, send_predicted=True)[CORNER]).all()


# ------------------------------------------------------------------ VMC


def osc(data):
    b = OscBundle(data)
    msgs = [b.content(i) for i in range(b.num_contents)]
    blend = {m.params[0]: m.params[1] for m in msgs if m.address == "/VMC/Ext/Blend/Val"}
    bones = {m.params[0]: m.params[4:] for m in msgs if m.address == "/VMC/Ext/Bone/Pos"}
    return blend, bones


def test_vmc_leaves_out_what_was_not_measured():
    enc = vmc.VmcFrames()
    blend, bones = osc(enc.encode(measured_frame()))
    assert {"eyeBlinkRight", "eyeLookInRight", "Blink_R", "LookLeft"} <= set(blend)
    assert blend["eyeBlinkRight"] > 0.9 and blend["Blink_R"] == blend["eyeBlinkRight"]
    assert set(bones) == {"Head", "LeftEye", "RightEye"}
    assert CORNER_SHAPES <= set(blend)

    blend, bones = osc(enc.encode(doubtful_frame()))
    # eyes unknown: no eye shape, no eye bone, no VRM blink or look preset (the app's auto-blink runs)
    assert not [n for n in blend if n.startswith("eye") or n.startswith("Blink") or n.startswith("Look")]
    # the predicted corner's shapes left out (the receiver keeps its last values), the rest sent
    assert not CORNER_SHAPES & set(blend) and MEASURED_SHAPES <= set(blend)
    assert not {"Joy", "Fun", "A", "I", "U", "E", "O", "Sorrow", "Angry"} & set(blend)
    # the unsure pose: no Head bone (the receiver holds the last sure one)
    assert bones == {}
    # sure again: the head eases from where it was held onto the measured pose
    back = HeadPose(yaw=-8.0)
    _, bones = osc(enc.encode(OutputFrame(FACE, back, 0.2)))
    assert bones["Head"] == pytest.approx(bs.head_rotation(SURE), abs=1e-6)
    _, bones = osc(enc.encode(OutputFrame(FACE, back, 0.2 + EASE_S)))
    assert bones["Head"] == pytest.approx(bs.head_rotation(back), abs=1e-6)


def test_vmc_eye_bones_turn_as_the_head_bone_does():
    fwd = np.array([0.0, 0.0, 1.0])
    from test_interop_blendshapes import rotate

    # gaze towards the image right = the performer's left: the avatar's eye turns to its left
    # (Unity -x), as the Head bone does for a head turned that way
    eyes = Eyes(EyeState(1.0, (30.0, 0.0)), None)
    _, bones = osc(vmc.frame_datagram(FACE, None, 0.0, eyes=eyes))
    assert set(bones) == {"RightEye"}
    q = bones["RightEye"]
    assert rotate(q, fwd)[0] < -0.4 and rotate(bs.head_rotation(HeadPose(yaw=30)), fwd)[0] < -0.4
    _, down = osc(vmc.frame_datagram(FACE, None, 0.0, eyes=Eyes(None, EyeState(1.0, (0.0, 20.0)))))
    assert rotate(down["LeftEye"], fwd)[1] < -0.3  # looking down
    off = bs.mapping_from_dict({"eyes": {"bones": False}})
    assert osc(vmc.frame_datagram(FACE, None, 0.0, off, eyes=eyes))[1] == {}


# ------------------------------------------------------------------ iFacialMocap


def ifm_parts(data):
    """The datagram as a receiver reads it: {name: 0..100}, {"head"|"rightEye"|"leftEye": numbers}."""
    return ifm.parse_text(data.decode("ascii"))


def test_ifacialmocap_sends_no_eyeblink_while_the_eyes_are_unknown():
    enc = ifm.IfmEncoder()
    m = measured_frame()
    shapes, poses = ifm_parts(enc.encode(m.params, m.head_pose, eyes=m.eyes, t=m.t))
    assert shapes["eyeBlink_R"] > 90 and shapes["eyeBlink_L"] == 0  # measured open: 0 is measured
    assert shapes["eyeLookIn_R"] > 0 and set(poses) == {"head", "rightEye", "leftEye"}
    assert poses["rightEye"] == pytest.approx([6.0, 10.0, 0.0])  # down, towards the performer's left
    head = poses["head"]

    d = doubtful_frame()
    shapes, poses = ifm_parts(
        enc.encode(d.params, d.head_pose, eyes=d.eyes, predicted=d.predicted, pose_unsure=True, t=d.t)
    )
    # No eyeBlink, no eyeLook, no eye rotation: the receiver's own auto-blink and eyes run.
    assert not [n for n in shapes if n.startswith("eye")]
    assert set(poses) == {"head"}
    # The predicted corner's shapes are left out too; what nothing observes is still 0.
    names = {ifm.ifm_name(n) for n in CORNER_SHAPES}
    assert not names & set(shapes) and shapes["tongueOut"] == 0
    assert {ifm.ifm_name(n) for n in MEASURED_SHAPES} <= set(shapes)
    # The unsure pose repeats the last sure head, not the doubtful one.
    assert poses["head"] == head
    # Without send_unobserved the eyes stay out the same way.
    quiet = ifm.IfmEncoder(bs.mapping_from_dict({"ifacialmocap": {"send_unobserved": False}}))
    shapes, _ = ifm_parts(quiet.encode(d.params, None, eyes=None))
    assert not [n for n in shapes if n.startswith("eye")] and "tongueOut" not in shapes


# ------------------------------------------------------------------ VTube Studio


def injection(out, frame):
    msg = out._injection(frame)
    assert msg is not None
    json.dumps(msg)  # what goes on the wire
    return {v["id"]: v["value"] for v in msg["data"]["parameterValues"]}, msg["data"]["faceFound"]


def test_vtube_studio_leaves_out_the_eyes_and_holds_the_head(tmp_path):
    out = vts.VtsOutput(token_path=tmp_path / "token.json")
    out.session.state = "ready"  # as after authentication; no socket is needed to build injections
    values, face = injection(out, measured_frame())
    eyes = {"EyeOpenLeft", "EyeOpenRight", "EyeLeftX", "EyeLeftY", "EyeRightX", "EyeRightY"}
    assert eyes <= set(values) and face
    assert values["EyeOpenRight"] < 0.1 and values["EyeOpenLeft"] == 1.0
    assert values["EyeRightX"] > 0 and values["EyeRightY"] < 0  # to the performer's left, down
    angles = {k: values[k] for k in ("FaceAngleX", "FaceAngleY", "FaceAngleZ")}

    out.session.in_flight = 0
    values, face = injection(out, doubtful_frame())
    assert not eyes & set(values)  # VTS's own eye tracking keeps them
    assert "MouthSmile" not in values and "MouthX" not in values  # read the predicted corner
    assert "MouthOpen" in values and "BrowLeftY" in values and face
    assert {k: values[k] for k in angles} == angles  # held still at the last sure pose


# ------------------------------------------------------------------ Live Link


def test_live_link_holds_and_fades_what_it_must_send_in_every_frame():
    enc = ll.LiveLinkEncoder()
    seen = read_livelink(enc.encode(measured_frame()))["curves"]
    assert seen["EyeBlinkRight"] > 0.9 and seen["MouthSmileRight"] > 0.3
    doubtful = read_livelink(enc.encode(doubtful_frame()))["curves"]
    # 0.1 s later, within the hold: the last measured values, the head held still
    for name in ("EyeBlinkRight", "EyeLookInRight", "RightEyeYaw", "MouthSmileRight", "HeadYaw"):
        assert doubtful[name] == pytest.approx(seen[name]), name
    assert doubtful["JawOpen"] == pytest.approx(seen["JawOpen"])  # measured all along
    late = read_livelink(enc.encode(doubtful_frame(t=HOLD_S + 1.0)))["curves"]
    # after the fade: the eyes open and ahead, the corner at rest; the head still held
    assert late["EyeBlinkRight"] == 0.0 and late["RightEyeYaw"] == 0.0 and late["MouthSmileRight"] == 0.0
    assert late["HeadYaw"] == pytest.approx(seen["HeadYaw"]) and late["HeadPitch"] == pytest.approx(
        seen["HeadPitch"]
    )


# ------------------------------------------------------------------ the pure parts


def test_head_hold_holds_the_last_sure_pose_and_eases_back():
    h = HeadHold(ease=0.2)
    assert h.update(None, False, 0.0) == (None, True)  # nothing sure yet
    a, b = HeadPose(yaw=10.0), HeadPose(yaw=-10.0)
    assert h.update(a, False, 0.0) == (a, False)
    assert h.update(b, True, 0.1) == (a, True)
    assert h.update(None, False, 0.2) == (a, True)
    p, held = h.update(b, False, 0.3)
    assert not held and p.yaw == pytest.approx(10.0)
    p, _ = h.update(b, False, 0.4)
    assert p.yaw == pytest.approx(0.0)
    assert h.update(b, False, 0.5) == (b, False)


def test_hold_fade_holds_fades_and_rests():
    f = HoldFade({"x": 0.0, "y": 0.5}, hold=0.25, fade=0.5)
    assert f.update({"x": float("nan")}, 0.0) == {"x": 0.0, "y": 0.5}  # never measured: rest
    assert f.update({"x": 1.0, "y": 0.1}, 0.0) == {"x": 1.0, "y": 0.1}
    assert f.update({}, 0.25) == {"x": 1.0, "y": 0.1}
    assert f.update({}, 0.5) == pytest.approx({"x": 0.5, "y": 0.3})
    assert f.update({}, 0.75) == {"x": 0.0, "y": 0.5}
    assert f.update({"x": 0.7}, 0.8)["x"] == 0.7  # measured again: at once
