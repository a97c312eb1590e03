"""The viewer page in headless chromium, live: the direct session and a room.

- Direct: ``tracker-server serve --web`` on a real clip (tests/data/smile_clip.avi,
  the green-bead performer breaking into a smile, looped), the page opened from the
  daemon with the key in its link: frames are applied, their tags verified under the
  connection's own key, and the face changes; a link with a wrong key is refused
  with a message on the page.
- Room: a real nats-server with a WebSocket listener and per-user permissions, two
  performers publishing (their shows have run past several 16-bit wraps), the page
  joining with the viewer-only user: both performers appear side by side and play;
  a cut frame and a replayed frame published into the room are refused with a
  visible message while the faces go on; a page with another key places nobody.
"""

from __future__ import annotations

import asyncio
import base64
import re
import subprocess
import sys
import time

import pytest
import pytest_asyncio
from web_support import ROOT, Browser, NatsWithWebSocket, need_browser, shot_path, stats, wait_for

from protocol import rooms
from tracker_server.daemon.network_only import make_daemon
from tracker_server.daemon.room_publisher import RoomPublisher

KEY = b"the show's pre-shared key"
CLIP = ROOT / "tests" / "data" / "smile_clip.avi"


def _b64(key: bytes) -> str:
    return base64.urlsafe_b64encode(key).decode().rstrip("=")


class ServeProcess:
    """``tracker-server serve --web 127.0.0.1:0`` on the clip, looped; ``url`` is the page's."""

    def __init__(self, tmp_path, psk: bytes | None):
        args = [sys.executable, "-m", "tracker_server", "serve", "--source", f"file:{CLIP}", "--loop"]
        args += [
            "--config",
            str(CLIP.with_suffix(".toml")),
            "--listen",
            "127.0.0.1:0",
            "--web",
            "127.0.0.1:0",
        ]
        if psk is not None:
            key = tmp_path / "show.key"
            key.write_bytes(psk)
            args += ["--psk-file", str(key)]
        self.log = tmp_path / "daemon.log"
        self.p = subprocess.Popen(args, cwd=ROOT, stderr=open(self.log, "w"), stdout=subprocess.DEVNULL)
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            m = re.search(r"viewer page on (http://\S+/)", self.log.read_text())
            if m:
                self.url = m.group(1)
                return
            if self.p.poll() is not None:
                break
            time.sleep(0.1)
        self.stop()
        raise AssertionError("the daemon did not start:\n" + self.log.read_text()[-2000:])

    def stop(self):
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()


@pytest.fixture(scope="module")
def serve(tmp_path_factory):
    need_browser()
    d = ServeProcess(tmp_path_factory.mktemp("serve"), KEY)
    yield d
    d.stop()


async def test_direct_session_on_a_real_clip_plays_signed_frames_and_the_face_changes(serve):
    async with Browser() as b:
        page = await b.page(f"{serve.url}#key={_b64(KEY)}")
        await wait_for(page, "facecast.stats().places[0]?.applied >= 20", 60, "20 frames applied")
        first = (await stats(page))["places"][0]
        await page.screenshot(path=str(shot_path("direct.png")))
        seen = set()
        for _ in range(15):  # the clip loops: a smile, then neutral again
            s = (await stats(page))["places"][0]
            seen.add(tuple(round(x, 2) for x in s["params"] if x is not None))
            await page.wait_for_timeout(100)
        whole = await stats(page)
        last = whole["places"][0]
        assert not page.errors
    assert last["applied"] > first["applied"] and last["accepted"] >= last["applied"]
    assert not {k: v for k, v in last["dropped"].items() if v}, last["dropped"]  # every tag verified
    assert len(seen) > 3, "the face did not change"
    assert "key proved" in whole["state"]


async def test_a_link_with_a_wrong_key_is_refused_with_a_message_on_the_page(serve):
    async with Browser() as b:
        page = await b.page(f"{serve.url}#key={_b64(b'not the key')}")
        await wait_for(page, "facecast.stats().places[0]?.notice", 30, "a notice")
        s = await stats(page)
        text = await page.inner_text("body")
        await page.screenshot(path=str(shot_path("direct_wrong_key.png")))
    assert "wrong key" in s["places"][0]["notice"] and "wrong key" in text
    assert s["places"][0]["applied"] == 0


async def test_the_page_and_stream_refuse_another_sites_page(serve):
    import websockets

    host = serve.url.split("//", 1)[1].rstrip("/")
    with pytest.raises(websockets.InvalidStatus) as e:
        async with websockets.connect(f"ws://{host}/stream", origin="http://evil.example"):
            pass
    assert e.value.response.status_code == 403


# ------------------------------------------------------------------------------ rooms

PERMISSIONS = """
authorization {
  users: [
    { user: "perf", password: "perf-pass", permissions: {
        publish: ["facecast.show.f.*", "facecast.show.c.*"],
        subscribe: ["facecast.show.q.*", "facecast.show.who", "_INBOX.>"],
        allow_responses: true } },
    { user: "viewer", password: "viewer-pass", permissions: {
        publish: ["facecast.show.q.*", "facecast.show.who"],
        subscribe: ["facecast.show.f.*", "facecast.show.c.*", "_INBOX.>"] } }
  ]
}
"""


async def _performer(server, name, first_index, web=False):
    d = make_daemon(psk=KEY, fps=30.0, extras=True)
    d.next_index = first_index
    d.room = RoomPublisher(
        rooms.parse_server_url(server.url),
        "show",
        name,
        session_id=d.session_id,
        psk=KEY,
        connect_options={"user": "perf", "password": "perf-pass"},
        reconnect_wait=0.1,
    )
    if web:
        d.web_address = ("127.0.0.1", 0)
    await asyncio.to_thread(d.room.start)
    await d.start()
    return d


# The room (a broker and two performers) is shared by the module's room tests, on one loop.
pytestmark = pytest.mark.asyncio(loop_scope="module")


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def room():
    need_browser()
    server = NatsWithWebSocket(PERMISSIONS).start()
    ds = []
    try:
        # Shows that have run a while: past several wraps of the 16-bit sequence number.
        ds.append(await _performer(server, "alice", 5 * 65536 + 1234, web=True))
        ds.append(await _performer(server, "bob", 3 * 65536 + 77))
        yield server, ds
    finally:
        for d in ds:
            await d.close()
            await asyncio.to_thread(d.room.close)
        server.close()


def _room_link(server, d, key=KEY) -> str:
    host, port = d.web_address
    return f"http://{host}:{port}/#broker={server.ws_url}&room=show&user=viewer&password=viewer-pass&key={_b64(key)}"


async def test_a_room_through_the_brokers_websocket_plays_two_performers_side_by_side(room):
    server, (alice, bob) = room
    async with Browser() as b:
        page = await b.page(_room_link(server, alice))
        await wait_for(
            page,
            "facecast.stats().places.length === 2 && facecast.stats().places.every(p => p.applied >= 15)",
            30,
            "both performers playing",
        )
        await page.wait_for_timeout(300)
        await page.screenshot(path=str(shot_path("room.png")))
        s = await stats(page)
        assert not page.errors
    names = sorted(p["name"] for p in s["places"])
    assert names == ["alice", "bob"]
    for p in s["places"]:
        assert p["index"] > 3 * 65536  # the late joiner's indices are the daemons' 64-bit ones
        assert not {k: v for k, v in p["dropped"].items() if v}, p


async def test_a_cut_frame_and_a_replayed_frame_in_the_room_are_refused_visibly_and_the_face_goes_on(room):
    import nats

    server, (alice, _) = room
    nc = await nats.connect(server.url, user="perf", password="perf-pass")
    got: list[bytes] = []
    tap = await nats.connect(server.url, user="viewer", password="viewer-pass")

    async def keep(msg):
        got.append(msg.data)

    await tap.subscribe(rooms.frame_subject("show", "alice"), cb=keep)
    try:
        async with Browser() as b:
            page = await b.page(_room_link(server, alice))
            await wait_for(
                page, "facecast.stats().places.some(p => p.name === 'alice' && p.applied >= 10)", 30
            )
            subject = rooms.frame_subject("show", "alice")
            await nc.publish(subject, got[-1][:27])  # a frame cut short
            await nc.flush()
            await wait_for(
                page, "facecast.notices.some(n => n.reason === 'truncated')", 10, "the cut frame refused"
            )
            await nc.publish(subject, got[-1])  # a frame the page has already played
            await nc.flush()
            await wait_for(
                page, "facecast.notices.some(n => n.reason === 'replay')", 10, "the replay refused"
            )
            shown = await page.inner_text("body")
            before = [p for p in (await stats(page))["places"] if p["name"] == "alice"][0]["applied"]
            await page.screenshot(path=str(shot_path("room_refusals.png")))
            await page.wait_for_timeout(500)
            after = [p for p in (await stats(page))["places"] if p["name"] == "alice"][0]
    finally:
        await nc.close()
        await tap.close()
    assert "replay" in shown  # the newest refusal is on the page, under the face
    assert after["applied"] > before  # still playing
    assert after["dropped"].get("truncated") == 1 and after["dropped"].get("replay") == 1


async def test_a_page_with_another_key_places_no_performer_and_says_why(room):
    server, (alice, _) = room
    async with Browser() as b:
        page = await b.page(_room_link(server, alice, key=b"another key"))
        await wait_for(page, "/calibration refused/.test(facecast.lines.map(l => l[1]).join(' '))", 20)
        s = await stats(page)
    assert s["places"] == []
    assert "proof" in s["state"]
