"""``serve --web``: the page files and the WebSocket stream, from a Python client.

The stream is a facecast session over a WebSocket: the same handshake and key proof,
the connection's own frame key, the same limits as TCP clients; frames are dropped,
never queued, for a viewer that is behind. Only the daemon's own page may open it.
"""

from __future__ import annotations

import asyncio
import os
import urllib.request

import pytest
import websockets
from daemon_support import make_daemon

import protocol
from protocol.connection import ClientSession, Failed, Ready
from tracker_server.daemon import web_server
from tracker_server.daemon.web_server import WebConnection, WebFiles, host_allowed

KEY = b"web key"


@pytest.fixture
def page_dir(tmp_path):
    (tmp_path / "index.html").write_text("<!doctype html><title>facecast</title>")
    (tmp_path / "app.js").write_text("console.log(1)")
    (tmp_path / "secret.key").write_text("not served: not a page file")
    return tmp_path


async def _daemon(page_dir, psk=KEY, **kw):
    d = make_daemon(psk=psk, **kw)
    d.web_address = ("127.0.0.1", 0)
    d._web_files = WebFiles(page_dir)
    await d.start()
    return d


def _get(url):
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


class WsClient:
    """The page's session, from Python: ClientSession's messages, one per WebSocket message."""

    def __init__(self, ws, psk):
        self.ws, self.session = ws, ClientSession(os.urandom(16), psk=psk)
        self.receiver = protocol.FrameReceiver(psk)
        self.frames: list = []

    async def handshake(self) -> Ready | Failed:
        self.session.start()
        await self._flush()
        while True:
            data = await asyncio.wait_for(self.ws.recv(), 5)
            for ev in self.session.receive_data(protocol.frame_message(data)):
                if isinstance(ev, (Ready, Failed)):
                    await self._flush()
                    return ev
            await self._flush()

    async def _flush(self):
        out = self.session.data_to_send()
        reader = protocol.MessageReader()
        for msg in reader.feed(out):
            await self.ws.send(msg)

    async def frames_until(self, n):
        while len(self.frames) < n:
            data = await asyncio.wait_for(self.ws.recv(), 5)
            if data[2] == 0x02:
                self.receiver.set_calibration(protocol.decode(data))
            elif data[2] == 0x01:
                self.frames.append(self.receiver.receive(data))


async def test_the_page_is_served_with_its_policy_and_nothing_else_is(page_dir):
    d = await _daemon(page_dir)
    try:
        base = f"http://127.0.0.1:{d.web_address[1]}"
        status, headers, body = await asyncio.to_thread(_get, base + "/")
        assert status == 200 and body.startswith(b"<!doctype html>")
        assert "default-src 'self'" in headers["Content-Security-Policy"]
        assert headers["X-Content-Type-Options"] == "nosniff"
        assert (await asyncio.to_thread(_get, base + "/app.js"))[1]["Content-Type"].startswith(
            "text/javascript"
        )
        for path in ("/secret.key", "/../pyproject.toml", "/stream.html", "/%2e%2e/x"):
            assert (await asyncio.to_thread(_get, base + path))[0] == 404, path
        assert d.fan_out.connections == set()  # page requests are not clients
    finally:
        await d.close()


async def test_a_keyed_session_over_the_websocket_gets_frames_signed_with_its_own_key(page_dir):
    d = await _daemon(page_dir)
    try:
        url = f"ws://127.0.0.1:{d.web_address[1]}/stream"
        async with websockets.connect(url) as a, websockets.connect(url) as b:
            ca, cb = WsClient(a, KEY), WsClient(b, KEY)
            ra, rb = await ca.handshake(), await cb.handshake()
            assert isinstance(ra, Ready) and isinstance(rb, Ready) and ra.frame_key != rb.frame_key
            for c, r in ((ca, ra), (cb, rb)):
                c.receiver.set_session(r.session_id, key=r.frame_key, first_index=r.first_index)
                c.session.subscribe(1)
                await c._flush()
            await ca.frames_until(10)
            await cb.frames_until(10)
            assert [f.index for f in ca.frames] == sorted({f.index for f in ca.frames})
            # a frame of one viewer does not verify for the other: keys are per connection
            other = protocol.FrameReceiver(KEY)
            other.set_calibration(cb.receiver.calibration)
            other.set_session(rb.session_id, key=rb.frame_key, first_index=rb.first_index)
            ws_frame = await a.recv()
            while ws_frame[2] != 0x01:
                ws_frame = await a.recv()
            with pytest.raises(protocol.BadTag):
                other.receive(ws_frame)
            st = d.status()
            assert st["web"]["viewers"] == 2 and st["clients"]["subscribed"] == 2
    finally:
        await d.close()


async def test_a_wrong_key_is_refused_as_a_tcp_client_is(page_dir):
    d = await _daemon(page_dir)
    try:
        async with websockets.connect(f"ws://127.0.0.1:{d.web_address[1]}/stream") as ws:
            r = await WsClient(ws, b"wrong").handshake()
        assert isinstance(r, Failed) and r.kind == "auth_failed"
        await asyncio.sleep(0.1)
        assert d.counters["auth_failed"] == 1
    finally:
        await d.close()


async def test_another_sites_page_and_a_rebound_host_name_may_not_open_the_stream(page_dir):
    d = await _daemon(page_dir, psk=None)
    try:
        port = d.web_address[1]
        with pytest.raises(websockets.InvalidStatus) as e:
            async with websockets.connect(f"ws://127.0.0.1:{port}/stream", origin="http://evil.example"):
                pass
        assert e.value.response.status_code == 403
        for host in (f"attacker.example:{port}", None):  # a rebound DNS name; two Host headers
            r, w = await asyncio.open_connection("127.0.0.1", port)
            hosts = f"Host: {host}\r\n" if host else f"Host: 127.0.0.1:{port}\r\nHost: x:{port}\r\n"
            w.write(
                f"GET /stream HTTP/1.1\r\n{hosts}Origin: http://{host or 'x'}\r\nUpgrade: websocket\r\n"
                "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                "Sec-WebSocket-Version: 13\r\n\r\n".encode()
            )
            status = await asyncio.wait_for(r.readline(), 5)
            assert status.startswith(b"HTTP/1.1 403"), status
            w.close()
        async with websockets.connect(
            f"ws://127.0.0.1:{port}/stream", origin=f"http://127.0.0.1:{port}"
        ) as ws:
            assert isinstance(await WsClient(ws, None).handshake(), Ready)
    finally:
        await d.close()
    assert host_allowed("192.168.1.20:8080") and host_allowed("[::1]:8080") and host_allowed("localhost")
    assert not host_allowed("evil.example:8080")


async def test_text_and_garbage_end_the_session_with_an_error_and_a_flood_ends_it(page_dir):
    d = await _daemon(page_dir, psk=None)
    try:
        url = f"ws://127.0.0.1:{d.web_address[1]}/stream"
        async with websockets.connect(url) as ws:
            await ws.send("hello as text")
            err = protocol.decode(await asyncio.wait_for(ws.recv(), 5))
            assert isinstance(err, protocol.Error) and "binary" in err.reason
        async with websockets.connect(url) as ws:
            await ws.send(b"\xfc\x02\x10garbage")
            err = protocol.decode(await asyncio.wait_for(ws.recv(), 5))
            assert isinstance(err, protocol.Error) and err.code == protocol.ErrorCode.BAD_MESSAGE
        async with websockets.connect(url) as ws:
            c = WsClient(ws, None)
            await c.handshake()
            for _ in range(150):
                await ws.send(protocol.encode(protocol.StatusRequest()))
            # The session ends (the ERROR may be lost with the rest when the daemon closes a
            # socket that still holds the flood unread: TCP resets it).
            with pytest.raises(websockets.ConnectionClosed):
                while True:
                    await asyncio.wait_for(ws.recv(), 5)
        await asyncio.sleep(0.1)
        assert d.counters["flooding"] == 1 and d.counters["bad_message"] == 2
    finally:
        await d.close()


class _Transport:
    def __init__(self, queued):
        self.queued, self.written, self.aborted = queued, [], False

    def get_write_buffer_size(self):
        return self.queued

    def is_closing(self):
        return self.aborted

    def write(self, data):
        self.written.append(data)

    def abort(self):
        self.aborted = True


async def test_a_viewer_that_is_behind_gets_frames_dropped_not_queued_then_is_disconnected(
    page_dir, monkeypatch
):
    d = await _daemon(page_dir, psk=None)
    try:
        conn = WebConnection(d, WebFiles(page_dir))
        conn.upgraded = True
        conn.ws.state = conn.ws.state.__class__.OPEN
        conn.transport = _Transport(0)
        assert conn.send_frame(b"\xfc\x02\x01" + bytes(29), 0.0) and conn.transport.written
        conn.transport = t = _Transport(web_server.FRAME_BACKLOG + 1)
        assert not conn.send_frame(b"frame", 1.0) and not t.written  # dropped: not queued
        assert not conn.send_frame(b"frame", 1.0 + web_server.BEHIND_S / 2)
        assert not t.aborted
        conn.send_frame(b"frame", 1.0 + web_server.BEHIND_S + 0.1)  # behind too long
        assert t.aborted and d.counters["slow_reader"] == 1 and conn.frames_dropped == 3
    finally:
        await d.close()


async def test_web_viewers_count_against_max_clients(page_dir):
    d = await _daemon(page_dir, psk=None, max_clients=1)
    try:
        url = f"ws://127.0.0.1:{d.web_address[1]}/stream"
        async with websockets.connect(url) as a:
            assert isinstance(await WsClient(a, None).handshake(), Ready)
            async with websockets.connect(url) as b:
                err = protocol.decode(await asyncio.wait_for(b.recv(), 5))
            assert isinstance(err, protocol.Error) and err.code == protocol.ErrorCode.TOO_MANY_CLIENTS
    finally:
        await d.close()


def test_serve_web_without_a_built_page_is_a_one_line_error(tmp_path):
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "tracker_server", "serve", "--web", "127.0.0.1:0", "--web-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "not built" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = subprocess.run(
        [sys.executable, "-m", "tracker_server", "serve", "--web", "nowhere:80"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "--web" in r.stderr and "Traceback" not in r.stderr


async def test_garbled_requests_never_crash_the_endpoint_and_the_page_is_served_after(page_dir, caplog):
    import random

    rnd = random.Random(11)
    good = (
        b"GET /stream HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    d = await _daemon(page_dir, psk=None)
    try:
        port = d.web_address[1]
        for k in range(60):
            m = bytearray(good if k % 3 else b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            for _ in range(rnd.randint(1, 6)):
                m[rnd.randrange(len(m))] = rnd.randrange(256)
            if k % 7 == 0:
                m = bytearray(rnd.randbytes(rnd.randint(1, 300)))
            if k % 11 == 0:  # an upgraded stream followed by garbage frames
                m = bytearray(good) + rnd.randbytes(200)
            r, w = await asyncio.open_connection("127.0.0.1", port)
            w.write(bytes(m))
            try:
                await asyncio.wait_for(r.read(4096), 1.2)
            except (TimeoutError, ConnectionError):
                pass
            w.close()
        status, _, body = await asyncio.to_thread(_get, f"http://127.0.0.1:{port}/")
        assert status == 200 and body.startswith(b"<!doctype")
        assert d.state not in ("closed", "shutting down")
        assert not [r for r in caplog.records if r.levelno >= 40], "an exception escaped a connection"
    finally:
        await d.close()
