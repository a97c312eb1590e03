"""Hypothesis properties and a fuzz run over the decoder."""

import json
import random
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import protocol as p
from protocol.frame import HeadPose
from protocol.quantise import STEP, dequantise, dequantise_array, quantise, quantise_array
from protocol.vectors import NEUTRAL

VECTORS = [
    bytes.fromhex(h)
    for h in json.loads((Path(__file__).parent / "golden" / "vectors.json").read_text()).values()
]

unit = st.floats(-1.0, 1.0, allow_nan=False)


@given(unit)
def test_quantisation_error_is_at_most_half_a_step(v):
    assert abs(dequantise(quantise(v)) - v) <= STEP / 2 + 1e-12
    assert -127 <= quantise(v) <= 127


@given(st.lists(unit, min_size=1, max_size=40))
def test_vector_quantisation_matches_scalar(vs):
    q = quantise_array(vs)
    assert q.tolist() == [quantise(v) for v in vs]
    assert np.all(np.abs(dequantise_array(q) - vs) <= STEP / 2 + 1e-12)


def test_zero_is_exact_and_range_is_symmetric():
    assert dequantise(quantise(0.0)) == 0.0 and dequantise(quantise(-0.0)) == 0.0
    assert quantise(1.0) == 127 and quantise(-1.0) == -127
    assert quantise(5.0) == 127 and quantise(-5.0) == -127


marker = st.one_of(st.none(), st.tuples(unit, unit, st.booleans()))
pose = st.one_of(
    st.none(),
    st.builds(
        HeadPose,
        st.floats(-179, 179),
        st.floats(-179, 179),
        st.floats(-179, 179),
        st.floats(-3000, 3000),
        st.floats(-3000, 3000),
        st.floats(0.01, 6.5),
    ),
)


@given(
    st.integers(0, 2**40),
    st.integers(0, 2**50),
    st.integers(0, 2**20),
    st.lists(marker, min_size=10, max_size=10),
    pose,
    st.booleans(),
)
@settings(max_examples=300)
def test_frame_round_trip(seq, t_us, epoch, markers, head_pose, tagged):
    params = np.full((14, 2), np.nan)
    predicted = np.zeros(14, bool)
    for i, m in zip(p.EXPRESSION, markers):
        if m is not None:
            params[i] = m[:2]
            predicted[i] = m[2]
    f = p.FramePacket.from_params(seq, t_us, epoch, params, predicted, head_pose)
    if tagged:
        f = f._replace(tag=b"12345678")
    data = p.encode(f)
    g = p.decode(data)
    assert g.seq == seq % 65536 and g.t_us == t_us % 2**32 and g.epoch == epoch % 16
    assert p.encode(g) == data
    for i, m in zip(p.EXPRESSION, markers):
        got = g.params[i]
        if m is None:
            assert got is None
        else:
            assert abs(got[0] - m[0]) <= STEP / 2 + 1e-9 and abs(got[1] - m[1]) <= STEP / 2 + 1e-9
            assert g.predicted_flags()[i] == m[2]
    assert len(data) == 32 + (12 if head_pose else 0) + (8 if tagged else 0)


@given(
    st.lists(st.tuples(st.floats(-20, 20), st.floats(-20, 20)), min_size=14, max_size=14),
    st.integers(0, 2**32 - 1),
    st.text(max_size=40),
)
@settings(max_examples=100)
def test_calibration_round_trip(jitter, epoch, name):
    neutral = NEUTRAL + np.asarray(jitter) * 0.5
    c = p.CalibrationPacket.from_neutral(b"\x01" * 8, epoch, (640, 480), neutral, tracker=name)
    assert p.decode(p.encode(c)) == c


def _mutate(rng: random.Random, data: bytes) -> bytes:
    b = bytearray(data)
    op = rng.randrange(6)
    if op == 0 and b:
        for _ in range(rng.randint(1, 4)):
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    elif op == 1 and b:
        b[rng.randrange(len(b))] = rng.randrange(256)
    elif op == 2:
        b[rng.randint(0, len(b)) : rng.randint(0, len(b))] = bytes(
            rng.randrange(256) for _ in range(rng.randint(1, 8))
        )
    elif op == 3 and b:
        del b[rng.randrange(len(b)) :][: rng.randint(1, 8)]
    elif op == 4:
        other = rng.choice(VECTORS)
        cut = rng.randint(0, len(b))
        b = b[:cut] + other[rng.randint(0, len(other)) :]
    else:
        b = bytearray(rng.randbytes(rng.randint(0, 64)))
        if rng.random() < 0.5 and len(b) >= 3:
            b[0], b[1] = 0xFC, 1
    return bytes(b)


def test_fuzz_decoder_raises_only_protocol_errors():
    rng = random.Random(20261214)
    outcomes = {"ok": 0}
    for i in range(100_000):
        data = _mutate(rng, rng.choice(VECTORS)) if i % 4 else rng.randbytes(rng.randint(0, 80))
        try:
            p.decode(data)
            outcomes["ok"] += 1
        except p.ProtocolError as e:
            outcomes[e.reason] = outcomes.get(e.reason, 0) + 1
    # The mutations reach deep: many distinct rejection reasons, and some survive as valid.
    assert sum(outcomes.values()) == 100_000
    assert len(outcomes) >= 8, outcomes
    assert outcomes["ok"] > 0
