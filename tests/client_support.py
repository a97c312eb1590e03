"""Test support for the animation client: streams with scripted expressions, a fake daemon."""

from __future__ import annotations

import asyncio
import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

import protocol
from protocol import auth
from protocol.connection import Established, Send, ServerSession, SubscribeTo
from protocol.layout import STANDARD_NEUTRAL
from protocol.session import MessageReader, frame_message

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
NEUTRAL = STANDARD_NEUTRAL


def calibration(epoch=0, sid=b"testsid1", t0=1_000_000):
    return protocol.CalibrationPacket.from_neutral(
        sid, epoch, (640, 480), NEUTRAL, tracker="test", tracker_version="1", time_base_us=t0
    )


def neutral_params():
    p = np.zeros((14, 2))
    p[[0, 1, 8, 9]] = np.nan
    return p


def jaw(amount):
    p = neutral_params()
    p[13] = (0, amount)
    p[12] = (0, -0.1 * amount)
    p[10] = (0.1 * amount, 0.2 * amount)
    p[11] = (-0.1 * amount, 0.2 * amount)
    return p


def brows(amount):
    p = neutral_params()
    p[[2, 3, 4, 5, 6, 7], 1] = -amount
    return p


def write_stream(path, segments, fps=30.0, t0=1_000_000, epoch=0, sid=b"testsid1"):
    """A stream file: calibration, then for each (seconds, params[, HeadPose]) segment that
    many frames."""
    with open(path, "wb") as f:
        w = protocol.StreamWriter(f, flush_each=False)
        w.write(protocol.encode(calibration(epoch, sid, t0)), t0)
        i = 0
        for seconds, params, *pose in segments:
            for _ in range(int(round(seconds * fps))):
                t = t0 + round(i / fps * 1e6)
                pkt = protocol.FramePacket.from_params(
                    i, t, epoch, params, head_pose=pose[0] if pose else None
                )
                w.write(protocol.encode(pkt), t)
                i += 1
    return i


def run_client(*args, timeout=120, stdin=None, env=None):
    return subprocess.run(
        [PY, "-m", "animation_client", *map(str, args)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=stdin,
        env=env,
    )


def load_png(path):
    import cv2

    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


def colour_mask(img, rgb, tol=0):
    return (np.abs(img.astype(int) - np.array(rgb[:3])) <= tol).all(axis=2)


def gradient_mask(img, c0, c1, tol=6):
    """Pixels within ``tol`` (per channel) of the colours between ``c0`` and ``c1``: a part
    drawn with a gradient (faces/shapes.py) from one to the other."""
    a, b = np.array(c0[:3], float), np.array(c1[:3], float)
    d = b - a
    x = img[..., :3].astype(float) - a
    t = np.clip((x @ d) / max(float(d @ d), 1e-9), 0.0, 1.0)
    return (np.abs(x - t[..., None] * d) <= tol).all(axis=2)


class FakeDaemon:
    """A minimal tracker daemon on 127.0.0.1, port 0: ``protocol.connection.ServerSession``
    over asyncio streams.

    For each connection: HELLO -> WELCOME (-> AUTH -> AUTH_OK) -> the calibrations
    in ``calibrations`` -> on SUBSCRIBE, sends ``frames(session_index, sid)``
    datagrams over UDP to the subscribed port, paced by ``interval``; then
    keeps the connection open (or closes it when ``close_after_frames``).
    """

    def __init__(
        self, frames, calibrations=None, psk=None, interval=0.004, close_after_frames=False, first_index=0
    ):
        self.frames = frames
        self.first_index = first_index  # WELCOME's frame counter; signed index = it + seq
        self.udp_ports: list[int] = []  # the UDP port each session's frames come from
        self.calibrations = calibrations or (lambda session, sid: [calibration(0, sid)])
        self.psk = psk
        self.interval = interval
        self.close_after_frames = close_after_frames
        self.received = []  # session messages from clients
        self.sessions = 0
        self.sent = 0
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        self._ready.wait(5)

    def _run(self):
        asyncio.set_event_loop(self._loop)
        self._server = self._loop.run_until_complete(asyncio.start_server(self._handle, "127.0.0.1", 0))
        self.port = self._server.sockets[0].getsockname()[1]
        self._ready.set()
        self._loop.run_forever()

    async def _handle(self, reader, writer):
        session = self.sessions
        self.sessions += 1
        sid = os.urandom(8)
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        udp.bind(("127.0.0.1", 0))
        self.udp_ports.append(udp.getsockname()[1])
        server = ServerSession(
            sid,
            os.urandom(16),
            psk=self.psk,
            peer="fake",
            frame_index=lambda: self.first_index,
            udp_port=udp.getsockname()[1],
        )
        mr = MessageReader()
        state = {"key": None, "port": None}

        def apply(actions):
            for a in actions:
                if isinstance(a, Send):
                    writer.write(frame_message(protocol.encode(a.message)))
                elif isinstance(a, Established):
                    state["key"] = a.frame_key
                    for cal in self.calibrations(session, sid):
                        writer.write(frame_message(protocol.encode(cal)))
                elif isinstance(a, SubscribeTo):
                    state["port"] = a.udp_port

        async def serve_until(done):
            while not done():
                chunk = await reader.read(65536)
                if not chunk:
                    raise ConnectionError
                for data in mr.feed(chunk):
                    m = protocol.decode(data)
                    self.received.append(m)  # session messages from clients, for the tests
                    apply(server.receive(m))
                await writer.drain()
                if server.closed:
                    raise ConnectionError

        try:
            await serve_until(lambda: state["port"] is not None)
            key = state["key"]
            for item in self.frames(session, sid):
                if isinstance(item, protocol.CalibrationPacket):
                    writer.write(frame_message(protocol.encode(item)))
                    await writer.drain()
                    continue
                data = (
                    item
                    if isinstance(item, bytes)
                    else (
                        auth.sign_frame(key, self.first_index + item.seq, item)
                        if key
                        else protocol.encode(item)
                    )
                )
                udp.sendto(data, ("127.0.0.1", state["port"]))
                self.sent += 1
                await asyncio.sleep(self.interval)
            if self.close_after_frames:
                return
            await serve_until(lambda: False)
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            udp.close()
            writer.close()

    async def _shutdown(self):
        self._server.close()
        me = asyncio.current_task()
        tasks = [t for t in asyncio.all_tasks() if t is not me]
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        self._loop.stop()

    def close(self):
        asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop)
        self._thread.join(3)


def closed_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class LiveSource:
    """A live client input (animation_client.input.source.Source) that hands over the
    given events on its first poll, then none; ``name`` as a room performer's feed has."""

    live = True

    def __init__(self, events, name: str | None = None):
        self.events = list(events)
        self.name = name

    def poll(self, now):
        ev, self.events = self.events, []
        return ev

    def request_status(self):
        pass

    def rejected(self) -> dict[str, int]:
        return {}

    def close(self):
        pass
