"""VTube Studio plugin: the whole flow against a stand-in VTS WebSocket server that checks the public API's schema.

The stand-in follows the VTube Studio public API README (DenchiSoft/VTubeStudio):
every request carries apiName "VTubeStudioPublicAPI", apiVersion "1.0", an
ASCII requestID of 1..64 characters and a messageType; plugin and developer
names are 3..32 characters; injected values are numbers in [-1e6, 1e6],
weights in [0, 1], mode "set" or "add". Anything else fails the test.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import stat
import threading
import time

import numpy as np
import pytest
from websockets.asyncio.server import serve

from interop import blendshapes as bs
from interop import vtube_studio as vts
from interop.outputs import OutputFrame
from protocol import HeadPose
from tracker_server.synthetic.expressions import ExpressionScript

KNOWN_PARAMETERS = {
    "FacePositionX",
    "FacePositionY",
    "FacePositionZ",
    "FaceAngleX",
    "FaceAngleY",
    "FaceAngleZ",
    "MouthSmile",
    "MouthOpen",
    "Brows",
    "TongueOut",
    "EyeOpenLeft",
    "EyeOpenRight",
    "EyeLeftX",
    "EyeLeftY",
    "EyeRightX",
    "EyeRightY",
    "CheekPuff",
    "FaceAngry",
    "BrowLeftY",
    "BrowRightY",
    "MouthX",
}


def check_request(msg: dict) -> None:
    """Assert the envelope and the data of the three requests a face-tracking plugin sends."""
    assert msg["apiName"] == "VTubeStudioPublicAPI" and msg["apiVersion"] == "1.0"
    rid = msg["requestID"]
    assert isinstance(rid, str) and 1 <= len(rid) <= 64 and rid.isascii()
    kind = msg["messageType"]
    data = msg.get("data")
    if kind in ("AuthenticationTokenRequest", "AuthenticationRequest"):
        for k in ("pluginName", "pluginDeveloper"):
            assert isinstance(data[k], str) and 3 <= len(data[k]) <= 32
        if kind == "AuthenticationRequest":
            assert isinstance(data["authenticationToken"], str) and data["authenticationToken"]
    elif kind == "InjectParameterDataRequest":
        assert isinstance(data["faceFound"], bool)
        assert data.get("mode", "set") in ("set", "add")
        values = data["parameterValues"]
        assert isinstance(values, list) and values
        ids = [v["id"] for v in values]
        assert len(ids) == len(set(ids)) and set(ids) <= KNOWN_PARAMETERS
        for v in values:
            assert set(v) <= {"id", "value", "weight"}
            assert isinstance(v["value"], (int, float)) and not isinstance(v["value"], bool)
            assert -1e6 <= v["value"] <= 1e6
            if "weight" in v:
                assert 0 <= v["weight"] <= 1
    else:
        raise AssertionError(f"unexpected request {kind}")


def response(req, kind, data=None):
    return json.dumps(
        {
            "apiName": "VTubeStudioPublicAPI",
            "apiVersion": "1.0",
            "timestamp": int(time.time() * 1000),
            "requestID": req["requestID"],
            "messageType": kind,
            "data": data or {},
        }
    )


class StandInVts:
    """A VTS API server: grants (or denies) a token, checks every request, records injections."""

    def __init__(self, *, deny=False, revoke_first_token=False):
        self.deny = deny
        self.revoke_first_token = revoke_first_token
        self.tokens: list[str] = []
        self.connections = 0
        self.log: list[tuple[int, str]] = []  # (connection, messageType)
        self.injections: list[tuple[float, dict]] = []
        self.errors: list[str] = []
        self.drop_after: int | None = None  # close the connection after N injections
        self._ws = set()

    async def handler(self, ws):
        self.connections += 1
        conn = self.connections
        authed = False
        try:
            async for text in ws:
                try:
                    req = json.loads(text)
                    check_request(req)
                except Exception as e:  # noqa: BLE001 - recorded, the test asserts none
                    self.errors.append(f"{type(e).__name__}: {e}: {text[:200]}")
                    continue
                kind = req["messageType"]
                self.log.append((conn, kind))
                if kind == "AuthenticationTokenRequest":
                    if self.deny:
                        await ws.send(
                            response(
                                req,
                                "APIError",
                                {"errorID": 50, "message": "User has denied API access for your plugin."},
                            )
                        )
                        continue
                    tok = f"token-{len(self.tokens)}"
                    self.tokens.append(tok)
                    await ws.send(response(req, "AuthenticationTokenResponse", {"authenticationToken": tok}))
                elif kind == "AuthenticationRequest":
                    tok = req["data"]["authenticationToken"]
                    ok = tok in self.tokens and not (self.revoke_first_token and tok == "token-0")
                    authed = ok
                    await ws.send(
                        response(
                            req,
                            "AuthenticationResponse",
                            {"authenticated": ok, "reason": "Token valid." if ok else "Token invalid."},
                        )
                    )
                elif kind == "InjectParameterDataRequest":
                    if not authed:
                        self.errors.append("injection before authentication")
                        await ws.send(response(req, "APIError", {"errorID": 8, "message": "auth"}))
                        continue
                    self.injections.append((time.monotonic(), req["data"]))
                    await ws.send(response(req, "InjectParameterDataResponse"))
                    if self.drop_after is not None and len(self.injections) >= self.drop_after:
                        self.drop_after = None
                        await ws.close()
                        return
        except Exception:  # connection closed by the plugin
            pass


class ServerThread:
    """Runs the stand-in on its own loop so the plugin's thread and the test do not share one."""

    def __init__(self, vtsim: StandInVts):
        self.sim = vtsim
        self.port = None
        self._ready = threading.Event()
        self._stop = None
        self._t = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)

    async def _main(self):
        self._stop = asyncio.Event()
        self.loop = asyncio.get_running_loop()
        async with serve(self.sim.handler, "127.0.0.1", 0, compression=None) as server:
            self.port = server.sockets[0].getsockname()[1]
            self._ready.set()
            await self._stop.wait()

    def __enter__(self):
        self._t.start()
        assert self._ready.wait(5)
        return self

    def __exit__(self, *exc):
        self.loop.call_soon_threadsafe(self._stop.set)
        self._t.join(5)


def frames(n, fps=30.0):
    script = ExpressionScript(seed=4, duration=n / fps + 3)
    for i in range(n):
        t = 1 + i / fps
        yield OutputFrame(
            script.params(t),
            HeadPose(yaw=10 * np.sin(t), pitch=3.0, roll=-2.0, x=20.0, y=-10.0, scale=1.05),
            i / fps,
            (640, 480),
        )


def feed(out, n, fps=30.0):
    for f in frames(n, fps):
        out.offer(f)
        time.sleep(1 / fps)


def wait_for(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def test_token_request_authentication_injection_at_frame_rate_and_reconnect(tmp_path):
    sim = StandInVts()
    token_file = tmp_path / "cfg" / "vts-token.json"
    with ServerThread(sim) as srv:
        out = vts.VtsOutput("127.0.0.1", srv.port, token_path=token_file, retry=0.1, retry_max=0.2)
        out.start()
        try:
            assert wait_for(lambda: out.session.state == "ready")
            # Token asked for once, stored owner-only, then used to authenticate.
            assert [k for _, k in sim.log[:2]] == ["AuthenticationTokenRequest", "AuthenticationRequest"]
            assert json.loads(token_file.read_text()) == {f"127.0.0.1:{srv.port}": "token-0"}
            if os.name == "posix":
                assert stat.S_IMODE(token_file.stat().st_mode) == 0o600
            t0 = time.monotonic()
            feed(out, 45)
            elapsed = time.monotonic() - t0
            assert wait_for(lambda: len(sim.injections) >= 40)
            n = len(sim.injections)
            # One injection per frame at the frame rate: never more than were offered, no burst.
            assert 40 <= n <= 45, n
            times = [t for t, _ in sim.injections]
            assert times[-1] - times[0] > 0.6 * elapsed
            first = sim.injections[0][1]
            ids = [v["id"] for v in first["parameterValues"]]
            assert {
                "FaceAngleX",
                "FaceAngleY",
                "FaceAngleZ",
                "MouthOpen",
                "MouthSmile",
                "Brows",
                "BrowLeftY",
                "BrowRightY",
                "MouthX",
                "FacePositionX",
            } <= set(ids)
            assert first["faceFound"] is True
            opens = {
                v["id"]: v["value"]
                for _, d in sim.injections
                for v in d["parameterValues"]
                if v["id"] == "MouthOpen"
            }
            assert opens  # and the values move with the performer:
            assert (
                len(
                    {
                        round(d["parameterValues"][ids.index("MouthOpen")]["value"], 3)
                        for _, d in sim.injections
                    }
                )
                > 3
            )
            # The server drops the connection: the plugin reconnects and re-authenticates
            # with the stored token, without asking the user again.
            sim.drop_after = len(sim.injections) + 3
            feed(out, 10)
            assert wait_for(lambda: sim.connections >= 2)
            before = len(sim.injections)
            assert wait_for(lambda: out.session.state == "ready")
            feed(out, 15)
            assert wait_for(lambda: len(sim.injections) > before + 5)
            second = [k for c, k in sim.log if c == 2]
            assert second[0] == "AuthenticationRequest" and "AuthenticationTokenRequest" not in second
            assert len(sim.tokens) == 1
        finally:
            out.close()
    assert sim.errors == []
    assert not out._thread.is_alive()


class HostileVts(StandInVts):
    """Answers as VTS does, and after ``after`` injections sends ``attack`` (a list of text
    messages, or a callable giving them) on every connection, then goes on answering."""

    def __init__(self, attack, after=5, **kw):
        super().__init__(**kw)
        self.attack, self.after, self.sent_attack = attack, after, 0

    async def handler(self, ws):
        inner = super().handler(ws)
        conn = self.connections + 1

        async def pester():
            while (
                len([1 for c, k in self.log if c == conn and k == "InjectParameterDataRequest"]) < self.after
            ):
                await asyncio.sleep(0.01)
            try:
                for text in self.attack() if callable(self.attack) else self.attack:
                    await ws.send(text)
                    self.sent_attack += 1
            except Exception:  # the plugin closed the connection: the point
                pass

        task = asyncio.ensure_future(pester())
        try:
            await inner
        finally:
            task.cancel()


def ready_output(srv, tmp_path, **kw):
    """A started VtsOutput against ``srv``, authenticated (asserted)."""
    out = vts.VtsOutput("127.0.0.1", srv.port, token_path=tmp_path / "t.json", **kw)
    out.start()
    if not wait_for(lambda: out.session.state == "ready"):
        out.close()
        raise AssertionError("the output did not authenticate")
    return out


def test_one_deeply_nested_message_costs_a_message_not_the_output(tmp_path):
    # Before: json.loads raised RecursionError, which nothing caught: the output's thread
    # ended ("VTube Studio output stopped") and never reconnected; 0 injections after it.
    # each under the 64 KiB size bound: the depth is what is wrong with them
    sim = HostileVts(["[" * 30_000 + "]" * 30_000, '{"a":' * 10_000 + "1" + "}" * 10_000])
    with ServerThread(sim) as srv:
        out = ready_output(srv, tmp_path, retry=0.1, retry_max=0.2)
        try:
            feed(out, 20)
            assert wait_for(lambda: sim.sent_attack >= 1)
            before = len(sim.injections)
            feed(out, 20)
            assert wait_for(lambda: len(sim.injections) >= before + 10)
            assert out._thread.is_alive()
        finally:
            out.close()
    assert sim.errors == []


def test_a_flooding_server_is_cut_off_and_retried_with_back_off(tmp_path):
    # Before: every message was parsed on the daemon's process as fast as it came (the
    # tracker fell from 30.0 to 12.8 frames/s here); now a server past the budget is disconnected.
    big = json.dumps({"messageType": "Event", "data": {"x": "y" * 30_000}})
    sim = HostileVts(lambda: [big] * 200 + ["{}"] * 5000, after=3)
    with ServerThread(sim) as srv:
        out = ready_output(srv, tmp_path, retry=0.2, retry_max=1.0)
        try:
            feed(out, 30)
            assert wait_for(lambda: out.stats.flooded >= 1)
            assert out.status()["flooded"] >= 1
            # what the plugin read of the flood is bounded by the budget, not by the sender
            assert sim.connections >= 2 or wait_for(lambda: sim.connections >= 2)
            feed(out, 10)
        finally:
            out.close()
    assert out.stats.flooded <= sim.connections


def test_the_inbound_budget_and_depth_check():
    b = vts.InboundBudget(messages=3, nbytes=100)
    assert [b.take(10, 0.0) for _ in range(4)] == [True, True, True, False]
    assert b.take(10, 1.0) and not b.take(95, 1.1)
    vts.check_depth("[[[]]]", 3)
    with pytest.raises(ValueError):
        vts.check_depth("[[[[]]]]", 3)
    s = vts.VtsSession("tok")
    s.opened()
    assert s.received("[" * 100_000) == [] and s.events[-1][0] == "error"
    assert s.received(b'{"messageType": "APIError"}') == []
    assert s.received(" " * (vts.MAX_MESSAGE + 1)) == []


def test_a_stored_token_is_used_and_a_revoked_one_is_replaced_once(tmp_path):
    sim = StandInVts(revoke_first_token=True)
    sim.tokens.append("token-0")  # VTS had granted it once; the user revoked it since
    token_file = tmp_path / "t.json"
    with ServerThread(sim) as srv:
        vts.save_token(token_file, f"127.0.0.1:{srv.port}", "token-0")
        out = vts.VtsOutput("127.0.0.1", srv.port, token_path=token_file, retry=0.1)
        out.start()
        try:
            assert wait_for(lambda: out.session.state == "ready")
            assert [k for _, k in sim.log] == [
                "AuthenticationRequest",
                "AuthenticationTokenRequest",
                "AuthenticationRequest",
            ]
            assert json.loads(token_file.read_text())[f"127.0.0.1:{srv.port}"] == "token-1"
        finally:
            out.close()
    assert sim.errors == []


def test_a_denied_plugin_stops_asking_and_never_blocks_the_caller(tmp_path, caplog):
    sim = StandInVts(deny=True)
    with ServerThread(sim) as srv:
        out = vts.VtsOutput("127.0.0.1", srv.port, token_path=tmp_path / "t.json", retry=0.05)
        out.start()
        try:
            with caplog.at_level(logging.ERROR, "interop.vts"):
                assert wait_for(lambda: out.stats.state == "denied")
            t0 = time.perf_counter()
            for f in frames(50):
                out.offer(f)
            assert time.perf_counter() - t0 < 0.5  # a hand-over, not a send
            time.sleep(0.4)
            assert sim.connections == 1 and sim.injections == []  # no pop-up storm
            assert any("denied" in r.getMessage() for r in caplog.records)
            assert not (tmp_path / "t.json").exists()
        finally:
            out.close()


def test_no_vts_running_is_retried_quietly_and_frames_never_wait(tmp_path, caplog):
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there
    out = vts.VtsOutput("127.0.0.1", port, token_path=tmp_path / "t.json", retry=0.02, retry_max=0.05)
    with caplog.at_level(logging.WARNING, "interop.vts"):
        out.start()
        try:
            t0 = time.perf_counter()
            for f in frames(30):
                out.offer(f)
            assert time.perf_counter() - t0 < 0.5
            assert wait_for(lambda: out.stats.errors >= 5)
        finally:
            out.close()
    warnings = [r for r in caplog.records if "cannot connect" in r.getMessage()]
    assert len(warnings) == 1  # rate-limited: one line per 10 s, however often it retries


# ------------------------------------------------------------------ the pure parts


def test_session_caps_unanswered_injections_and_reads_errors():
    s = vts.VtsSession("tok")
    [auth] = s.opened()
    assert auth["messageType"] == "AuthenticationRequest"
    s.received(json.dumps({"messageType": "AuthenticationResponse", "data": {"authenticated": True}}))
    vals = [{"id": "MouthOpen", "value": 0.5}]
    sent = [s.inject(vals, True) for _ in range(vts.MAX_IN_FLIGHT + 3)]
    assert sum(m is not None for m in sent) == vts.MAX_IN_FLIGHT and s.skipped == 3
    s.received(json.dumps({"messageType": "InjectParameterDataResponse", "requestID": "facecast-1"}))
    assert s.inject(vals, True) is not None
    assert s.inject([], True) is None  # nothing computed: nothing sent
    for junk in ("not json", "[]", json.dumps({"data": 1}), b"\xff\xfe"):
        assert s.received(junk) == []
    assert all(k == "error" for k, _ in s.events if k != "ready")
    s.events.clear()
    s.received(
        json.dumps(
            {
                "messageType": "APIError",
                "requestID": "facecast-9",
                "data": {"errorID": 453, "message": "Parameter MouthX is controlled by X"},
            }
        )
    )
    assert s.events == [("error", "VTube Studio error 453: Parameter MouthX is controlled by X")]


def test_parameter_table_defaults_signs_and_toml_tuning(tmp_path):
    script = ExpressionScript(seed=1, duration=10)
    pose = HeadPose(yaw=12.0, pitch=6.0, roll=4.0, x=32.0, y=24.0, scale=1.1)
    m = bs.DEFAULT_MAPPING
    vals = {v["id"]: v["value"] for v in vts.parameter_values(script.params(2.0), pose, m, (640, 480))}
    left, down, tilt = bs.performer_angles(pose)
    assert vals["FaceAngleX"] == pytest.approx(left) and vals["FaceAngleY"] == pytest.approx(-down)
    assert vals["FaceAngleZ"] == pytest.approx(tilt)
    assert vals["FacePositionX"] == pytest.approx(10 * 32 / 320) and vals["FacePositionY"] == pytest.approx(
        -1.0
    )
    assert vals["FacePositionZ"] == pytest.approx(1.0)
    assert all(0 <= vals[k] <= 1 for k in ("MouthOpen", "MouthSmile", "Brows", "BrowLeftY", "BrowRightY"))
    neutral = {v["id"]: v["value"] for v in vts.parameter_values(np.zeros((14, 2)), None, m)}
    assert "FaceAngleX" not in neutral  # no head pose: not sent, VTS keeps its own
    assert neutral["MouthSmile"] == 0.5 and neutral["MouthOpen"] == 0 and neutral["Brows"] == 0.5
    p = tmp_path / "m.toml"
    p.write_text(
        "[vts.parameters.FaceAngleX]\ngain = -2.0\nmax = 10\n"
        "[vts.parameters.MouthX]\nenabled = false\n"
        '[vts.parameters.CheekPuff]\nsource = "mouthPucker"\nmin = 0\nmax = 1\n'
    )
    tuned = bs.load_mapping(p)
    tv = {v["id"]: v["value"] for v in vts.parameter_values(script.params(2.0), pose, tuned)}
    assert tv["FaceAngleX"] == pytest.approx(min(max(-2 * left, -90), 10))
    assert tv["FaceAngleY"] == vals["FaceAngleY"]  # untouched parameters keep their defaults
    assert "MouthX" not in tv and 0 <= tv["CheekPuff"] <= 1


@pytest.mark.parametrize(
    "text, msg",
    [
        ("[vts.parameters.FaceAngleQ]\ngain = 1\n", "not a VTube Studio default input parameter"),
        ("[vts.parameters.faceanglex]\ngain = 1\n", "did you mean FaceAngleX"),
        ('[vts.parameters.MouthOpen]\nsource = "eyes"\n', "is not a facecast quantity"),
        ("[vts.parameters.MouthOpen]\nmin = 2\nmax = 1\n", "needs min < max"),
        ('[vts.parameters.MouthOpen]\ngain = "big"\n', "must be a number"),
        ("[vts.parameters.MouthOpen]\ngain = inf\n", "must be a number"),
        (
            "[vts.parameters.MouthOpen]\nweight = 1\n",
            r"unknown key vts\.parameters\.MouthOpen\.weight; expected one of source",
        ),
        ("[vts]\nport = 8001\n", "unknown key vts.port"),
        ("vts = 3\n", "'vts' must be a table"),
    ],
)
def test_bad_vts_tables_are_one_line_errors_naming_the_key(tmp_path, text, msg):
    p = tmp_path / "m.toml"
    p.write_text(text)
    with pytest.raises(bs.ConfigError, match=msg) as e:
        bs.load_mapping(p)
    assert "m.toml" in str(e.value) and "\n" not in str(e.value)


def test_token_file_is_private_replaced_whole_and_not_a_device(tmp_path):
    p = tmp_path / "dir" / "tokens.json"
    vts.save_token(p, "a:1", "x")
    vts.save_token(p, "b:2", "y")
    assert vts.load_token(p, "a:1") == "x" and vts.load_token(p, "b:2") == "y"
    vts.save_token(p, "a:1", None)
    assert vts.load_token(p, "a:1") is None and vts.load_token(p, "b:2") == "y"
    assert sorted(x.name for x in p.parent.iterdir()) == ["tokens.json"]  # no temporary left
    if os.name == "posix":
        assert stat.S_IMODE(p.stat().st_mode) == 0o600
    p.write_text("{broken")
    assert vts.load_token(p, "b:2") is None
    with pytest.raises(OSError, match="not a regular file"):
        vts.save_token(tmp_path, "a:1", "x")


@pytest.mark.parametrize(
    "platform, env, expect",
    [
        ("win32", {"APPDATA": r"C:\Users\ann\AppData\Roaming"}, r"C:\Users\ann\AppData\Roaming/facecast"),
        ("linux", {"XDG_CONFIG_HOME": "/home/ann/.cfg"}, "/home/ann/.cfg/facecast"),
    ],
)
def test_token_folder_follows_the_platform(platform, env, expect):
    assert str(vts.config_dir(platform, env)).replace("\\", "/") == expect.replace("\\", "/")
    assert vts.config_dir("darwin", {}).parts[-3:] == ("Library", "Application Support", "facecast")


# ------------------------------------------------------------------ hostile or broken peers and files

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=12), inner, max_size=4),
    max_leaves=12,
)
message_types = st.sampled_from(
    [
        "AuthenticationTokenResponse",
        "AuthenticationResponse",
        "APIError",
        "InjectParameterDataResponse",
        "APIStateResponse",
        "Other",
    ]
)


@settings(max_examples=150, deadline=None)
@given(
    st.one_of(
        st.text(max_size=200),
        st.binary(max_size=200),
        json_values.map(json.dumps),
        st.builds(
            lambda k, d, r: json.dumps({"messageType": k, "data": d, "requestID": r}),
            message_types,
            json_values,
            json_values,
        ),
    ),
    st.sampled_from([None, "tok"]),
)
def test_fuzz_anything_vts_sends_is_handled_without_raising(text, token):
    s = vts.VtsSession(token)
    s.opened()
    for _ in range(2):
        out = s.received(text)
        assert isinstance(out, list)
        for m in out:
            check_request(m)
    assert s.state in ("authenticating", "requesting token", "ready", "denied", "closed")
    assert all(isinstance(k, str) and isinstance(d, str) for k, d in s.events)
    assert s.in_flight >= 0


@settings(max_examples=100, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(["vts", "ifacialmocap", "options", "head", "shapes", "x"]), json_values, max_size=3
    )
)
def test_fuzz_mapping_documents_give_a_mapping_or_a_config_error(doc):
    try:
        m = bs.mapping_from_dict(doc, "fuzz.toml")
    except bs.ConfigError as e:
        assert str(e).startswith("fuzz.toml") and "\n" not in str(e)
        return
    vals = vts.parameter_values(np.zeros((14, 2)), HeadPose(), m)
    assert all(-1e6 <= v["value"] <= 1e6 for v in vals)


def test_serve_drives_vtube_studio_with_the_tracked_performer(tmp_path):
    import signal
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    sim = StandInVts()
    token_file = tmp_path / "token.json"
    with ServerThread(sim) as srv:
        p = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tracker_server",
                "serve",
                "--source",
                "synthetic:demo",
                "--listen",
                "127.0.0.1:0",
                "--vts",
                f"127.0.0.1:{srv.port}",
                "--vts-token",
                str(token_file),
            ],
            env=dict(os.environ, PYTHONPATH=str(root)),
            stderr=subprocess.PIPE,
            text=True,
            cwd=root,
        )
        try:
            assert wait_for(lambda: len(sim.injections) >= 30, timeout=60)
        finally:
            p.send_signal(signal.SIGINT)
            try:
                rc = p.wait(20)
            finally:
                if p.poll() is None:
                    p.kill()
    err = p.stderr.read()
    assert rc == 0 and "Traceback" not in err
    assert "click 'Allow'" in err and "authenticated; injecting parameters" in err
    assert sim.errors == [] and json.loads(token_file.read_text())
    angles = {
        round(v["value"], 2)
        for _, d in sim.injections
        for v in d["parameterValues"]
        if v["id"] == "FaceAngleX"
    }
    assert len(angles) > 3  # the tracked head turns the model
    gaps = np.diff([t for t, _ in sim.injections[:30]])
    assert np.median(gaps) > 0.015  # at the 30 fps frame rate, not in bursts


def test_the_user_is_told_to_click_allow_while_the_pop_up_shows(tmp_path, caplog):
    class SlowUser(StandInVts):
        async def handler(self, ws):
            self.connections += 1
            await ws.recv()  # the token request; the user has not clicked yet
            await ws.wait_closed()  # until the plugin goes

    sim = SlowUser()
    with ServerThread(sim) as srv:
        out = vts.VtsOutput("127.0.0.1", srv.port, token_path=tmp_path / "t.json")
        with caplog.at_level(logging.WARNING, "interop.vts"):
            out.start()
            try:
                assert wait_for(
                    lambda: any("click 'Allow'" in r.getMessage() for r in caplog.records), timeout=3
                )
                assert out.status()["state"] == "requesting token"
            finally:
                out.close()


@settings(max_examples=200, deadline=None)
@given(
    st.recursive(
        st.one_of(st.none(), st.integers(), st.text(alphabet="[]{}ab", max_size=5)),
        lambda inner: st.one_of(
            st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=3), inner, max_size=3)
        ),
        max_leaves=60,
    ),
    st.integers(1, 40),
)
def test_fuzz_nesting_is_bounded_before_parsing_and_never_raises(value, extra):
    text = json.dumps({"messageType": "Event", "data": {"x": value}})
    deep = "[" * extra + text + "]" * extra

    def depth(v):
        return (
            1 + max(map(depth, v.values() if isinstance(v, dict) else v), default=0)
            if isinstance(v, (list, dict))
            else 0
        )

    for t, d in ((text, 2 + depth(value)), (deep, extra + 2 + depth(value))):
        if d <= vts.MAX_DEPTH:
            vts.check_depth(t)  # never refuses what is within the bound
        s = vts.VtsSession("tok")
        s.opened()
        assert isinstance(s.received(t), list)
