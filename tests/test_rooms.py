"""Rooms over a real NATS broker (nats-server on loopback ports it picks): publish, play,
late join past a sequence wrap, several performers through a three-node cluster, a broker
restart mid-show, a broker that alters bytes, and the credentials."""

from __future__ import annotations

import asyncio
import os

import nats
import pytest
from daemon_support import TestClient
from nats_support import NatsServer, TamperingRelay, start_cluster
from room_support import Viewer, in_order, publishing_daemon, stop_daemon

import protocol
from facecast_common.cli import nats_credentials_of
from protocol import rooms
from protocol.auth import derive_stream_key, frame_tag
from protocol.frame import SEQ_MOD

pytestmark = pytest.mark.asyncio
KEY = b"the show's pre-shared key"


@pytest.fixture
def broker():
    s = NatsServer().start()
    yield s
    s.close()


async def test_a_keyed_viewer_plays_every_frame_with_the_bytes_the_daemon_records(broker, tmp_path):
    rec = open(tmp_path / "show.stream", "wb")
    d = await publishing_daemon(broker.url, psk=KEY, record=rec)
    raw = await nats.connect(broker.url)
    payloads = []

    async def collect(msg):
        payloads.append(msg.data)

    await raw.subscribe(rooms.frame_subject("show", "alice"), cb=collect)
    v = Viewer(broker.url + "/show/alice", KEY)
    try:
        await v.frames("alice", 40)
    finally:
        v.close()
        await raw.close()
        await stop_daemon(d)
    frames = v.applied["alice"]
    dec = v.decoders()["alice"]
    assert dec.dropped == {} and dec.receiver.lost == 0
    assert in_order(frames)
    assert [f.index for f in frames] == list(range(frames[0].index, frames[0].index + len(frames)))
    assert all(f.packet.tag is not None for f in frames)  # signed, and verified by the receiver
    # The broker carried the recorded packets byte for byte, but for the tag: the room's
    # is under the performer's room key (it binds the room and the name), the recording's
    # under the stream key. Neither verifies under the other.
    recorded = [
        p
        for p in protocol.iter_stream(open(tmp_path / "show.stream", "rb"))
        if p[2] == protocol.PacketType.FRAME
    ]
    assert len(payloads) >= 40
    bodies = [r[:-8] for r in recorded]
    start = bodies.index(payloads[0][:-8])
    assert bodies[start : start + len(payloads)] == [pl[:-8] for pl in payloads]
    stream_key = derive_stream_key(KEY, d.session_id)
    room_key = rooms.derive_room_key(stream_key, "show", "alice")
    for j, (rec_bytes, pl) in enumerate(zip(recorded[start:], payloads)):
        index = start + j  # the recording holds every frame from index 0
        assert pl[-8:] == frame_tag(room_key, index, pl[:-8]) != rec_bytes[-8:]
    assert any("connected to nats://" in line for line in v.info)


async def test_a_late_joiner_after_the_sequence_number_wrapped_verifies_every_tag(broker):
    d = await publishing_daemon(broker.url, psk=KEY, first_index=3 * SEQ_MOD + 65500)
    v = Viewer(broker.url + "/show/alice", KEY)
    try:
        await v.frames("alice", 60)  # crosses the next 16-bit wrap
    finally:
        v.close()
        await stop_daemon(d)
    frames = v.applied["alice"]
    assert frames[0].index >= 3 * SEQ_MOD + 65500
    assert frames[-1].index >= 4 * SEQ_MOD
    assert in_order(frames) and v.decoders()["alice"].dropped == {}


async def test_a_viewer_with_another_key_plays_nothing_and_says_why(broker):
    d = await publishing_daemon(broker.url, psk=KEY)
    v = Viewer(broker.url + "/show/alice", b"not the key")
    try:
        await v.run_until(lambda: any("calibration refused" in w for w in v.warnings), 5, "a refusal")
        for _ in range(30):
            v.tick()
            await asyncio.sleep(0.01)
    finally:
        v.close()
        await stop_daemon(d)
    assert v.applied["alice"] == []
    assert any("wrong --psk-file" in w for w in v.warnings)


async def test_a_three_node_cluster_carries_two_performers_to_viewers_on_the_other_nodes():
    nodes = start_cluster(3)
    try:
        a = await publishing_daemon(nodes[0].url, performer="alice", psk=KEY)
        b = await publishing_daemon(nodes[0].url, performer="bob", psk=KEY)
        room = Viewer(nodes[1].url + "/show", KEY)  # the whole room, node 2
        solo = Viewer(nodes[2].url + "/show/bob", KEY)  # one performer, node 3
        try:
            await room.run_until(
                lambda: all(len(room.applied.get(n, [])) >= 30 for n in ("alice", "bob")),
                8,
                "both performers",
            )
            await solo.frames("bob", 30)
        finally:
            room.close()
            solo.close()
            await stop_daemon(a)
            await stop_daemon(b)
        assert sorted(n for n in room.player.names if n) == ["alice", "bob"]
        sample = room.tick()
        assert len(sample.samples) == 4  # places: alice, bob, two empty
        for viewer in (room, solo):
            for name, dec in viewer.decoders().items():
                assert dec.dropped == {} and dec.receiver.lost == 0, (name, dec.dropped)
                assert in_order(viewer.applied[name])
        # Each performer's own session: the frames of one never verify as the other's.
        decs = room.decoders()
        assert decs["alice"].receiver.session_id == a.session_id
        assert decs["bob"].receiver.session_id == b.session_id
    finally:
        for s in nodes:
            s.close()


async def test_a_broker_restart_mid_show_loses_only_the_gap_and_nothing_plays_out_of_order(broker):
    d = await publishing_daemon(broker.url, psk=KEY)
    direct = await TestClient(KEY).connect(d.tcp_address)
    await direct.handshake()
    await direct.expect(protocol.CalibrationPacket)
    await direct.subscribe()
    v = Viewer(broker.url + "/show/alice", KEY)
    try:
        await v.frames("alice", 30)
        broker.stop()
        await asyncio.sleep(0.5)  # the outage
        broker.start()
        n = len(v.applied["alice"])
        await v.frames("alice", n + 40, timeout=10)
    finally:
        v.close()
        await direct.close()
        await stop_daemon(d)
    frames = v.applied["alice"]
    idx = [f.index for f in frames]
    assert in_order(frames), "a frame was played out of order"
    gaps = [(a, b) for a, b in zip(idx, idx[1:]) if b != a + 1]
    assert len(gaps) == 1, gaps  # one hole, around the outage
    hole = gaps[0][1] - gaps[0][0] - 1
    assert 0 < hole < 60 * 4, hole  # the outage at 60 fps, plus reconnects
    dec = v.decoders()["alice"]
    assert dec.receiver.lost == hole and dec.dropped == {}
    assert d.room.reconnects >= 1 and d.room.dropped_disconnected > 0
    assert any("lost" in line for line in v.info) and any("again" in line for line in v.info)
    # The direct TCP/UDP service went on as if nothing happened.
    assert direct.receiver.lost == 0 and direct.rejected_from(d.udp_address) == []


async def test_a_byte_flipped_in_the_broker_is_rejected_by_a_keyed_viewer(broker):
    d = await publishing_daemon(broker.url, psk=KEY)
    relay = TamperingRelay(broker.port, marker=".f.", offset=14)  # an expression byte
    honest = Viewer(broker.url + "/show/alice", KEY)
    fooled = Viewer(relay.url + "/show/alice", KEY)
    try:
        await honest.frames("alice", 30)
        await fooled.run_until(
            lambda: fooled.decoders()["alice"].dropped.get("bad_tag", 0) >= 30, 5, "30 rejected frames"
        )
    finally:
        honest.close()
        fooled.close()
        relay.close()
        await stop_daemon(d)
    assert relay.altered >= 30
    assert fooled.applied["alice"] == []
    assert set(fooled.decoders()["alice"].dropped) == {"bad_tag"}
    assert honest.decoders()["alice"].dropped == {}


async def test_a_calibration_altered_in_the_broker_is_refused(broker):
    d = await publishing_daemon(broker.url, psk=KEY)
    relay = TamperingRelay(broker.port, marker="_INBOX", offset=40)  # inside the msgpack map
    v = Viewer(relay.url + "/show/alice", KEY)
    try:
        await v.run_until(
            lambda: any("calibration refused" in w for w in v.warnings), 5, "a refused calibration"
        )
    finally:
        v.close()
        relay.close()
        await stop_daemon(d)
    assert relay.altered >= 1 and v.applied["alice"] == []


AUTH_CONF = {
    "user": 'authorization { users: [ { user: "viewer", password: "s3cret" } ] }',
    "token": 'authorization { token: "t0ken" }',
    "nkey": None,  # made with a fresh key pair below
}


@pytest.mark.parametrize("kind", sorted(AUTH_CONF))
async def test_broker_credentials_are_used_and_wrong_ones_are_refused_in_one_line(kind, tmp_path):
    import nkeys

    conf = AUTH_CONF[kind]
    good, bad = argparse_ns(), argparse_ns()
    if kind == "user":
        (tmp_path / "pw").write_text("s3cret\n")
        (tmp_path / "bad").write_text("guess\n")
        good.nats_user = bad.nats_user = "viewer"
        good.nats_password_file, bad.nats_password_file = str(tmp_path / "pw"), str(tmp_path / "bad")
    elif kind == "token":
        (tmp_path / "tok").write_text("t0ken\n")
        (tmp_path / "bad").write_text("nope\n")
        good.nats_token_file, bad.nats_token_file = str(tmp_path / "tok"), str(tmp_path / "bad")
    else:

        def pair():
            seed = nkeys.encode_seed(os.urandom(32), nkeys.PREFIX_BYTE_USER)
            return seed, nkeys.from_seed(bytearray(seed)).public_key.decode()

        seed, public = pair()
        other, _ = pair()
        conf = f'authorization {{ users: [ {{ nkey: "{public}" }} ] }}'
        (tmp_path / "seed").write_bytes(seed + b"\n")
        (tmp_path / "bad").write_bytes(other + b"\n")
        good.nats_nkey, bad.nats_nkey = str(tmp_path / "seed"), str(tmp_path / "bad")
    with NatsServer(conf=conf).start() as srv:
        url = rooms.parse_server_url(srv.url)
        good_options = rooms.connect_options(url, nats_credentials_of(url, good))
        d = await publishing_daemon(srv.url, options=good_options, psk=KEY)
        v = Viewer(srv.url + "/show/alice", KEY, options=good_options)
        w = Viewer(
            srv.url + "/show/alice", KEY, options=rooms.connect_options(url, nats_credentials_of(url, bad))
        )
        try:
            await v.frames("alice", 10)
            for _ in range(300):
                w.tick()
                if w.player.fatal:
                    break
                await asyncio.sleep(0.01)
        finally:
            v.close()
            w.close()
            await stop_daemon(d)
    assert w.player.fatal and "refused the credentials" in w.player.fatal, (
        w.player.fatal,
        w.info,
        w.warnings,
    )
    assert "\n" not in w.player.fatal
    assert not w.applied.get("alice")


def argparse_ns():
    import argparse

    return argparse.Namespace(
        nats_user=None, nats_password_file=None, nats_token_file=None, nats_creds=None, nats_nkey=None
    )


async def test_a_performer_whose_daemon_restarts_is_followed_into_its_new_session(broker):
    a = await publishing_daemon(broker.url, psk=KEY)
    v = Viewer(broker.url + "/show", KEY)
    try:
        await v.frames("alice", 20)
        await stop_daemon(a)
        b = await publishing_daemon(broker.url, psk=KEY)  # same performer, new run
        try:
            await v.run_until(
                lambda: (
                    v.decoders()["alice"].receiver.session_id == b.session_id
                    and v.decoders()["alice"].applied >= 40
                ),
                8,
                "the new session",
            )
        finally:
            await stop_daemon(b)
    finally:
        v.close()
    frames = v.applied["alice"]
    assert v.player.names.count("alice") == 1  # the same place, not a second one
    assert not any("refused" in w for w in v.warnings), v.warnings  # a restart is not an attack
    assert set(v.decoders()["alice"].dropped) <= {"bad_tag"}  # old-key frames in flight at most
    assert len(frames) >= 40


PERMISSIONS = """authorization { users: [
  { user: "alice", password: "pa", permissions: {
      publish: ["facecast.show.f.alice", "facecast.show.c.alice"],
      subscribe: ["facecast.show.q.alice", "facecast.show.who"], allow_responses: { max: 1, expires: "5s" } } },
  { user: "viewer", password: "pv", permissions: {
      publish: ["facecast.show.q.*", "facecast.show.who"],
      subscribe: ["facecast.show.f.*", "facecast.show.c.*", "_INBOX.>"] } } ] }"""


async def test_the_permissions_of_docs_security_let_viewers_watch_but_not_publish_frames():
    with NatsServer(conf=PERMISSIONS).start() as srv:
        d = await publishing_daemon(srv.url, psk=KEY, options={"user": "alice", "password": "pa"})
        v = Viewer(srv.url + "/show", KEY, options={"user": "viewer", "password": "pv"})
        rogue_errors = []

        async def on_error(e):
            rogue_errors.append(str(e))

        rogue = await nats.connect(srv.url, user="viewer", password="pv", error_cb=on_error)
        try:
            await v.frames("alice", 10)
            for _ in range(20):  # a viewer trying to inject frames into the room
                await rogue.publish(rooms.frame_subject("show", "alice"), b"\xfc\x01\x01" + bytes(37))
            await rogue.flush()
            n = len(v.applied["alice"])
            await v.frames("alice", n + 20)
        finally:
            await rogue.close()
            v.close()
            await stop_daemon(d)
    assert any("permissions violation" in e.lower() for e in rogue_errors), rogue_errors
    assert v.decoders()["alice"].dropped == {}  # nothing injected even reached the viewer


async def test_when_cluster_nodes_fail_the_viewer_and_the_publisher_move_to_another_node():
    nodes = start_cluster(3)
    try:
        d = await publishing_daemon(nodes[0].url, psk=KEY)
        v = Viewer(nodes[1].url + "/show/alice", KEY)  # knows only node 2's URL
        try:
            await v.frames("alice", 20)
            nodes[1].stop()  # the viewer's node fails for good
            n = len(v.applied["alice"])
            await v.frames("alice", n + 30, timeout=10)
            nodes[0].stop()  # then the publisher's
            n = len(v.applied["alice"])
            await v.frames("alice", n + 30, timeout=10)
        finally:
            v.close()
            await stop_daemon(d)
        frames = v.applied["alice"]
        assert in_order(frames) and v.decoders()["alice"].dropped == {}
        # Both learnt the other nodes from the cluster and went on through the last one.
        assert any(f"127.0.0.1:{nodes[2].port}/show/alice again" in line for line in v.info), v.info
        assert d.room.reconnects >= 1
    finally:
        for s in nodes:
            s.close()


async def test_an_intruder_without_the_key_gets_no_place_in_a_keyed_room(broker):
    from client_support import calibration, jaw

    d = await publishing_daemon(broker.url, psk=KEY)
    intruder = await nats.connect(broker.url)
    forged = protocol.encode(calibration(sid=b"mallory!"))

    async def answer(msg):  # a calibration without a proof (it cannot make one)
        await intruder.publish(msg.reply, forged, headers={rooms.HDR_INDEX: "0"})

    await intruder.subscribe(rooms.request_subject("show", "mallory"), cb=answer)
    v = Viewer(broker.url + "/show", KEY)
    try:
        await v.frames("alice", 10)
        for i in range(30):
            pkt = protocol.FramePacket.from_params(i, 1_000_000 + i, 0, jaw(0.5))
            await intruder.publish(rooms.frame_subject("show", "mallory"), protocol.encode(pkt))
        await intruder.flush()
        await v.run_until(
            lambda: any("mallory" in w and "refused" in w for w in v.warnings),
            5,
            "the forged calibration refused",
        )
        n = len(v.applied["alice"])
        await v.frames("alice", n + 10)
    finally:
        await intruder.close()
        v.close()
        await stop_daemon(d)
    assert [n for n in v.player.names if n] == ["alice"]
    assert "mallory" not in v.applied


async def test_without_a_key_a_late_viewer_still_gets_the_performers_indices(broker):
    d = await publishing_daemon(broker.url, first_index=SEQ_MOD + 100)
    v = Viewer(broker.url + "/show", None)
    try:
        await v.frames("alice", 20)
    finally:
        v.close()
        await stop_daemon(d)
    frames = v.applied["alice"]
    assert frames[0].index >= SEQ_MOD + 100 and frames[0].packet.tag is None
    assert in_order(frames) and v.decoders()["alice"].dropped == {}


async def test_a_performer_beyond_the_places_is_named_and_its_frames_are_not_kept(broker):
    a = await publishing_daemon(broker.url, performer="alice", psk=KEY)
    v = Viewer(broker.url + "/show", KEY, places=1)
    b = None
    try:
        await v.frames("alice", 10)
        b = await publishing_daemon(broker.url, performer="bob", psk=KEY)
        await v.run_until(lambda: any("bob joined" in w for w in v.warnings), 5, "bob refused")
        n = len(v.applied["alice"])
        await v.frames("alice", n + 20)
    finally:
        v.close()
        await stop_daemon(a)
        if b is not None:
            await stop_daemon(b)
    assert v.player.names == ["alice"] and "bob" in v.src.ignored
    assert v.src.feed("bob")._q.qsize() <= 3  # its session start at most, no stream of frames
