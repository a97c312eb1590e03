"""Rooms against a hostile room member, over a real nats-server: replies relayed under other
names, a calibration responder used as a relay or an amplifier, and made-up performer names."""

from __future__ import annotations

import asyncio
import os
import time

import nats
import pytest
import test_rooms
from client_support import calibration, jaw
from nats_support import NatsServer
from room_support import Viewer, publishing_daemon, stop_daemon
from test_rooms import KEY, PERMISSIONS

import protocol
from animation_client.input import room as room_input
from protocol import rooms
from tracker_server.daemon import room_publisher

pytestmark = pytest.mark.asyncio
broker = test_rooms.broker  # the same fixture: a nats-server on a port it picks


async def counting(nc, subject):
    """Messages seen on ``subject`` (a list the subscription appends to)."""
    seen: list = []

    async def cb(msg):
        seen.append(msg)

    await nc.subscribe(subject, cb=cb)
    return seen


async def relay_as(nc, real: str, names: list[str], room="show"):
    """A member without the key who relays ``real``'s frames and calibration replies under
    ``names`` and answers the roll call with them: it renames and duplicates ``real``."""

    async def frames(msg):
        for n in names:
            await nc.publish(rooms.frame_subject(room, n), msg.data)

    async def ask(msg):
        try:
            reply = await nc.request(rooms.request_subject(room, real), msg.data, timeout=1.0)
        except Exception:
            return
        await nc.publish(msg.reply, reply.data, headers=reply.headers)

    async def roll(msg):
        for n in names:
            await nc.publish(msg.reply, n.encode())

    await nc.subscribe(rooms.frame_subject(room, real), cb=frames)
    for n in names:
        await nc.subscribe(rooms.request_subject(room, n), cb=ask)
    await nc.subscribe(rooms.roll_subject(room), cb=roll)
    await nc.flush()


async def test_a_performer_relayed_under_other_names_gets_no_place_and_a_keyed_performer_keeps_one(broker):
    # Before: the proof and the frame key did not cover the name; the relayed replies were
    # taken, "mallory" and "eve" were alice again on the viewer's screen, and bob, a real
    # keyed performer, got no place ("all 2 places are taken").
    a = await publishing_daemon(broker.url, performer="alice", psk=KEY)
    mallory = await nats.connect(broker.url)
    await relay_as(mallory, "alice", ["mallory", "eve"])
    v = Viewer(broker.url + "/show", KEY, places=2)
    b = None
    try:
        await v.frames("alice", 10)
        await v.run_until(
            lambda: sum("calibration refused" in w for w in v.warnings) >= 1, 5, "the relayed replies refused"
        )
        b = await publishing_daemon(broker.url, performer="bob", psk=KEY)
        await v.frames("bob", 10, timeout=8)
    finally:
        await mallory.close()
        v.close()
        await stop_daemon(a)
        if b is not None:
            await stop_daemon(b)
    assert sorted(n for n in v.player.names if n) == ["alice", "bob"]
    assert not any("places are taken" in w for w in v.warnings), v.warnings
    assert "mallory" not in v.applied and "eve" not in v.applied
    assert any("under another name" in w or "proof" in w for w in v.warnings)


async def test_the_responder_answers_only_inboxes_and_never_faster_than_its_rate():
    # Before: with the allow_responses permissions docs/security.md recommends, a viewer could
    # name any reply subject and the performer published its proved calibration there (into
    # alice's own frame subject here, which viewers may not publish to), at any rate.
    with NatsServer(conf=PERMISSIONS).start() as srv:
        d = await publishing_daemon(srv.url, psk=KEY, options={"user": "alice", "password": "pa"})
        rogue = await nats.connect(srv.url, user="viewer", password="pv")
        try:
            into_frames = await counting(rogue, rooms.frame_subject("show", "alice"))
            await rogue.flush()
            for _ in range(20):
                await rogue.publish(
                    rooms.request_subject("show", "alice"),
                    os.urandom(16),
                    reply=rooms.frame_subject("show", "alice"),
                )
            await rogue.flush()
            await asyncio.sleep(0.5)
            cals = [m for m in into_frames if m.data[2:3] == bytes([protocol.PacketType.CALIBRATION])]
            assert cals == [] and d.room.requests_refused >= 20
            # a flood of well-formed requests: answered at most at the reply rate
            inbox = rogue.new_inbox()  # one reply subject per request, as viewers do
            answers = await counting(rogue, inbox + ".*")
            t0 = time.monotonic()
            for i in range(1000):
                await rogue.publish(
                    rooms.request_subject("show", "alice"), os.urandom(16), reply=f"{inbox}.{i}"
                )
            await rogue.flush()
            await asyncio.sleep(0.5)
            elapsed = time.monotonic() - t0
            assert len(answers) <= room_publisher.REPLY_BURST + room_publisher.REPLY_RATE * elapsed + 2
            assert d.room.requests_refused >= 20 + 1000 - len(answers)
        finally:
            await rogue.close()
            await stop_daemon(d)


async def test_pushes_of_other_sessions_do_not_make_every_viewer_ask_the_performer(broker):
    # Before: every push of another session sent every keyed viewer back to the performer:
    # 20 pushes cost alice 20 answers per viewer. Now a push without a valid proof asks
    # nothing, and a replay of a session the viewer held before asks nothing either.
    mallory = await nats.connect(broker.url)
    pushes = await counting(mallory, rooms.push_subject("show", "alice"))
    requests = await counting(mallory, rooms.request_subject("show", "alice"))
    await mallory.flush()
    old = await publishing_daemon(broker.url, psk=KEY)
    viewers = [Viewer(broker.url + "/show/alice", KEY) for _ in range(3)]
    new = None
    try:
        for v in viewers:
            await v.frames("alice", 5)
        await stop_daemon(old)
        old_pushes = list(pushes)
        new = await publishing_daemon(broker.url, psk=KEY)
        for v in viewers:
            await v.run_until(
                lambda v=v: v.decoders()["alice"].receiver.session_id == new.session_id, 8, "the new session"
            )
            await v.frames("alice", len(v.applied["alice"]) + 5)
        before = len(requests)
        forged = protocol.encode(calibration(sid=b"mallory!"))
        for _ in range(20):
            await mallory.publish(rooms.push_subject("show", "alice"), forged, headers={rooms.HDR_INDEX: "0"})
            for m in old_pushes:  # the first daemon run's own, proved, push
                await mallory.publish(rooms.push_subject("show", "alice"), m.data, headers=m.headers)
            await mallory.flush()
            await asyncio.sleep(0.05)  # each after the viewers' last answer
        for v in viewers:
            await v.frames("alice", len(v.applied["alice"]) + 15)
        assert old_pushes, "the first run pushed its calibration"
        assert len(requests) - before <= 0
        assert all(v.src.pushes_ignored >= 20 for v in viewers)
    finally:
        await mallory.close()
        for v in viewers:
            v.close()
        if new is not None:
            await stop_daemon(new)


@pytest.mark.parametrize("psk", [None, KEY])
async def test_made_up_performer_names_keep_a_viewer_bounded(broker, psk):
    # Before: each new name got its own state, a request loop that never ended and a console
    # line: 20,000 one-off names took a viewer from 42 to 109 MB and to 7,857 requests
    # a second (scripts/bench_attack.py). Now what is kept and asked for them is bounded.
    a = await publishing_daemon(broker.url, performer="alice", psk=psk)
    mallory = await nats.connect(broker.url)
    requests = await counting(mallory, "facecast.show.q.*")
    await mallory.flush()
    v = Viewer(broker.url + "/show", psk, places=2)
    try:
        await v.frames("alice", 5)
        t0 = time.monotonic()
        pkt = protocol.encode(protocol.FramePacket.from_params(0, 1_000_000, 0, jaw(0.4)))
        for i in range(3000):
            await mallory.publish(rooms.frame_subject("show", f"x{i}"), pkt)
            if i % 300 == 0:
                await mallory.flush()
                v.tick()
        await mallory.flush()
        n = len(v.applied["alice"])
        await v.frames("alice", n + 30, timeout=8)
        elapsed = time.monotonic() - t0
    finally:
        await mallory.close()
        v.close()
        await stop_daemon(a)
    kept = len(v.src._perf)
    asked = [m for m in requests if m.subject != rooms.request_subject("show", "alice")]
    rate, burst = getattr(room_input, "UNPROVED_ASK_RATE", (10.0, 20.0))
    assert kept <= getattr(room_input, "MAX_UNPROVED", 32) + 1, kept
    tries = getattr(room_input, "UNPROVED_TRIES", 3)
    assert len(asked) <= (burst + rate * elapsed) * tries + 5, (len(asked), elapsed)
    lines = [w for w in v.warnings + v.info if "x1" in w or "made-up" in w]
    assert len(lines) <= 3, lines[:5]
    assert sorted(n for n in v.player.names if n) == ["alice"]
