"""Room and VTube Studio cases of scripts/bench_attack.py (figures only; behaviour is asserted in
tests/test_rooms_attacks.py and tests/test_interop_vts.py).

``names``: a viewer of a whole room while a member publishes one frame under each of
20,000 made-up performer names; its memory and the calibration requests it sends.
``relay``: a member without the key relays a keyed performer under other names; what the
viewer's places show. ``vts``: the real tracker on the synthetic performer, at 30 frames/s,
in the process that runs the VTube Studio output, while the VTS server (another process)
answers normally and then floods it.
"""

from __future__ import annotations

import asyncio
import json
import multiprocessing
import os
import threading
import time

import numpy as np


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


# ----------------------------------------------------------------------------- rooms


async def _names(n_names: int, settle: float) -> dict:
    import nats

    from animation_client.input.room import RoomSource
    from facecast_devtools.nats_server import NatsServer
    from protocol import FramePacket, encode, rooms
    from tracker_server.synthetic.expressions import channels_to_params

    srv = NatsServer().start()
    try:
        src = RoomSource(rooms.parse_room_url(srv.url + "/show"), None, reconnect_wait=0.1)
        await asyncio.sleep(1.0)
        mon = await nats.connect(srv.url)
        requests: list[float] = []

        async def count(msg):
            requests.append(time.monotonic())

        await mon.subscribe("facecast.show.q.*", cb=count)
        await mon.flush()
        base = rss_mb()
        pkt = encode(FramePacket.from_params(0, 1_000_000, 0, channels_to_params({"jaw": 0.4})))
        t0 = time.monotonic()
        for i in range(n_names):
            await mon.publish(rooms.frame_subject("show", f"p{i}"), pkt)
            if i % 500 == 0:
                await mon.flush()
        await mon.flush()
        sent = time.monotonic() - t0
        await asyncio.sleep(settle)
        t1 = time.monotonic()
        late = [t for t in requests if t >= t1 - 2.0]
        out = {
            "names": n_names,
            "publish_s": sent,
            "rss_base_mb": base,
            "rss_after_mb": rss_mb(),
            "state_kept": len(getattr(src, "_perf", {})),
            "requests_total": len(requests),
            "requests_per_s_peak": max(
                (sum(1 for u in requests if t <= u < t + 1.0) for t in requests), default=0
            ),
            "requests_per_s_last_2s": len(late) / 2.0,
        }
        await mon.close()
        src.close()
        return out
    finally:
        srv.close()


async def _relay(places: int) -> dict:
    import nats

    from animation_client.input.room import RoomSource
    from facecast_devtools.nats_server import NatsServer
    from protocol import rooms
    from tracker_server.daemon.network_only import make_daemon
    from tracker_server.daemon.room_publisher import RoomPublisher

    key = b"the show's pre-shared key"
    srv = NatsServer().start()
    daemons = []
    try:

        async def perform(name):
            d = make_daemon(psk=key)
            d.room = RoomPublisher(
                rooms.parse_server_url(srv.url), "show", name, session_id=d.session_id, psk=key
            )
            await asyncio.to_thread(d.room.start)
            await d.start()
            daemons.append(d)

        await perform("alice")
        relay = await nats.connect(srv.url)
        fakes = ["mallory", "eve"]

        async def frames(msg):
            for n in fakes:
                await relay.publish(rooms.frame_subject("show", n), msg.data)

        async def ask(msg):
            try:
                r = await relay.request(rooms.request_subject("show", "alice"), msg.data, timeout=1.0)
            except Exception:
                return
            await relay.publish(msg.reply, r.data, headers=r.headers)

        async def roll(msg):
            for n in fakes:
                await relay.publish(msg.reply, n.encode())

        await relay.subscribe(rooms.frame_subject("show", "alice"), cb=frames)
        for n in fakes:
            await relay.subscribe(rooms.request_subject("show", n), cb=ask)
        await relay.subscribe(rooms.roll_subject("show"), cb=roll)
        await relay.flush()
        src = RoomSource(rooms.parse_room_url(srv.url + "/show"), key, reconnect_wait=0.1)
        placed: list[str] = []
        deadline = time.monotonic() + 3.0
        late_bob = False
        while time.monotonic() < deadline:
            while not src.new_performers.empty():
                name = src.new_performers.get()
                if len(placed) < places:
                    placed.append(name)
            if time.monotonic() > deadline - 2.0 and not late_bob:
                late_bob = True
                await perform("bob")
            await asyncio.sleep(0.02)
        shown = {"places": placed, "bob_placed": "bob" in placed}
        await relay.close()
        src.close()
        return shown
    finally:
        for d in daemons:
            await d.close()
            await asyncio.to_thread(d.room.close)
        srv.close()


# ----------------------------------------------------------------------------- VTube Studio


def _vts_server(port_q, mode_ev, stop_ev) -> None:
    """A VTS API stand-in in its own process: answers as VTS does; once ``mode_ev`` is set,
    floods every connection with large messages as fast as it can."""
    from websockets.asyncio.server import serve

    # costly to parse: just under the 1 MiB the plugin used to accept, as 300,000 small numbers
    big = json.dumps(
        {"apiName": "VTubeStudioPublicAPI", "messageType": "Event", "data": {"x": [0] * 330_000}}
    )

    async def handler(ws):
        async def flood():
            while True:
                if mode_ev.is_set():
                    await ws.send(big)
                else:
                    await asyncio.sleep(0.05)

        task = asyncio.ensure_future(flood())
        try:
            async for text in ws:
                req = json.loads(text)
                kind = req["messageType"]
                answer = {
                    "AuthenticationTokenRequest": (
                        "AuthenticationTokenResponse",
                        {"authenticationToken": "t"},
                    ),
                    "AuthenticationRequest": ("AuthenticationResponse", {"authenticated": True}),
                }.get(kind, ("InjectParameterDataResponse", {}))
                await ws.send(
                    json.dumps(
                        {
                            "apiName": "VTubeStudioPublicAPI",
                            "apiVersion": "1.0",
                            "requestID": req["requestID"],
                            "messageType": answer[0],
                            "data": answer[1],
                        }
                    )
                )
        except Exception:
            pass
        finally:
            task.cancel()

    async def main():
        async with serve(handler, "127.0.0.1", 0, compression=None, max_size=None) as s:
            port_q.put(s.sockets[0].getsockname()[1])
            while not stop_ev.is_set():
                await asyncio.sleep(0.1)

    asyncio.run(main())


def _track_rate(seconds: float, out_offer) -> float:
    """The real tracker on synthetic frames at 30 frames/s (paced); frames/s achieved."""
    from interop.outputs import OutputFrame
    from tracker_server.config import TrackerConfig
    from tracker_server.pipeline import Pipeline
    from tracker_server.synthetic.performer import SyntheticPerformer

    perf = SyntheticPerformer("calm", size=(640, 480), n_frames=60)
    images = [f.image for f in perf]
    pipe = Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high), session_id=b"benchvts")
    for i, im in enumerate(images[:10]):
        pipe.process(im, i * 33_333)
    n, t0 = 0, time.monotonic()
    next_t = t0
    while time.monotonic() - t0 < seconds:
        r = pipe.process(images[n % len(images)], (10 + n) * 33_333)
        if r.params is not None:
            out_offer(OutputFrame(r.params, None, n / 30, (640, 480)))
        n += 1
        next_t += 1 / 30
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            next_t = time.monotonic()  # behind: no burst to catch up, as a camera would not wait
    return n / (time.monotonic() - t0)


def vts_case(seconds: float) -> dict:
    import tempfile

    from interop.vtube_studio import VtsOutput

    ctx = multiprocessing.get_context("spawn")
    port_q, mode, stop = ctx.Queue(), ctx.Event(), ctx.Event()
    server = ctx.Process(target=_vts_server, args=(port_q, mode, stop), daemon=True)
    server.start()
    port = port_q.get(timeout=20)
    tmp = tempfile.TemporaryDirectory(prefix="bench-vts-")
    out = VtsOutput("127.0.0.1", port, token_path=os.path.join(tmp.name, "t.json"), retry=0.2, retry_max=2.0)
    out.start()
    try:
        deadline = time.monotonic() + 10
        while out.session.state != "ready" and time.monotonic() < deadline:
            time.sleep(0.05)
        base = _track_rate(seconds, out.offer)
        mode.set()
        time.sleep(0.5)
        flooded = _track_rate(seconds, out.offer)
        st = out.status()
        return {"fps_base": base, "fps_flood": flooded, "alive": out._thread.is_alive(), **st}
    finally:
        out.close()
        stop.set()
        server.join(5)
        if server.is_alive():
            server.terminate()
        tmp.cleanup()


# ----------------------------------------------------------------------------- report


def run_case(case: str, args) -> int:
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (2 cores shared)")
    if case == "names":
        r = asyncio.run(_names(args.names, 3.0))
        print(
            f"rooms, {r['names']:,} made-up performer names published in {r['publish_s']:.1f} s to a "
            "whole-room viewer (no key)"
        )
        print(
            f"  viewer memory {r['rss_base_mb']:.0f} MB before, {r['rss_after_mb']:.0f} MB 3 s after "
            f"(ratio {r['rss_after_mb'] / r['rss_base_mb']:.2f}); names kept {r['state_kept']:,}"
        )
        print(
            f"  calibration requests {r['requests_total']:,} in all, peak {r['requests_per_s_peak']:,}/s, "
            f"{r['requests_per_s_last_2s']:.0f}/s in the last 2 s"
        )
    elif case == "relay":
        r = asyncio.run(_relay(2))
        print("rooms, keyed alice relayed as mallory and eve by a member without the key; bob joins")
        print(f"  the viewer's 2 places: {r['places']}; bob placed: {r['bob_placed']}")
    elif case == "vts":
        r = vts_case(args.seconds)
        print(
            "VTube Studio output and the real tracker (synthetic performer, 640x480, paced at 30 "
            "frames/s) in one process; the VTS server in another"
        )
        print(
            f"  tracker {r['fps_base']:.1f} frames/s with a normal server, {r['fps_flood']:.1f} frames/s "
            f"while it floods (ratio {r['fps_flood'] / r['fps_base']:.2f})"
        )
        print(
            f"  output alive: {r['alive']}; connections {r.get('connects')}, closed for flooding "
            f"{r.get('flooded', 'n/a')}, injections answered {r.get('answered')}"
        )
    return 0


__all__ = ["run_case", "vts_case", "rss_mb", "np", "threading"]
