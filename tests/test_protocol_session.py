"""Session framing, authentication, replay protection, the frame receiver and stream files."""

import io
import os
import threading

import numpy as np
import pytest

import protocol as p
from protocol.auth import ReplayWindow, SequenceExtender, frame_tag
from protocol.vectors import NEUTRAL, SID, cases


def _frame(seq, t_us=0, epoch=0):
    params = np.zeros((14, 2))
    params[13] = (0.0, 0.5)
    return p.FramePacket.from_params(seq, t_us, epoch, params)


# --- TCP framing -----------------------------------------------------------------


def test_reader_reassembles_messages_split_anywhere():
    msgs = [p.encode(m) for m in cases().values()]
    stream = b"".join(p.frame_message(m) for m in msgs)
    for chunk in (1, 3, 7, 64, len(stream)):
        r = p.MessageReader()
        got = []
        for i in range(0, len(stream), chunk):
            got += r.feed(stream[i : i + chunk])
        assert got == msgs and r.buffered == 0


def test_reader_rejects_oversized_length_before_buffering():
    r = p.MessageReader(max_size=1000)
    with pytest.raises(p.MessageTooLarge, match="message of 4294967295 bytes exceeds the limit of 1000"):
        r.feed(b"\xff\xff\xff\xff" + b"x" * 10)
    assert r.buffered == 0
    with pytest.raises(p.FieldOutOfRange, match="message length = 0"):
        p.MessageReader().feed(b"\0\0\0\0")
    with pytest.raises(p.MessageTooLarge):
        p.frame_message(b"x" * (p.MAX_MESSAGE_SIZE + 1))


# --- handshake proofs and frame tags ---------------------------------------------


def test_handshake_proofs_differ_by_role_and_key():
    cn, sn = os.urandom(16), os.urandom(16)
    c = p.handshake_proof(b"key", "client", cn, sn, SID)
    assert p.verify_proof(c, p.handshake_proof(b"key", "client", cn, sn, SID))
    assert not p.verify_proof(c, p.handshake_proof(b"key", "server", cn, sn, SID))
    assert not p.verify_proof(c, p.handshake_proof(b"other", "client", cn, sn, SID))


def test_signed_frame_verifies_and_tampering_does_not():
    key = p.derive_frame_key(b"secret", SID)
    data = p.sign_frame(key, 70000, _frame(0))
    pkt = p.decode(data)
    assert pkt.seq == 70000 % 65536 and len(data) == 40
    p.verify_frame(key, 70000, data, pkt)
    with pytest.raises(p.BadTag, match="frame 70001"):
        p.verify_frame(key, 70001, data, pkt)  # bound to the extended index
    bad = bytearray(data)
    bad[20] ^= 1
    with pytest.raises(p.BadTag):
        p.verify_frame(key, 70000, bytes(bad), p.decode(bytes(bad)))
    other = p.derive_frame_key(b"secret", b"\x00" * 8)
    with pytest.raises(p.BadTag):
        p.verify_frame(other, 70000, data, pkt)  # bound to the session
    with pytest.raises(p.MissingTag):
        p.verify_frame(key, 1, p.encode(_frame(1)), _frame(1))
    assert frame_tag(key, 1, b"x") != frame_tag(key, 2, b"x")


def test_sequence_extender_follows_wraps_both_ways():
    ext = SequenceExtender()
    idx = []
    for full in list(range(65530, 65536)) + list(range(65536, 65540)):
        i = ext.estimate(full % 65536)
        ext.commit(i)
        idx.append(i)
    assert idx == list(range(65530, 65540))
    assert ext.estimate(65534) == 65534  # a late frame from before the wrap
    assert ext.estimate(5) == 65541


def test_replay_window():
    w = ReplayWindow(size=8)
    for i in (1, 2, 5, 4):
        w.accept(i)
    for i in (1, 2, 4, 5):
        with pytest.raises(p.Replay, match=f"sequence index {i} was already accepted"):
            w.accept(i)
    w.accept(3)
    w.accept(20)
    with pytest.raises(p.Replay):
        w.check(12)  # older than the window: cannot be told apart from a replay
    w.check(13)


# --- frame receiver ----------------------------------------------------------------


def _receiver(psk=None):
    r = p.FrameReceiver(psk)
    r.set_calibration(
        p.CalibrationPacket.from_neutral(SID, 17, (640, 480), NEUTRAL, time_base_us=2**32 - 100)
    )
    return r


def test_receiver_drops_stale_duplicate_and_counts_loss():
    r = _receiver()
    order = [0, 1, 3, 2, 3, 4, 8]
    accepted, rejected = [], []
    for s in order:
        try:
            accepted.append(r.receive(p.encode(_frame(s))).index)
        except p.ProtocolError as e:
            rejected.append((s, e.reason))
    assert accepted == [0, 1, 3, 4, 8]
    assert rejected == [(2, "stale"), (3, "replay")]
    assert r.lost == 1 + 3 and r.rejected == {"stale": 1, "replay": 1}


def test_receiver_unwraps_time_and_checks_epoch():
    r = _receiver()
    t0 = r.receive(p.encode(_frame(0, (2**32 - 50) % 2**32, 17)))
    t1 = r.receive(p.encode(_frame(1, 30, 17)))
    assert t0.t_us == 2**32 - 50 and t1.t_us == 2**32 + 30
    assert t0.calibrated and not r.receive(p.encode(_frame(2, 60, 3))).calibrated


def test_frames_before_the_calibration_push_get_full_capture_times():
    # UDP frames can overtake the calibration pushed over TCP: accepted then, they have only
    # the wrapped 32-bit time. Once the time base is known, the held ones are placed against
    # it and the ones after it unwrap to full times (not to the wrapped value, for good).
    base = 1_797_000_000_000_000
    r = p.FrameReceiver()
    r.set_session(SID)
    early = [r.receive(p.encode(_frame(s, (base + 5_000_000 + s * 33_333) % 2**32, 17))) for s in (0, 1)]
    assert not early[0].anchored
    r.set_calibration(p.CalibrationPacket.from_neutral(SID, 17, (640, 480), NEUTRAL, time_base_us=base))
    held = [r.anchor(f).t_us for f in early]
    later = r.receive(p.encode(_frame(2, (base + 5_066_666) % 2**32, 17)))
    assert held + [later.t_us] == [base + 5_000_000, base + 5_033_333, base + 5_066_666]
    assert later.anchored and r.anchor(later) is later


def test_receiver_with_key_rejects_unsigned_and_forged():
    r = _receiver(b"psk")
    key = p.derive_stream_key(b"psk", SID)  # a stream file's frames (no live session)
    assert r.receive(p.sign_frame(key, 0, _frame(0))).index == 0
    with pytest.raises(p.MissingTag):
        r.receive(p.encode(_frame(1)))
    with pytest.raises(p.BadTag):
        r.receive(p.sign_frame(p.derive_frame_key(b"wrong", SID), 1, _frame(1)))
    signed = p.sign_frame(key, 1, _frame(1))
    r.receive(signed)
    with pytest.raises(p.Replay):
        r.receive(signed)
    with pytest.raises(p.NotAFrame):
        r.receive(p.encode(p.Bye("x")))


# --- stream files ---------------------------------------------------------------------


def _stream(n):
    buf = io.BytesIO()
    w = p.StreamWriter(buf)
    w.write(p.encode(cases()["calibration"]), 5)
    for i in range(n):
        w.write(p.encode(_frame(i)), 10 + i)
    return buf.getvalue()


def test_stream_round_trip_through_a_pipe():
    data = _stream(500)
    rfd, wfd = os.pipe()

    def feed():
        with os.fdopen(wfd, "wb", buffering=0) as f:
            for i in range(0, len(data), 777):  # short, unaligned writes
                f.write(data[i : i + 777])

    t = threading.Thread(target=feed)
    t.start()
    with os.fdopen(rfd, "rb", buffering=0) as f:
        records = list(p.iter_records(f))
    t.join()
    assert len(records) == 501 and records[0].t_us == 5 and records[-1].t_us == 509
    assert isinstance(p.decode(records[0].data), p.CalibrationPacket)
    assert p.decode(records[-1].data).seq == 499


def test_truncated_stream_keeps_every_complete_packet():
    data = _stream(10)
    for cut in (len(data) - 1, len(data) - 33, len(data) - 40):
        got = []
        with pytest.raises(p.StreamTruncated, match="complete record\\(s\\) before it were kept"):
            for pkt in p.iter_stream(io.BytesIO(data[:cut])):
                got.append(pkt)
        assert len(got) == 10 and p.decode(got[-1]).seq == 8


def test_stream_header_errors():
    with pytest.raises(p.BadMagic, match="FCSTREAM"):
        list(p.iter_stream(io.BytesIO(b"NOTASTREAM\0\0")))
    with pytest.raises(p.UnsupportedVersion, match="version 9"):
        list(p.iter_stream(io.BytesIO(b"FCSTREAM\0\x09\0\0")))
    with pytest.raises(p.Truncated, match="stream header"):
        list(p.iter_stream(io.BytesIO(b"FCST")))


def test_calibration_of_the_current_session_keeps_replay_state():
    r = p.FrameReceiver()
    r.set_session(SID)
    first = p.encode(_frame(0))
    r.receive(first)
    r.set_calibration(p.CalibrationPacket.from_neutral(SID, 0, (640, 480), NEUTRAL))
    with pytest.raises(p.Replay):
        r.receive(first)
    r.set_calibration(p.CalibrationPacket.from_neutral(b"\x09" * 8, 0, (640, 480), NEUTRAL))
    assert r.receive(first).index == 0  # a new session: a new sequence space


def test_auth_values_follow_the_documented_formulas():
    """Known answers built from docs/protocol.md with hashlib/hmac alone, not the project's helpers."""
    import hashlib
    import hmac
    import struct

    psk, cn, sn = b"pre-shared", bytes(range(16)), bytes(range(16, 32))
    first, port = 5 * 65536 + 11, 40001
    for role in ("client", "server"):
        want = hmac.new(
            psk,
            b"facecast v2 " + role.encode() + b"\0" + cn + sn + SID + struct.pack(">QH", first, port),
            hashlib.sha256,
        ).digest()
        assert p.handshake_proof(psk, role, cn, sn, SID, first_index=first, udp_port=port) == want
        v1 = hmac.new(psk, b"facecast v1 " + role.encode() + b"\0" + cn + sn + SID, hashlib.sha256).digest()
        assert p.handshake_proof(psk, role, cn, sn, SID, version=1) == v1
    key = hmac.new(psk, b"facecast v2 frame key\0" + SID + cn + sn, hashlib.sha256).digest()
    assert p.derive_connection_key(psk, SID, cn, sn) == key
    stream_key = hmac.new(psk, b"facecast v2 stream key\0" + SID, hashlib.sha256).digest()
    assert p.derive_stream_key(psk, SID) == stream_key
    v1_key = hmac.new(psk, b"facecast v1 frame key\0" + SID, hashlib.sha256).digest()
    assert p.derive_frame_key(psk, SID) == v1_key == p.derive_stream_key(psk, SID, version=1)
    signed = p.sign_frame(key, 7, _frame(7))
    assert p.FrameSigner(key).sign(7, signed[:32]) == signed
    index = 3 * 65536 + 7
    data = p.sign_frame(key, index, _frame(7))
    assert data[3] & 0x2 and len(data) == 40  # AUTH flag set in the bytes the tag covers
    tag = hmac.new(key, struct.pack(">Q", index) + data[:32], hashlib.sha256).digest()[:8]
    assert data[32:] == tag


# --- sequence rules: plausible gaps, stale vs replay, the WELCOME counter -----------------


@pytest.mark.parametrize("psk", [None, b"psk"])
def test_one_frame_far_ahead_is_held_and_the_genuine_stream_goes_on(psk):
    r = _receiver(psk)
    key = p.derive_stream_key(psk, SID) if psk else None

    def wire(i):
        return p.sign_frame(key, i, _frame(i)) if key else p.encode(_frame(i))

    for i in range(5):
        r.receive(wire(i))
    with pytest.raises(p.ImplausibleJump, match="frame 30004 is 30000 frames past"):
        r.receive(wire(30_004))
    assert [r.receive(wire(i)).index for i in range(5, 40)] == list(range(5, 40))
    assert r.rejected == {"jump": 1} and r.lost == 0


@pytest.mark.parametrize("psk", [None, b"psk"])
def test_a_genuine_long_gap_is_accepted_once_the_next_frames_confirm_it(psk):
    r = _receiver(psk)
    key = p.derive_stream_key(psk, SID) if psk else None

    def wire(i):
        return p.sign_frame(key, i, _frame(i)) if key else p.encode(_frame(i))

    r.receive(wire(0))
    got = []
    for i in (900, 901, 903, 904, 905):  # a 30 s outage, then frames again (one lost)
        try:
            got.append(r.receive(wire(i)).index)
        except p.ImplausibleJump:
            pass
    assert got == [903, 904, 905]
    # Scattered far-ahead frames never confirm each other.
    r2 = _receiver(psk)
    r2.receive(wire(0))
    for i in (20_000, 20_100, 25_000, 40_000):
        with pytest.raises(p.ImplausibleJump):
            r2.receive(wire(i))
    assert r2.receive(wire(1)).index == 1


def test_late_genuine_frames_are_stale_and_only_copies_are_replays():
    r = _receiver()
    for i in range(300):
        if i != 297:
            r.receive(p.encode(_frame(i)))
    with pytest.raises(p.StaleFrame):
        r.receive(p.encode(_frame(10)))  # older than the 256-frame window: late, not replayed
    with pytest.raises(p.StaleFrame):
        r.receive(p.encode(_frame(297)))  # never arrived before; late now
    with pytest.raises(p.Replay):
        r.receive(p.encode(_frame(299)))  # a copy of an accepted frame
    assert r.rejected == {"stale": 2, "replay": 1}


def test_the_welcome_counter_gives_the_full_index_and_a_floor():
    first = 5 * SEQ + 100
    key = p.derive_connection_key(b"psk", SID, bytes(16), bytes(range(16)))
    r = p.FrameReceiver(b"psk")
    r.set_session(SID, key=key, first_index=first)
    assert r.receive(p.sign_frame(key, first + 2, _frame(0))).index == first + 2
    with pytest.raises(p.StaleFrame):
        r.receive(p.sign_frame(key, first + 1, _frame(0)))
    # A frame signed under the same key at the same seq in an earlier 2**16 cycle fails.
    with pytest.raises(p.BadTag):
        r.receive(p.sign_frame(key, first + 3 - SEQ, _frame(0)))
    # Unkeyed: the first frame far past WELCOME's counter must be confirmed too.
    u = p.FrameReceiver()
    u.set_session(SID, first_index=first)
    with pytest.raises(p.ImplausibleJump):
        u.receive(p.encode(_frame((first + 30_000) % SEQ)))
    assert u.receive(p.encode(_frame(first % SEQ))).index == first


SEQ = 1 << 16


def test_a_signed_v1_recording_still_verifies_with_its_key():
    cal = p.CalibrationPacket.from_neutral(SID, 0, (640, 480), NEUTRAL, version=1)
    key = p.derive_frame_key(b"psk", SID)
    r = p.FrameReceiver(b"psk")
    r.set_calibration(p.decode(p.encode(cal)))
    for i in range(3):
        frame = _frame(i)._replace(version=1)
        assert r.receive(p.sign_frame(key, i, frame)).index == i
    with pytest.raises(p.BadTag):  # v2 stream key frames are not v1 ones
        r.receive(p.sign_frame(p.derive_stream_key(b"psk", SID), 3, _frame(3)._replace(version=1)))
