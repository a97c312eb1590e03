"""The daemon's per-client session state machine, sans-I/O: bytes in, actions out."""

from __future__ import annotations

import struct

import pytest

import protocol
from protocol import ErrorCode, frame_message
from protocol.auth import handshake_proof
from protocol.connection import (
    Close,
    Established,
    RecalibrationRequested,
    Send,
    ServerSession,
    StatusRequested,
    SubscribeTo,
    UnsubscribeAll,
)

SID, SN, CN = b"S" * 8, b"n" * 16, b"c" * 16
PSK = b"secret"


def wire(*msgs) -> bytes:
    return b"".join(frame_message(protocol.encode(m)) for m in msgs)


def sent(actions):
    return [a.message for a in actions if isinstance(a, Send)]


def closes(actions):
    return [a.reason for a in actions if isinstance(a, Close)]


def test_handshake_without_a_key_establishes_at_once():
    s = ServerSession(SID, SN, peer="tracker")
    acts = s.feed(wire(protocol.Hello((2,), CN, "client")))
    (w,) = sent(acts)
    assert w == protocol.Welcome(2, SID, SN, auth=False, peer="tracker", first_index=0, udp_port=1)
    assert Established(2) in acts and s.established and s.client_software == "client"


def test_handshake_with_a_key_needs_the_client_proof_and_returns_the_server_proof():
    s = ServerSession(SID, SN, psk=PSK, frame_index=lambda: 123_456_789, udp_port=4321)
    acts = s.feed(wire(protocol.Hello((2,), CN)))
    (w,) = sent(acts)
    assert w.auth is True and not s.established
    assert (w.first_index, w.udp_port) == (123_456_789, 4321)
    extra = dict(first_index=123_456_789, udp_port=4321)
    acts = s.feed(wire(protocol.Auth(handshake_proof(PSK, "client", CN, SN, SID, **extra))))
    assert sent(acts) == [protocol.AuthOk(handshake_proof(PSK, "server", CN, SN, SID, **extra))]
    assert Established(2, protocol.derive_connection_key(PSK, SID, CN, SN)) in acts


def test_a_proof_over_other_welcome_values_fails():
    """The v2 proofs cover WELCOME's frame counter and UDP port."""
    s = ServerSession(SID, SN, psk=PSK, frame_index=lambda: 5, udp_port=4321)
    s.feed(wire(protocol.Hello((2,), CN)))
    acts = s.feed(
        wire(protocol.Auth(handshake_proof(PSK, "client", CN, SN, SID, first_index=6, udp_port=4321)))
    )
    assert closes(acts) == ["auth_failed"]


@pytest.mark.parametrize(
    "proof",
    [
        handshake_proof(b"other", "client", CN, SN, SID),
        handshake_proof(PSK, "server", CN, SN, SID),  # reflected
        b"\0" * 32,
    ],
)
def test_a_wrong_proof_fails_and_closes(proof):
    s = ServerSession(SID, SN, psk=PSK)
    s.feed(wire(protocol.Hello((2,), CN)))
    acts = s.feed(wire(protocol.Auth(proof)))
    (err,) = sent(acts)
    assert err.code == ErrorCode.AUTH_FAILED and closes(acts) == ["auth_failed"]
    assert s.closed and s.feed(wire(protocol.StatusRequest())) == []


def test_requests_after_the_handshake_become_actions():
    s = ServerSession(SID, SN)
    s.feed(wire(protocol.Hello((2,), CN)))
    acts = s.feed(
        wire(
            protocol.Subscribe(5000), protocol.StatusRequest(), protocol.Recalibrate(), protocol.Unsubscribe()
        )
    )
    assert acts == [
        SubscribeTo(5000),
        StatusRequested(),
        RecalibrationRequested(),
        StatusRequested(),
        UnsubscribeAll(),
        StatusRequested(),
    ]


def test_messages_split_anywhere_are_reassembled():
    s = ServerSession(SID, SN)
    data = wire(protocol.Hello((2,), CN), protocol.Subscribe(7000))
    acts = []
    for i in range(len(data)):
        acts += s.feed(data[i : i + 1])
    assert SubscribeTo(7000) in acts and s.buffered == 0


def test_version_negotiation_picks_the_common_version_or_names_both_sides():
    s = ServerSession(SID, SN, versions=(1, 2))
    assert sent(s.feed(wire(protocol.Hello((1, 3), CN))))[0].version == 1
    s = ServerSession(SID, SN)
    acts = s.feed(wire(protocol.Hello((1, 3), CN)))
    (err,) = sent(acts)
    assert err.code == ErrorCode.VERSION_MISMATCH and "[2]" in err.reason and "[1, 3]" in err.reason
    assert closes(acts) == ["version_mismatch"]


@pytest.mark.parametrize(
    "data, counter",
    [
        (struct.pack(">I", 100_000), "too_large"),
        (struct.pack(">I", 0), "bad_message"),
        (struct.pack(">I", 4) + b"junk", "bad_message"),
        (wire(protocol.Welcome(1, SID, SN)), "bad_hello"),
    ],
)
def test_bad_input_before_the_handshake(data, counter):
    acts = ServerSession(SID, SN).feed(data)
    assert isinstance(sent(acts)[0], protocol.Error) and closes(acts) == [counter]


def test_server_messages_from_a_client_are_unexpected():
    s = ServerSession(SID, SN)
    s.feed(wire(protocol.Hello((2,), CN)))
    acts = s.feed(wire(protocol.Status({"x": 1})))
    assert sent(acts)[0].code == ErrorCode.UNEXPECTED and closes(acts) == ["unexpected"]


def test_bye_timeout_and_shutdown():
    s = ServerSession(SID, SN)
    s.feed(wire(protocol.Hello((2,), CN)))
    assert closes(s.feed(wire(protocol.Bye("done")))) == ["bye"]
    t = ServerSession(SID, SN)
    acts = t.timed_out("handshake")
    assert sent(acts)[0].code == ErrorCode.TIMEOUT and closes(acts) == ["handshake_timeout"]
    u = ServerSession(SID, SN)
    u.feed(wire(protocol.Hello((2,), CN)))
    assert sent(u.shutdown("bye now")) == [protocol.Bye("bye now")] and u.shutdown("x") == []


def test_messages_beyond_the_rate_are_refused_before_any_is_handled():
    s = ServerSession(SID, SN, max_messages_per_second=10)
    s.feed(wire(protocol.Hello((2,), CN)), now=0.0)
    acts = s.feed(wire(*[protocol.StatusRequest()] * 50), now=0.1)
    assert closes(acts) == ["flooding"] and StatusRequested() not in acts
    t = ServerSession(SID, SN, max_messages_per_second=10)
    t.feed(wire(protocol.Hello((2,), CN)), now=0.0)
    for k in range(5):  # 9 a second, for 5 seconds: within the limit
        acts = t.feed(wire(*[protocol.StatusRequest()] * 9), now=1.0 + k)
        assert acts.count(StatusRequested()) == 9
