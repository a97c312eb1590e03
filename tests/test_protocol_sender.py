"""FrameSender: numbering, signing per connection and for streams, and its receiver side."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import protocol
from protocol.auth import FrameSigner, derive_connection_key, sign_frame
from protocol.frame import SEQ_MOD, TAG_SIZE, HeadPose
from protocol.sender import FrameSender
from protocol.vectors import NONCE_C, NONCE_S, SID, cases

VECTORS = json.loads((Path(__file__).parent / "golden" / "vectors.json").read_text())
PSK = b"a shared key"
CASES = cases()


def _key(client_nonce: bytes = NONCE_C) -> bytes:
    return derive_connection_key(PSK, SID, client_nonce, NONCE_S)


def _live_receiver(key: bytes, first_index: int) -> protocol.FrameReceiver:
    r = protocol.FrameReceiver(PSK)
    r.set_session(SID, key=key, first_index=first_index)
    return r


@pytest.mark.parametrize("name", ["frame_minimal", "frame_head_pose", "frame_predicted_missing"])
def test_unkeyed_frames_are_the_golden_bytes_whatever_seq_the_packet_had(name):
    packet = CASES[name]
    sender = FrameSender(SID, first_index=packet.seq)
    out = sender.frame(packet._replace(seq=(packet.seq + 1234) % SEQ_MOD))
    assert out.index == packet.seq and not out.keyed
    assert out.for_connection(None).hex() == VECTORS[name]
    assert out.for_stream() == out.for_connection(FrameSigner(_key()))  # no key: one datagram


def test_signed_frames_are_the_reference_signature_over_the_full_index():
    packet = CASES["frame_auth"]
    index = 5 * SEQ_MOD + packet.seq
    sender = FrameSender(SID, PSK, first_index=index)
    out = sender.frame(packet._replace(tag=None))
    data = out.for_connection(FrameSigner(_key()))
    assert data == sign_frame(_key(), index, packet)
    assert data[:-TAG_SIZE].hex() == VECTORS["frame_auth"][: -2 * TAG_SIZE]  # AUTH flag, same layout


def test_a_keyed_sender_sends_nothing_to_a_connection_without_a_key():
    out = FrameSender(SID, PSK).frame(CASES["frame_minimal"])
    assert out.keyed and out.for_connection(None) is None


def test_frames_round_trip_to_the_receiver_with_index_time_and_head_pose():
    sender = FrameSender(SID, PSK, first_index=1000)
    key = _key()
    rx = _live_receiver(key, sender.next_index)  # first_index as WELCOME says it
    signer = FrameSigner(key)
    base = CASES["frame_head_pose"]
    for i in range(5):
        pose = HeadPose(yaw=i * 1.5, pitch=-i, roll=0.25, x=i, y=-2.0, scale=1.0 + i / 100)
        sent = base._replace(t_us=base.t_us + i * 33_333, head_pose=pose)
        got = rx.receive(sender.frame(sent).for_connection(signer))
        assert got.index == 1000 + i and got.lost == 0
        assert got.t_us == sent.t_us
        assert got.packet.head_pose == pose and got.packet.q == sent.q
        assert got.packet.valid == sent.valid and got.packet.epoch == sent.epoch
    assert sender.sent == 5 and sender.next_index == 1005


def test_the_sequence_number_wraps_and_the_receiver_extends_it_back():
    start = 3 * SEQ_MOD - 3
    sender = FrameSender(SID, PSK, first_index=start)
    rx = _live_receiver(_key(), start)
    signer = FrameSigner(_key())
    indices, seqs = [], []
    for _ in range(7):
        got = rx.receive(sender.frame(CASES["frame_minimal"]).for_connection(signer))
        indices.append(got.index)
        seqs.append(got.packet.seq)
    assert indices == list(range(start, start + 7))
    assert seqs == [65533, 65534, 65535, 0, 1, 2, 3]


def test_each_connection_and_the_recording_have_keys_of_their_own():
    sender = FrameSender(SID, PSK)
    key_a, key_b = _key(bytes(16)), _key(bytes(range(1, 17)))
    rx_a, rx_b = _live_receiver(key_a, 0), _live_receiver(key_b, 0)
    player = protocol.FrameReceiver(PSK)  # plays a stream file with the key file
    player.set_calibration(CASES["calibration"])  # of session SID
    out = sender.frame(CASES["frame_minimal"])
    for_a = out.for_connection(FrameSigner(key_a))
    for_b = out.for_connection(FrameSigner(key_b))
    assert rx_a.receive(for_a).index == 0
    assert rx_b.receive(for_b).index == 0
    assert player.receive(out.for_stream()).index == 0
    nxt = sender.frame(CASES["frame_minimal"])
    for rx, data in (
        (rx_b, nxt.for_connection(FrameSigner(key_a))),  # A's frame to B
        (rx_a, nxt.for_stream()),  # the recording to A
        (player, nxt.for_connection(FrameSigner(key_a))),
    ):  # A's frame into a file
        with pytest.raises(protocol.BadTag):
            rx.receive(data)


def test_a_tampered_datagram_is_rejected_whichever_bit_changed():
    sender = FrameSender(SID, PSK, first_index=77)
    signer = FrameSigner(_key())
    good = sender.frame(CASES["frame_head_pose"]).for_connection(signer)
    for pos in range(len(good)):
        for bit in (0x01, 0x80):
            bad = bytearray(good)
            bad[pos] ^= bit
            with pytest.raises(protocol.ProtocolError):
                _live_receiver(_key(), 77).receive(bytes(bad))
    assert _live_receiver(_key(), 77).receive(good).index == 77


def test_the_counter_never_moves_back():
    sender = FrameSender(SID, PSK, first_index=10)
    sender.advance_to(SEQ_MOD + 5)
    assert sender.frame(CASES["frame_minimal"]).index == SEQ_MOD + 5
    with pytest.raises(ValueError, match="only moves forward"):
        sender.advance_to(SEQ_MOD)
    with pytest.raises(ValueError):
        FrameSender(SID, first_index=-1)
    with pytest.raises(ValueError):
        FrameSender(b"short")
