"""ClientSession against ServerSession in memory: the whole handshake with no socket."""

from __future__ import annotations

import os
import random
import struct

import pytest

import protocol
from protocol import ErrorCode, frame_message
from protocol.auth import derive_connection_key, handshake_proof
from protocol.connection import (
    ByeReceived,
    CalibrationReceived,
    ClientSession,
    Close,
    ErrorReceived,
    Established,
    Failed,
    Ignored,
    Malformed,
    Ready,
    RecalibrationRequested,
    Send,
    ServerSession,
    StatusReceived,
    StatusRequested,
    SubscribeTo,
    UnsubscribeAll,
)
from protocol.frame import ALL_EXTENSIONS, FrameFlag
from protocol.layout import STANDARD_NEUTRAL

SID = b"S" * 8
PSK = b"correct horse battery staple"


def wire(*msgs) -> bytes:
    return b"".join(frame_message(protocol.encode(m)) for m in msgs)


class Pair:
    """A client and a server session joined by in-memory pipes."""

    def __init__(
        self,
        client_psk=None,
        server_psk=None,
        *,
        versions=protocol.SESSION_VERSIONS,
        server_versions=protocol.SESSION_VERSIONS,
        first_index=70_000,
        udp_port=7371,
    ):
        self.client = ClientSession(
            os.urandom(16), psk=client_psk, versions=versions, peer="test-client", handshake_timeout=5.0
        )
        self.server = ServerSession(
            SID,
            os.urandom(16),
            psk=server_psk,
            versions=server_versions,
            peer="test-daemon",
            frame_index=lambda: first_index,
            udp_port=udp_port,
        )
        self.actions: list = []
        self.events: list = []

    def pump(self, now=0.0) -> list:
        """Move bytes both ways until both are quiet; return the client's new events."""
        new = []
        while True:
            up = self.client.data_to_send()
            if not up:
                break
            acts = self.server.feed(up, now)
            self.actions += acts
            down = b"".join(frame_message(protocol.encode(a.message)) for a in acts if isinstance(a, Send))
            if down:
                new += self.client.receive_data(down, now)
        self.events += new
        return new

    def serve(self, message) -> list:
        """The server pushes ``message``; the client's events."""
        ev = self.client.receive_data(frame_message(protocol.encode(message)), 1.0)
        self.events += ev
        return ev

    def handshake(self) -> list:
        self.client.start(0.0)
        return self.pump()


def only_failure(events) -> Failed:
    fails = [e for e in events if isinstance(e, Failed)]
    assert len(fails) == 1 and events[-1] is fails[0], events
    assert "\n" not in fails[0].message and fails[0].message
    return fails[0]


def test_open_handshake_gives_ready_with_welcomes_values():
    p = Pair()
    ev = p.handshake()
    assert len(ev) == 1 and isinstance(ev[0], Ready)
    r = ev[0]
    assert (r.session_id, r.first_index, r.udp_port, r.frame_key, r.peer) == (
        SID,
        70_000,
        7371,
        None,
        "test-daemon",
    )
    assert p.client.established and p.server.established
    assert any(isinstance(a, Established) and a.frame_key is None for a in p.actions)
    assert p.server.client_software == "test-client"


def test_keyed_handshake_derives_the_same_connection_key_on_both_sides():
    p = Pair(PSK, PSK)
    (r,) = p.handshake()
    assert isinstance(r, Ready)
    (est,) = [a for a in p.actions if isinstance(a, Established)]
    assert r.frame_key is not None and r.frame_key == est.frame_key
    assert r.frame_key == derive_connection_key(PSK, SID, p.client.nonce, p.server.server_nonce)


def test_requests_before_the_handshake_are_not_sent_then_flow_after():
    p = Pair(PSK, PSK)
    p.client.start(0.0)
    assert not p.client.request_status() and not p.client.subscribe(4000)
    assert not p.client.recalibrate()
    p.pump()
    assert p.client.subscribe(4000) and p.client.request_status() and p.client.recalibrate()
    assert p.client.unsubscribe()
    p.pump()
    kinds = [type(a) for a in p.actions]
    assert SubscribeTo(4000, ALL_EXTENSIONS) in p.actions
    assert kinds.count(StatusRequested) == 3 and RecalibrationRequested in kinds
    assert UnsubscribeAll in kinds


def test_established_session_events():
    p = Pair()
    p.handshake()
    cal = protocol.CalibrationPacket.from_neutral(
        SID, 0, (640, 480), STANDARD_NEUTRAL, tracker="t", tracker_version="1"
    )
    (c,) = p.serve(cal)
    assert isinstance(c, CalibrationReceived) and c.packet() == cal
    assert p.serve(protocol.Status({"tracking": "ok"})) == [StatusReceived({"tracking": "ok"})]
    assert p.serve(protocol.Error(ErrorCode.NOT_CALIBRATED, "not yet")) == [
        ErrorReceived(ErrorCode.NOT_CALIBRATED, "not yet")
    ]
    assert isinstance(p.serve(protocol.Welcome(2, SID, b"n" * 16, udp_port=1))[0], Ignored)
    bad = protocol.wire.pack_header(protocol.PacketType.STATUS) + b"\xc1"
    (m,) = p.client.receive_data(frame_message(bad))
    assert isinstance(m, Malformed) and p.client.established  # skipped, the session goes on
    assert p.serve(protocol.Bye("stopping")) == [ByeReceived("stopping")]
    assert p.client.closed and p.client.receive_data(wire(protocol.Status({}))) == []


def test_client_close_says_bye_and_the_server_closes():
    p = Pair()
    p.handshake()
    p.client.close("done")
    p.pump()
    assert Close("bye", "done") in p.actions and p.server.closed
    assert not p.client.request_status()


@pytest.mark.parametrize(
    "client_psk, server_psk, kind, retry",
    [
        (b"wrong key", PSK, "auth_failed", False),  # the daemon refuses the proof
        (None, PSK, "auth_required", False),  # no key, the daemon wants one
        (PSK, None, "auth_unexpected", False),  # a key, the daemon does not authenticate
    ],
)
def test_key_mismatches_are_one_failure(client_psk, server_psk, kind, retry):
    p = Pair(client_psk, server_psk)
    f = only_failure(p.handshake())
    assert (f.kind, f.retry) == (kind, retry)
    assert "psk-file" in f.message
    assert p.client.closed and not p.client.request_status()


def test_wrong_version_is_one_failure_naming_the_versions():
    p = Pair(versions=(7, 9))
    f = only_failure(p.handshake())
    assert f.kind == "version_mismatch" and not f.retry
    assert f.error is not None and f.error.code == ErrorCode.VERSION_MISMATCH
    assert "[7, 9]" in f.message


def test_a_daemon_choosing_a_version_we_did_not_offer_is_refused():
    c = ClientSession(os.urandom(16))
    c.start()
    f = only_failure(c.receive_data(wire(protocol.Welcome(1, SID, b"n" * 16))))
    assert f.kind == "version_mismatch" and "version 1" in f.message


def test_a_daemon_with_a_wrong_proof_is_refused():
    c = ClientSession(os.urandom(16), psk=PSK)
    c.start()
    assert isinstance(protocol.decode(c.data_to_send()[4:]), protocol.Hello)
    w = protocol.Welcome(2, SID, b"n" * 16, auth=True, first_index=5, udp_port=9)
    assert c.receive_data(wire(w)) == []
    auth = protocol.decode(c.data_to_send()[4:])
    assert auth.proof == handshake_proof(PSK, "client", c.nonce, w.nonce, SID, first_index=5, udp_port=9)
    # The client's own proof reflected back, and a proof over another UDP port: both wrong.
    for proof in (
        auth.proof,
        handshake_proof(PSK, "server", c.nonce, w.nonce, SID, first_index=5, udp_port=10),
    ):
        c2 = ClientSession(c.nonce, psk=PSK)
        c2.start()
        c2.receive_data(wire(w))
        f = only_failure(c2.receive_data(wire(protocol.AuthOk(proof))))
        assert f.kind == "bad_proof" and c2.frame_key is None


@pytest.mark.parametrize(
    "raw, kind",
    [
        (struct.pack(">I", 10) + b"\x00" * 10, "bad_message"),  # not a facecast packet
        (b"HTTP/1.1 400 Bad Request\r\n\r\n", "too_large"),  # not a daemon at all
        (struct.pack(">I", 1 << 30), "too_large"),  # oversize
        (struct.pack(">I", 0), "bad_message"),  # zero length
        (wire(protocol.Status({})), "unexpected"),  # not WELCOME
        (wire(protocol.Error(ErrorCode.TOO_MANY_CLIENTS, "busy")), "refused"),
    ],
)
def test_bad_peers_in_the_handshake_are_one_failure(raw, kind):
    c = ClientSession(os.urandom(16))
    c.start()
    f = only_failure(c.receive_data(raw))
    assert f.kind == kind
    assert c.receive_data(raw) == [] and c.closed


def test_oversize_after_the_handshake_ends_the_session():
    p = Pair()
    p.handshake()
    f = only_failure(p.client.receive_data(struct.pack(">I", 1 << 20)))
    assert f.kind == "too_large" and f.retry


def test_handshake_deadline():
    c = ClientSession(os.urandom(16), handshake_timeout=5.0)
    c.start(100.0)
    assert c.check_timeout(104.9) == []
    assert c.receive_data(b"\0\0", 104.0) == []  # a partial length: still waiting
    f = only_failure(c.check_timeout(105.0))
    assert f.kind == "timeout" and f.retry
    assert c.check_timeout(200.0) == []


def test_random_bytes_never_raise():
    rng = random.Random(1)
    seeds = [
        wire(protocol.Welcome(2, SID, b"n" * 16, auth=True, udp_port=9)),
        wire(protocol.Welcome(2, SID, b"n" * 16, udp_port=9), protocol.Status({"a": 1})),
    ]
    for i in range(400):
        data = bytearray(rng.choice(seeds))
        for _ in range(rng.randint(1, 6)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        c = ClientSession(os.urandom(16), psk=PSK if i % 2 else None)
        c.start()
        events = []
        for k in range(0, len(data), 7):  # in pieces, as TCP may deliver them
            events += c.receive_data(bytes(data[k : k + 7]))
        assert sum(isinstance(e, Failed) for e in events) <= 1


def test_subscribe_passes_the_named_frame_parts_to_the_daemon():
    """A client names the optional frame parts it decodes; the daemon learns their bits
    (names it does not know ask for nothing), and a client that names none gets none."""
    p = Pair()
    p.handshake()
    p.actions.clear()
    assert p.client.subscribe(4000, ("eyes", "from_a_later_version"))
    assert p.client.subscribe(4001, ())
    p.pump()
    assert SubscribeTo(4000, int(FrameFlag.EYES)) in p.actions
    assert SubscribeTo(4001, 0) in p.actions
