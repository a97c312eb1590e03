"""The facecast -> ARKit / VRM 0 weight mapping: formulas, sides, missing markers, TOML tuning, head quaternion."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from interop import blendshapes as bs
from protocol import HeadPose
from protocol.frame import Eyes, EyeState
from tracker_server.synthetic.expressions import channels_to_params

ZERO = channels_to_params({})


def on(weights, threshold=0.5):
    return {k for k, v in weights.items() if v >= threshold}


EYES_AHEAD = Eyes(EyeState(1.0, (0.0, 0.0)), EyeState(1.0, (0.0, 0.0)))
EYE_PRESETS = {"Blink", "Blink_L", "Blink_R", "LookLeft", "LookRight", "LookUp", "LookDown"}


def test_neutral_face_sends_every_shape_at_zero():
    w = bs.output_weights(ZERO, eyes=EYES_AHEAD)
    assert set(w) == {s.name for s in bs.ARKIT_SHAPES + bs.VRM_SHAPES if s.enabled}
    assert all(v == 0.0 for v in w.values())
    # Eyes not measured: no eye shape at all (not a 0 that would hold the avatar's eyes open).
    w = bs.output_weights(ZERO)
    assert set(w) == {
        s.name
        for s in bs.ARKIT_SHAPES + bs.VRM_SHAPES
        if s.enabled and s.name not in bs.EYE_SHAPES | EYE_PRESETS
    }


@pytest.mark.parametrize(
    "channel, expected, absent",
    [
        ("jaw", {"jawOpen", "A"}, {"mouthSmileLeft", "mouthFrownLeft", "mouthPucker", "Joy"}),
        (
            "smile",
            {"mouthSmileLeft", "mouthSmileRight", "cheekSquintLeft", "Joy"},
            {"mouthFrownLeft", "jawOpen", "Angry"},
        ),
        (
            "frown",
            {"mouthFrownLeft", "mouthFrownRight", "browDownLeft", "browDownRight", "Angry"},
            {"mouthSmileLeft", "Joy", "browInnerUp"},
        ),
        ("pucker", {"mouthPucker", "U"}, {"jawOpen", "mouthSmileLeft", "A"}),
        # brow_l moves the image-left brow: the performer's RIGHT brow on an unmirrored camera.
        ("brow_l", {"browOuterUpRight", "browInnerUp"}, {"browOuterUpLeft", "browDownRight"}),
        ("brow_r", {"browOuterUpLeft", "browInnerUp"}, {"browOuterUpRight"}),
        # shift > 0 pulls the mouth to image right = the performer's left.
        ("shift", {"mouthLeft"}, {"mouthRight", "mouthStretchLeft", "mouthSmileLeft"}),
    ],
)
def test_each_scripted_expression_drives_its_shapes(channel, expected, absent):
    w = bs.output_weights(channels_to_params({channel: 1.0}))
    assert expected <= on(w)
    assert not (absent & on(w, 0.2))


def test_mirror_swaps_sides():
    p = channels_to_params({"brow_l": 1.0, "shift": 1.0})
    m = bs.Mapping(mirror=True)
    w = bs.output_weights(p, m)
    assert w["browOuterUpLeft"] == 1.0 and w["browOuterUpRight"] == 0.0
    assert w["mouthRight"] == 1.0 and w["mouthLeft"] == 0.0


def test_formulas_match_the_documented_table():
    p = ZERO.copy()
    p[13] = (0.0, 0.4)  # bottom lip down
    p[11] = (0.0, -0.2)  # image-right (performer's left) corner up
    p[4] = (0.0, -0.3)
    p[5] = (0.0, -0.1)  # inner brows up
    w = bs.weights(p)
    assert w["jawOpen"] == pytest.approx((0.4 - 0.03) / (0.8 - 0.03))
    lift_l = 0.2 + bs.JAW_CORNER_DROP * 0.4
    assert w["mouthSmileLeft"] == pytest.approx((lift_l - 0.02) / (0.4 - 0.02))
    # the right corner did not move: the jaw drop alone is not a frown
    assert w["mouthSmileRight"] == pytest.approx((0.1 - 0.02) / 0.38)
    assert w["mouthFrownRight"] == 0.0
    assert w["browInnerUp"] == pytest.approx((0.2 - 0.02) / (0.6 - 0.02))
    smile = (w["mouthSmileLeft"] + w["mouthSmileRight"]) / 2
    assert w["Joy"] == pytest.approx(smile * (0.5 + 0.5 * w["jawOpen"]))
    assert w["A"] == pytest.approx(w["jawOpen"] * (1 - w["mouthPucker"]))


def test_weights_stay_in_unit_interval_for_any_parameters():
    rng = np.random.default_rng(7)
    for _ in range(200):
        p = rng.uniform(-1, 1, (14, 2))
        w = bs.output_weights(p)
        assert w and all(0.0 <= v <= 1.0 for v in w.values())


def test_missing_markers_leave_their_shapes_out():
    p = channels_to_params({"jaw": 0.5})
    p[13] = np.nan
    w = bs.output_weights(p)
    assert "jawOpen" not in w and "A" not in w and "mouthSmileLeft" not in w  # all need m13
    assert "browInnerUp" in w and "browOuterUpLeft" in w


def test_shape_arguments_of_wrong_shape_are_rejected():
    with pytest.raises(ValueError, match=r"\(14, 2\)"):
        bs.output_weights(np.zeros((10, 2)))


# ---------------------------------------------------------------- TOML


def write(tmp_path, text, name="map.toml"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_toml_overrides_tune_rename_and_disable(tmp_path):
    m = bs.load_mapping(
        write(
            tmp_path,
            """
[options]
vrm = false

[shapes.jawOpen]
full = 0.4
deadzone = 0.0

[shapes.mouthSmileLeft]
name = "MouthSmile_L"

[shapes.browInnerUp]
enabled = false
""",
        )
    )
    p = ZERO.copy()
    p[13] = (0.0, 0.2)
    w = bs.output_weights(p, m)
    assert w["jawOpen"] == pytest.approx(0.5)
    assert "MouthSmile_L" in w and "mouthSmileLeft" not in w
    assert "browInnerUp" not in w
    assert not {"A", "Joy", "Sorrow"} & set(w)


def test_pascal_case_names_for_avatars_named_so():
    w = bs.output_weights(
        ZERO, bs.Mapping(pascal_case=True, tuning={"jawOpen": bs.Tuning(0.8, 0.03, True, "MyJaw")})
    )
    assert "MouthSmileLeft" in w and "BrowInnerUp" in w and "MyJaw" in w
    assert "mouthSmileLeft" not in w and "Joy" in w and "A" in w


def test_toml_head_and_options(tmp_path):
    m = bs.load_mapping(
        write(
            tmp_path,
            """
[options]
mirror = true
arkit = false
pascal_case = true
[head]
yaw = -1.0
position = [0.0, 0.1, 0.0]
""",
        )
    )
    assert m.mirror and not m.arkit and m.pascal_case and m.head_gain == (-1.0, 1.0, 1.0)
    assert m.head_position == (0.0, 0.1, 0.0)
    assert set(bs.output_weights(ZERO, m)) == {"A", "I", "U", "E", "O", "Joy", "Fun", "Angry", "Sorrow"}


@pytest.mark.parametrize(
    "text, match",
    [
        ("[shapes.jawOpen\nfull = 1", r"map\.toml: invalid TOML"),
        ("[shapes.jawopen]\nfull = 0.5", r"unknown shape \[shapes\.jawopen\] \(did you mean jawOpen\?"),
        (
            "[shapes.cheekPuff]\nfull = 0.5",
            r"unknown shape \[shapes\.cheekPuff\]; known shapes: jawOpen",
        ),
        ("[shapes.jawOpen]\ngain = 2", r"unknown key shapes\.jawOpen\.gain; expected one of full"),
        ('[shapes.jawOpen]\nfull = "big"', r"shapes\.jawOpen\.full must be a number"),
        ("[shapes.jawOpen]\nfull = 0.1\ndeadzone = 0.2", r"needs 0 <= deadzone < full"),
        ('[shapes.Joy]\nname = "my joy"', r"shapes\.Joy\.name must be a non-empty name without spaces"),
        ("[options]\nmirrored = true", r"unknown key options\.mirrored"),
        ("[options]\nmirror = 1", r"options\.mirror must be a bool"),
        ("[head]\nposition = [0, 1]", r"head\.position must be \[x, y, z\]"),
        ("[head]\nposition = [0, 1e40, 0]", r"head\.position is in metres"),
        ("[blendshapes]\nx = 1", r"unknown table or key \[blendshapes\]"),
    ],
)
def test_broken_mapping_files_give_one_clear_error(tmp_path, text, match):
    p = write(tmp_path, text)
    with pytest.raises(bs.ConfigError, match=match) as e:
        bs.load_mapping(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_missing_and_binary_mapping_files(tmp_path):
    with pytest.raises(bs.ConfigError, match=r"cannot read mapping file .*nope\.toml"):
        bs.load_mapping(tmp_path / "nope.toml")
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe[x]")
    with pytest.raises(bs.ConfigError, match="not UTF-8"):
        bs.load_mapping(p)


# ---------------------------------------------------------------- head


def rotate(q, v):
    x, y, z, w = q
    qv = np.array([x, y, z])
    v = np.asarray(v, float)
    return v + 2 * np.cross(qv, np.cross(qv, v) + w * v)


def test_quaternion_matches_unity_euler_order():
    # Unity applies z, then x, then y: check against the composition of single-axis rotations.
    q = bs.euler_to_quaternion(20, 30, 40)
    v = np.array([0.3, -0.5, 0.8])
    qz, qx, qy = (
        bs.euler_to_quaternion(0, 0, 40),
        bs.euler_to_quaternion(20, 0, 0),
        bs.euler_to_quaternion(0, 30, 0),
    )
    assert np.allclose(rotate(q, v), rotate(qy, rotate(qx, rotate(qz, v))))
    assert math.isclose(sum(c * c for c in q), 1.0)


def test_head_turn_directions():
    fwd = (0.0, 0.0, 1.0)
    # yaw > 0: face turns to image right = performer's left -> the avatar's forward goes to -x (its left)
    assert rotate(bs.head_rotation(HeadPose(yaw=90)), fwd) == pytest.approx([-1, 0, 0], abs=1e-9)
    # pitch > 0: chin down -> forward tips to -y
    assert rotate(bs.head_rotation(HeadPose(pitch=90)), fwd) == pytest.approx([0, -1, 0], abs=1e-9)
    # roll > 0 (clockwise in the image) tilts to the performer's left shoulder: the avatar's
    # up vector leans to its left (-x)
    up = rotate(bs.head_rotation(HeadPose(roll=30)), (0, 1, 0))
    assert up[0] < -0.4
    mirrored = bs.head_rotation(HeadPose(yaw=90), bs.Mapping(mirror=True))
    assert rotate(mirrored, fwd) == pytest.approx([1, 0, 0], abs=1e-9)
    inverted = bs.head_rotation(HeadPose(yaw=90), bs.Mapping(head_gain=(-1.0, 1.0, 1.0)))
    assert rotate(inverted, fwd) == pytest.approx([1, 0, 0], abs=1e-9)


def test_documented_table_matches_the_code():
    from pathlib import Path

    doc = (Path(__file__).resolve().parent.parent / "docs" / "interop.md").read_text()
    for s in bs.ARKIT_SHAPES + bs.VRM_SHAPES:
        row = [line for line in doc.splitlines() if line.startswith(f"| `{s.name}` |")]
        assert len(row) == 1, s.name
        cells = [c.strip() for c in row[0].split("|")[1:-1]]
        assert (float(cells[2]), float(cells[3])) == (s.full, s.deadzone), s.name
        assert cells[4].split(",")[0] == ("yes" if s.enabled else "no"), s.name


def test_documented_example_mapping_file_loads(tmp_path):
    from pathlib import Path

    doc = (Path(__file__).resolve().parent.parent / "docs" / "interop.md").read_text()
    block = doc.split("```toml\n", 1)[1].split("```", 1)[0]
    m = bs.load_mapping(write(tmp_path, block))
    assert m.tuning["jawOpen"].full == 0.6 and m.tuning["Joy"].name == "happy"
    assert not m.tuning["mouthLowerDownLeft"].enabled
    assert "happy" in bs.output_weights(ZERO, m)


def _matrix(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@pytest.mark.parametrize(
    "yaw, pitch, roll", [(25, 0, 0), (0, -12, 0), (0, 0, 12), (25, -12, 12), (-30, 15, -8)]
)
def test_head_bone_turns_as_the_tracker_head_pose_convention(yaw, pitch, roll):
    # the tracker's rotation (head axes x image right, y down, z away from the camera) and the
    # bone's (Unity, avatar facing the camera: all three axes flipped) are the same matrix,
    # for combined turns too, where Unity's own Euler order would tilt the head differently
    from tracker_server.vision.head_pose import rotation

    R_bone = _matrix(bs.head_rotation(HeadPose(yaw=yaw, pitch=pitch, roll=roll)))
    assert R_bone == pytest.approx(rotation(yaw, pitch, roll), abs=1e-9)


@pytest.mark.parametrize(
    "angles", [(0.0, 0.0, 0.0), (10.0, -25.0, 5.0), (-30.0, 40.0, -20.0), (5.0, 170.0, 60.0)]
)
def test_unity_euler_angles_turn_back_into_the_same_rotation(angles):
    # iFacialMocap receivers apply Quaternion.Euler to =head#: the angles sent must give the
    # VMC bone's exact rotation, whatever order that rotation was composed in.
    q = bs.euler_to_quaternion(*angles)
    assert np.allclose(bs.quaternion_to_euler(q), angles, atol=1e-9)
    pose = HeadPose(yaw=18.0, pitch=-7.0, roll=9.0)
    q = bs.head_rotation(pose)
    back = bs.euler_to_quaternion(*bs.quaternion_to_euler(q))
    assert np.allclose(back, q, atol=1e-12) or np.allclose(back, -np.array(q), atol=1e-12)


# ---------------------------------------------------------------- eyes


def test_eye_shapes_sides_mirror_and_the_vrm_presets():
    # The tracker's "right" eye is on the image left: the performer's right, unmirrored.
    # Its gaze yaw > 0 looks to image right: the performer's left, towards the right eye's nose.
    eyes = Eyes(EyeState(0.1, (20.0, -10.0)), None)
    w = bs.output_weights(ZERO, eyes=eyes)
    assert w["eyeBlinkRight"] == 1.0 and "eyeBlinkLeft" not in w
    assert w["eyeLookInRight"] > 0.4 and w["eyeLookOutRight"] == 0.0
    assert w["eyeLookUpRight"] > 0.2 and w["eyeLookDownRight"] == 0.0
    # One eye measured: the VRM presets take it alone (the avatar looks to its, and the
    # performer's, left and up).
    assert w["Blink_R"] == 1.0 and "Blink_L" not in w
    assert w["LookLeft"] == w["eyeLookInRight"] and w["LookRight"] == 0.0 and w["LookUp"] > 0.2
    # A mirrored camera: the image-left eye is the performer's left and image right their right.
    m = bs.output_weights(ZERO, bs.Mapping(mirror=True), eyes=eyes)
    assert m["eyeBlinkLeft"] == 1.0 and "eyeBlinkRight" not in m
    assert m["eyeLookInLeft"] == w["eyeLookInRight"] and m["LookRight"] == w["LookLeft"]
    # An iris not seen (a shut eye): its blink is sent, its gaze is not.
    shut = bs.output_weights(ZERO, eyes=Eyes(EyeState(0.0, None), EyeState(1.0, (0.0, 0.0))))
    assert shut["eyeBlinkRight"] == 1.0 and "eyeLookInRight" not in shut and shut["eyeLookInLeft"] == 0.0
    assert shut["Blink_L"] == 0.0 and shut["LookLeft"] == 0.0


def test_eyes_and_livelink_tables_and_their_errors(tmp_path):
    m = bs.load_mapping(
        write(
            tmp_path,
            "[eyes]\nbones = false\nyaw = -1.0\n\n[livelink]\nroll = -1\n\n[options]\nsend_predicted = true\n",
        )
    )
    assert not m.eye_bones and m.eye_gain == (-1.0, 1.0) and m.livelink_gain == (1.0, 1.0, -1.0)
    assert m.send_predicted
    for text, match in [
        ("[eyes]\nroll = 1", r"unknown key eyes\.roll"),
        ("[eyes]\nbones = 1", r"eyes\.bones must be a bool"),
        ('[livelink]\nyaw = "x"', r"livelink\.yaw must be a number"),
        ("[livelink]\nsubject = 'a'", r"unknown key livelink\.subject"),
    ]:
        with pytest.raises(bs.ConfigError, match=match):
            bs.load_mapping(write(tmp_path, text))


# ---------------------------------------------------------------- the mapping file's numbers


def test_a_head_gain_of_1e308_is_refused_in_one_line(tmp_path):
    # accepted before, and the VMC output then raised "math domain error" on the first
    # frame with a head pose (sin of an infinite angle) and took the client down
    p = write(tmp_path, "[head]\nyaw = 1e308")
    with pytest.raises(bs.ConfigError, match=r"head\.yaw must be a gain .* in \[-10, 10\]") as e:
        bs.load_mapping(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_a_pose_beyond_any_angle_turns_the_vmc_head_bone_nowhere_instead_of_raising():
    from interop.vmc import frame_datagram

    huge = bs.Mapping(head_gain=(1e308, 1.0, 1.0))  # built in code, past the file's checks
    assert bs.head_rotation(HeadPose(yaw=10.0), huge) == (0.0, 0.0, 0.0, 1.0)
    assert frame_datagram(ZERO, HeadPose(yaw=10.0), 0.0, huge)  # raised ValueError before


_NUMBER_KEYS = [
    "head.yaw",
    "head.pitch",
    "head.roll",
    "shapes.jawOpen.full",
    "shapes.jawOpen.deadzone",
    "vts.parameters.FaceAngleX.gain",
    "vts.parameters.FaceAngleX.offset",
    "vts.parameters.MouthOpen.max",
    "eyes.yaw",
    "eyes.pitch",
    "livelink.yaw",
    "livelink.roll",
]
_numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.sampled_from([1e308, -1e308, 5e-324, 10.0, -10.0, 10.000001, 0.0, -0.0]),
)


def _toml_number(v) -> str:
    if isinstance(v, float):
        if v != v:
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    return str(v)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(_NUMBER_KEYS), _numbers, min_size=1, max_size=4))
def test_any_numbers_in_a_mapping_file_are_refused_in_one_line_or_give_finite_outputs(
    tmp_path_factory, values
):
    from interop.ifacialmocap import IfmEncoder
    from interop.vmc import frame_datagram
    from interop.vtube_studio import parameter_values

    tables: dict[str, list[str]] = {}
    for key, v in values.items():
        table, name = key.rsplit(".", 1)
        tables.setdefault(table, []).append(f"{name} = {_toml_number(v)}")
    text = "\n".join(f"[{t}]\n" + "\n".join(lines) for t, lines in tables.items())
    p = tmp_path_factory.mktemp("map") / "map.toml"
    p.write_text(text)
    try:
        m = bs.load_mapping(p)
    except bs.ConfigError as e:
        assert "\n" not in str(e) and str(p) in str(e)
        return
    gains = m.head_gain + m.eye_gain + m.livelink_gain
    assert all(math.isfinite(g) and abs(g) <= bs.HEAD_GAIN_LIMIT for g in gains)
    pose = HeadPose(yaw=40.0, pitch=-30.0, roll=25.0, x=12.0, y=-7.0, scale=1.2)
    params = channels_to_params({"jaw": 1.0, "smile": 0.7})
    q = bs.head_rotation(pose, m)
    assert all(math.isfinite(c) for c in q)
    assert frame_datagram(params, pose, 0.0, m)
    IfmEncoder(m).encode(params, pose)
    for pv in parameter_values(params, pose, m):
        assert math.isfinite(pv["value"]) and abs(pv["value"]) <= 1e6
    from interop.livelink import LiveLinkEncoder
    from interop.measured import OutputFrame

    curves = LiveLinkEncoder(m).curves(OutputFrame(params, pose, 0.0, (640, 480)))
    assert all(math.isfinite(v) for v in curves.values())
