"""Rooms from the command lines (one-line errors, a room of two performers on screen) and the
sans-I/O room rules: URLs, credentials, calibration proofs, the late-join receiver, and
hostile calibration messages (fuzzed)."""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import cv2
import pytest
from client_support import calibration, jaw
from hypothesis import given, settings
from hypothesis import strategies as st
from nats_support import NatsServer
from room_support import publishing_daemon, stop_daemon

import protocol
from protocol import rooms
from protocol.auth import derive_stream_key, sign_frame
from protocol.frame import SEQ_MOD

BIN = Path(sys.executable).parent
KEY = b"room key"


def closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def run(*argv, timeout=30):
    return subprocess.run(
        [str(BIN / argv[0]), *argv[1:]],
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )


def one_line_error(r, *words):
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    for w in words:
        assert w in last, (w, r.stderr)
    return last


# ---------------------------------------------------------------------------- command lines


@pytest.mark.slow
def test_an_unreachable_broker_is_one_line_for_the_viewer_and_the_daemon(tmp_path):
    port = closed_port()
    r = run("animation-client", "--connect", f"nats://127.0.0.1:{port}/show", "--no-window")
    one_line_error(r, f"cannot connect to nats://127.0.0.1:{port}/show", "connection refused", "--wait")
    r = run(
        "tracker-server",
        "serve",
        "--listen",
        "127.0.0.1:0",
        "--publish",
        f"nats://127.0.0.1:{port}",
        "--room",
        "show",
        "--record",
        str(tmp_path / "x.stream"),
    )
    one_line_error(r, f"cannot publish to nats://127.0.0.1:{port}", "connection refused")
    assert not (tmp_path / "x.stream").exists()  # nothing started, nothing written


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--room", "show"], ["--room needs --publish"]),
        (["--publish", "nats://127.0.0.1:4222"], ["--publish needs --room NAME"]),
        (["--publish", "http://127.0.0.1:4222", "--room", "show"], ["scheme must be nats://"]),
        (["--publish", "nats://127.0.0.1:4222/show", "--room", "show"], ["has no path"]),
        (["--publish", "nats://127.0.0.1:4222", "--room", "a.b"], ["room name 'a.b'"]),
        (["--publish", "nats://127.0.0.1:4222", "--room", "s", "--performer", "*"], ["performer name '*'"]),
        (
            ["--publish", "nats://127.0.0.1:4222", "--room", "s", "--nats-token-file", "/nonexistent"],
            ["--nats-token-file /nonexistent: cannot read it"],
        ),
        (
            ["--publish", "nats://u:p@127.0.0.1:4222", "--room", "s", "--nats-nkey", "/etc/hostname"],
            ["the URL names a user and --nats-nkey"],
        ),
    ],
)
def test_bad_publish_options_are_one_line_errors(argv, words):
    from tracker_server.cli import UserError
    from tracker_server.cli import serve as serve_command

    parser = argparse.ArgumentParser()
    serve_command.add_arguments(parser)
    # Checked before any source, pipeline or socket is opened.
    with pytest.raises(UserError) as e:
        serve_command.run(parser.parse_args(["--listen", "127.0.0.1:0", *argv]))
    assert "\n" not in str(e.value)
    for w in words:
        assert w in str(e.value)


@pytest.mark.parametrize(
    "url, words",
    [
        ("nats://127.0.0.1:4222", ["name the room"]),
        ("nats://127.0.0.1:4222/a/b/c", ["name the room"]),
        ("nats://127.0.0.1:99999/show", ["not a NATS URL"]),
        ("ws://127.0.0.1/show", ["scheme must be nats://"]),
        ("nats://127.0.0.1/sh ow", ["room name"]),
    ],
)
def test_bad_room_urls_are_refused_by_the_viewer(url, words, capsys):
    from animation_client.cli import main

    with pytest.raises(SystemExit) as e:
        main(["--connect", url, "--no-window"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "Traceback" not in err
    for w in words:
        assert w in err.strip().splitlines()[-1], err


@pytest.mark.slow
def test_wrong_broker_credentials_are_one_line_for_the_viewer_and_the_daemon(tmp_path):
    (tmp_path / "pw").write_text("wrong\n")
    with NatsServer(conf='authorization { users: [ { user: "u", password: "right" } ] }').start() as s:
        r = run(
            "animation-client",
            "--connect",
            f"{s.url}/show/alice",
            "--no-window",
            "--nats-user",
            "u",
            "--nats-password-file",
            str(tmp_path / "pw"),
        )
        one_line_error(r, "refused the credentials", "Authorization Violation")
        r = run(
            "tracker-server",
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--publish",
            s.url,
            "--room",
            "show",
            "--nats-user",
            "u",
            "--nats-password-file",
            str(tmp_path / "pw"),
        )
        one_line_error(r, "cannot publish", "refused the credentials")


@pytest.mark.asyncio
async def test_a_room_of_two_performers_plays_side_by_side_in_the_client(tmp_path):
    with NatsServer().start() as srv:
        a = await publishing_daemon(srv.url, performer="alice", psk=KEY)
        b = await publishing_daemon(srv.url, performer="bob", psk=KEY)
        (tmp_path / "key").write_bytes(KEY)
        try:
            proc = await asyncio.create_subprocess_exec(
                str(BIN / "animation-client"),
                "--connect",
                f"{srv.url}/show",
                "--psk-file",
                str(tmp_path / "key"),
                "--headless",
                "--size",
                "96",
                "--grid",
                "10",
                "--frames",
                "45",
                "--screenshot-dir",
                str(tmp_path / "shots"),
                "--screenshot-every",
                "44",
                "--dump-jsonl",
                str(tmp_path / "dump.jsonl"),
                stdin=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
            _, err = await asyncio.wait_for(proc.communicate(), 60)
        finally:
            await stop_daemon(a)
            await stop_daemon(b)
    err = err.decode()
    assert proc.returncode == 0, err
    assert "performer alice in place 1" in err and "performer bob in place 2" in err
    shot = cv2.imread(str(tmp_path / "shots" / "frame_00044.png"))
    assert shot.shape[:2] == (96, 96 * 4)  # cartoon + morph for each of the two performers
    lines = [json.loads(x) for x in (tmp_path / "dump.jsonl").read_text().splitlines()]
    by = {n: [x["seq"] for x in lines if x["performer"] == n] for n in ("alice", "bob")}
    assert all(len(v) >= 10 and v == sorted(v) for v in by.values()), {k: len(v) for k, v in by.items()}
    assert "alice: applied" in err and "bob: applied" in err and "rejected 0" in err


def test_vmc_output_from_a_whole_room_asks_for_a_performer():
    r = run(
        "animation-client",
        "--connect",
        "nats://127.0.0.1:4222/show",
        "--no-window",
        "--vmc-out",
        "127.0.0.1:39539",
    )
    one_line_error(r, "--vmc-out drives one avatar", "/show/PERFORMER")


# ---------------------------------------------------------------------------- sans-I/O rules


def test_room_urls_parse_to_broker_room_and_performer():
    u = rooms.parse_room_url("nats://viewer:pa%40ss@10.0.0.5:4333/show/alice")
    assert (u.host, u.port, u.room, u.performer, u.user, u.password) == (
        "10.0.0.5",
        4333,
        "show",
        "alice",
        "viewer",
        "pa@ss",
    )
    assert u.server == "nats://10.0.0.5:4333" and "pa@ss" not in str(u)
    assert rooms.parse_room_url("tls://broker/show").port == 4222
    assert rooms.parse_room_url("nats://[::1]:5000/r").server == "nats://[::1]:5000"
    with pytest.raises(rooms.RoomError, match=r"\*\*\*"):  # a password is never echoed
        rooms.parse_room_url("ftp://u:topsecret@h/show")


def test_subjects_name_the_room_and_performer():
    assert rooms.frame_subject("show", "alice") == "facecast.show.f.alice"
    assert rooms.performer_of("facecast.show.f.alice") == "alice"
    assert rooms.performer_of("facecast.show.c.bob") == "bob"
    for bad in ("facecast.show.q.alice", "facecast.show.f", "x.show.f.alice", "facecast.s.f.a.b"):
        assert rooms.performer_of(bad) is None


def ns(**kw):
    base = dict(
        nats_user=None, nats_password_file=None, nats_token_file=None, nats_creds=None, nats_nkey=None
    )
    base.update(kw)
    return argparse.Namespace(**base)


def credentials_of(url, flags):
    """The ``nats.connect`` options of the credential flags, their files read."""
    from facecast_common.cli import nats_credentials_of

    return rooms.connect_options(url, nats_credentials_of(url, flags))


def test_credentials_come_from_files_and_one_kind_at_a_time(tmp_path):
    url = rooms.parse_server_url("nats://127.0.0.1:4222")
    (tmp_path / "pw").write_text("s3cret\n")
    (tmp_path / "tok").write_text("abc\n")
    (tmp_path / "empty").write_text("\n")
    (tmp_path / "seed").write_text("SUAGMJH5XLGZKQQWAWKRZJIGMOU4HPFUYLXJMXOO5NLFEO2OOQJ5LPRDPM\n")
    (tmp_path / "creds").write_text(
        "-----BEGIN NATS USER JWT-----\nx\n------END NATS USER JWT------\n"
        "-----BEGIN USER NKEY SEED-----\ny\n------END USER NKEY SEED------\n"
    )
    assert credentials_of(url, ns()) == {}
    assert credentials_of(url, ns(nats_user="v", nats_password_file=str(tmp_path / "pw"))) == {
        "user": "v",
        "password": "s3cret",
    }
    assert credentials_of(url, ns(nats_token_file=str(tmp_path / "tok"))) == {"token": "abc"}
    assert credentials_of(url, ns(nats_nkey=str(tmp_path / "seed")))["nkeys_seed_str"].startswith("SU")
    assert credentials_of(url, ns(nats_creds=str(tmp_path / "creds"))) == {
        "user_credentials": str(tmp_path / "creds")
    }
    tok = rooms.parse_server_url("nats://tok@h")
    assert credentials_of(tok, ns()) == {"token": "tok"}
    for kw, msg in [
        (dict(nats_user="v"), "go together"),
        (dict(nats_token_file=str(tmp_path / "empty")), "empty"),
        (dict(nats_token_file=str(tmp_path / "tok"), nats_nkey=str(tmp_path / "seed")), "exclude each other"),
        (dict(nats_nkey=str(tmp_path / "tok")), "not a user nkey seed"),
        (dict(nats_creds=str(tmp_path / "tok")), "not a NATS credentials file"),
        (dict(nats_creds=str(tmp_path)), "cannot read it"),
    ]:
        with pytest.raises(rooms.RoomError, match=msg):
            credentials_of(url, ns(**kw))


def room_key(sid, room="show", performer="alice", psk=KEY):
    return rooms.derive_room_key(derive_stream_key(psk, sid), room, performer)


def test_a_calibration_proof_binds_the_key_room_performer_nonce_index_and_packet():
    cal = protocol.encode(calibration(sid=b"sessionA"))
    key = room_key(b"sessionA")
    nonce = os.urandom(16)
    h = rooms.calibration_headers(key, nonce, 70000, cal)
    rooms.check_proof(key, nonce, rooms.read_index(h), cal, h)
    for args in [
        (room_key(b"sessionA", psk=b"other"), nonce, 70000, cal),  # key
        (room_key(b"sessionA", performer="bob"), nonce, 70000, cal),  # relayed as another performer
        (room_key(b"sessionA", room="other"), nonce, 70000, cal),  # relayed into another room
        (derive_stream_key(KEY, b"sessionA"), nonce, 70000, cal),  # the stream key (v1 proofs)
        (key, os.urandom(16), 70000, cal),  # a stale reply
        (key, nonce, 70001, cal),  # the index
        (key, nonce, 70000, cal[:-1] + bytes([cal[-1] ^ 1])),
    ]:  # the packet
        with pytest.raises(rooms.BadProof):
            rooms.check_proof(*args, h)
    with pytest.raises(rooms.BadProof):
        rooms.read_index({rooms.HDR_INDEX: "-1"})


def test_the_room_receiver_starts_at_the_announced_index_and_refuses_older_frames():
    sid = b"sessionB"
    key = derive_stream_key(KEY, sid)
    start = 5 * SEQ_MOD + 123
    r = rooms.RoomReceiver(KEY)
    r.expect(sid, start)
    r.set_calibration(calibration(sid=sid))
    pkt = protocol.FramePacket.from_params(0, 1_000_000, 0, jaw(0.3))
    acc = r.receive(sign_frame(key, start, pkt))
    assert acc.index == start and acc.lost == 0
    for older in (start - 1, start - 300):  # replayed by a broker from earlier in the show
        with pytest.raises(protocol.ProtocolError):
            r.receive(sign_frame(key, older, pkt))
    # A plain FrameReceiver would have taken the 16-bit number for the whole index.
    with pytest.raises(protocol.BadTag):
        plain = protocol.FrameReceiver(KEY)
        plain.set_calibration(calibration(sid=sid))
        plain.receive(sign_frame(key, start + 1, pkt))


@pytest.fixture(scope="module")
def dead_room():
    """A RoomSource whose broker is not there: its message handlers can still be driven."""
    from animation_client.input.room import RoomSource

    src = RoomSource(rooms.parse_room_url(f"nats://127.0.0.1:{closed_port()}/show/alice"), KEY)
    src._thread.join(5)
    yield src
    src.close()


@settings(max_examples=200, deadline=None)
@given(
    data=st.binary(max_size=300),
    index=st.text(max_size=24),
    proof=st.text(max_size=70),
    nonce=st.sampled_from([b"", os.urandom(16)]),
)
def test_hostile_calibration_messages_are_refused_without_an_exception(dead_room, data, index, proof, nonce):
    from animation_client.input.room import _Performer

    p = _Performer("alice")
    ok = dead_room._accept(p, data, {rooms.HDR_INDEX: index, rooms.HDR_PROOF: proof}, nonce)
    assert ok is False and not p.ready


def test_a_proved_calibration_with_junk_around_it_is_still_checked(dead_room):
    from animation_client.input.room import _Performer

    cal = protocol.encode(calibration(sid=b"sessionC"))
    key = room_key(b"sessionC")
    nonce = os.urandom(16)
    good = rooms.calibration_headers(key, nonce, 42, cal)
    p = _Performer("alice")
    assert dead_room._accept(p, cal, dict(good, **{rooms.HDR_INDEX: "43"}), nonce) is False
    assert dead_room._accept(p, cal + b"\0", good, nonce) is False
    assert dead_room._accept(p, cal, good, nonce) is True and p.ready and p.index_seen == 42
    # A push (no nonce) of another session is never taken on its own word.
    other = protocol.encode(calibration(sid=b"sessionD"))
    h = rooms.calibration_headers(room_key(b"sessionD"), b"", 50, other)
    assert dead_room._accept(p, other, h, b"") is False and p.session_id == b"sessionC"


@pytest.mark.asyncio
@pytest.mark.slow
async def test_serve_publish_and_a_waiting_viewer_as_real_processes(tmp_path):
    """The real tracker on the synthetic performer publishes; a viewer started before the
    broker existed (--wait) finds it, plays signed frames, and the daemon's status says so."""
    import signal
    import time

    from daemon_support import TestClient

    (tmp_path / "key").write_text("show key\n")
    dump = tmp_path / "dump.jsonl"
    port = closed_port()
    viewer = await asyncio.create_subprocess_exec(
        str(BIN / "animation-client"),
        "--connect",
        f"nats://127.0.0.1:{port}/show/alice",
        "--psk-file",
        str(tmp_path / "key"),
        "--wait",
        "--no-window",
        "--dump-jsonl",
        str(dump),
        stdin=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    said = []
    serve = None
    try:
        while not any("reconnecting in" in x for x in said):  # no broker yet: it retries
            said.append((await asyncio.wait_for(viewer.stderr.readline(), 30)).decode())
            assert said[-1], "the viewer ended: " + "".join(said)
        with NatsServer(port=port).start():
            serve = await asyncio.create_subprocess_exec(
                str(BIN / "tracker-server"),
                "serve",
                "--source",
                "synthetic:calm",
                "--listen",
                "127.0.0.1:0",
                "--psk-file",
                str(tmp_path / "key"),
                "--publish",
                f"nats://127.0.0.1:{port}",
                "--room",
                "show",
                "--performer",
                "alice",
                stdin=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
            while True:
                line = (await asyncio.wait_for(serve.stderr.readline(), 60)).decode()
                assert line, "serve ended before listening"
                if "listening on" in line:
                    tcp_port = int(line.rsplit(":", 1)[1])
                    break
            deadline = time.monotonic() + 60
            # past the performer's 2 s neutral start, whose parameters are exactly zero
            while not dump.exists() or len(dump.read_text().splitlines()) < 100:
                assert time.monotonic() < deadline, "the viewer played fewer than 100 frames"
                await asyncio.sleep(0.1)
            c = await TestClient(b"show key").connect(("127.0.0.1", tcp_port))
            await c.handshake()
            status = await c.request_status()
            await c.close()
            viewer.send_signal(signal.SIGINT)
            _, err = await asyncio.wait_for(viewer.communicate(), 20)
            serve.send_signal(signal.SIGTERM)
            _, serve_err = await asyncio.wait_for(serve.communicate(), 20)
    finally:
        for p in (viewer, serve):
            if p is not None and p.returncode is None:
                p.kill()
    err = "".join(said) + err.decode()
    assert viewer.returncode == 0, err
    assert f"connected to nats://127.0.0.1:{port}/show/alice" in err and "rejected 0" in err
    lines = [json.loads(x) for x in dump.read_text().splitlines()]
    assert len({json.dumps(x["params"]) for x in lines}) > 5  # the performer moves
    room = status["room"]
    assert room["connected"] and room["room"] == "show" and room["performer"] == "alice"
    assert room["published"] >= 30 and room["requests"] >= 1
    assert serve.returncode == 0 and "room publisher closed" in serve_err.decode()


def test_a_room_too_wide_to_render_is_refused_before_a_window_opens():
    with NatsServer().start() as srv:
        r = run(
            "animation-client",
            "--connect",
            f"{srv.url}/show",
            "--headless",
            "--performers",
            "40",
            "--size",
            "512",
        )
    one_line_error(r, "40 performers x 2 faces x 512 px", "--size")


def test_the_room_golden_vectors_are_what_the_code_computes_and_what_the_docs_say():
    import hashlib
    import hmac
    import json
    from pathlib import Path

    from protocol.vectors import room_cases

    golden = json.loads((Path(__file__).parent / "golden" / "room_vectors.json").read_text())
    assert golden == room_cases()
    # docs/rooms.md, by hand: room key, then the proof under it
    stream = bytes.fromhex(golden["stream_key"])
    rk = hmac.new(stream, b"facecast v2 room key\0" + b"\x04show" + b"\x05alice", hashlib.sha256).digest()
    assert rk.hex() == golden["room_key_show_alice"] != golden["room_key_show_bob"]
    nonce, cal = bytes.fromhex(golden["reply_nonce"]), bytes.fromhex(golden["calibration"])
    msg = b"facecast v2 room calibration\0" + bytes([16]) + nonce + (70_000).to_bytes(8, "big") + cal
    assert hmac.new(rk, msg, hashlib.sha256).hexdigest() == golden["reply_proof_index_70000"]


@settings(max_examples=300, deadline=None)
@given(
    st.one_of(st.text(max_size=80), st.sampled_from(["_INBOX.abc", "_INBOX.a.b-c_d", "_INBOX.", "_INBOX..x"]))
)
def test_only_inboxes_are_reply_subjects(subject):
    ok = rooms.is_inbox(subject)
    if ok:
        assert subject.startswith("_INBOX.") and not subject.startswith("facecast.")
        assert not any(c in subject for c in " *>\t\r\n") and ".." not in subject


class _Msg:
    def __init__(self, subject, data=b"", headers=None, reply=""):
        self.subject, self.data, self.headers, self.reply = subject, data, headers, reply


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["f", "c"]),
            st.text(alphabet="abcxyz-_", min_size=1, max_size=6),
            st.binary(max_size=80),
            st.dictionaries(st.sampled_from([rooms.HDR_INDEX, rooms.HDR_PROOF, "x"]), st.text(max_size=70)),
        ),
        max_size=120,
    )
)
def test_any_stream_of_room_messages_leaves_a_viewer_bounded(dead_room, messages):
    import asyncio

    from animation_client.input import room as room_input

    async def drive():
        for kind, name, data, headers in messages:
            subject = f"facecast.show.{kind}.{name}"
            await (dead_room._on_frame if kind == "f" else dead_room._on_push)(_Msg(subject, data, headers))

    asyncio.run(drive())
    unproved = [p for p in dead_room._perf.values() if not p.announced]
    assert len(unproved) <= room_input.MAX_UNPROVED
    assert len(dead_room._perf) <= room_input.MAX_UNPROVED + room_input.MAX_PERFORMERS
    assert not any(p.ready for p in dead_room._perf.values())  # nothing proved without the key


def test_the_responder_refuses_subjects_that_are_not_inboxes_and_keeps_its_rate():
    from tracker_server.daemon.room_publisher import REPLY_BURST, RoomPublisher

    pub = RoomPublisher(
        rooms.parse_server_url("nats://127.0.0.1:4222"), "show", "alice", session_id=b"sessionE", psk=KEY
    )
    pub._nc = object()  # a connection, as far as the check is concerned
    for bad in ("", "facecast.show.c.bob", "facecast.show.f.alice", "_INBOX.*", "_INBOX.>", "x.y"):
        assert not pub._may_answer(_Msg("facecast.show.q.alice", reply=bad))
    answered = sum(pub._may_answer(_Msg("facecast.show.q.alice", reply=f"_INBOX.v{i}")) for i in range(500))
    assert REPLY_BURST <= answered <= REPLY_BURST + 5
    assert pub.requests_refused == 5 + 500 - answered  # no reply subject at all: nothing to refuse
    pub._loop.close()
