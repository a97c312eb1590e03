"""Absurd values in the files the programs read, and fuzzing of every file format.

Every value read from a file is range-checked where it is parsed; a bad file is
one line naming the file, record or field (exit status 2 from the commands),
never a traceback or a hang. The fuzz tests feed random and mutated inputs to
each reader: stream files, FAP files, points JSON, TOML configs and calibration
packets.
"""

from __future__ import annotations

import io
import struct
import time

import msgpack
import numpy as np
import pytest
from client_support import calibration, jaw, run_client
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import protocol
from animation_client.faces.points import PointsError, load_points
from animation_client.input.events import End, Fatal, Packet, Warning
from animation_client.input.stream import MAX_GAP_S, StreamSource
from animation_client.playback.decoder import Decoder
from protocol.fap import FapFormatError, fap_to_stream
from protocol.vectors import cases
from tracker_server.config import ConfigError, TrackerConfig, load_config

FUZZ = settings(
    max_examples=150,
    deadline=10_000,
    derandomize=True,  # time bound per input
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


def _stream_bytes(n=6, t0=1_000_000):
    buf = io.BytesIO()
    w = protocol.StreamWriter(buf, flush_each=False)
    w.write(protocol.encode(calibration(0, b"testsid1", t0)), t0)
    for i in range(n):
        t = t0 + i * 33_333
        w.write(protocol.encode(protocol.FramePacket.from_params(i, t, 0, jaw(i / n))), t)
    return buf.getvalue()


def _records(data: bytes):
    """(offset of the time field, offset of the length field) of each record."""
    off, out = 12, []
    while off + 12 <= len(data):
        (n,) = struct.unpack_from(">I", data, off + 8)
        out.append(off)
        off += 12 + n
    return out


def play(data: bytes, max_polls=2000):
    """Play stream bytes through StreamSource + Decoder on a stepped clock; bounded."""
    src = StreamSource("fuzz.stream", block=True, fileobj=io.BytesIO(data))
    dec = Decoder()
    events, now = [], 0.0
    try:
        for _ in range(max_polls):
            for ev in src.poll(now):
                events.append(ev)
                if isinstance(ev, Packet):
                    dec.feed(ev.data, now)
            if src.finished:
                return events, dec, now
            now += 0.5
    finally:
        src.close()
    raise AssertionError(f"playback did not finish within {max_polls} polls ({now} s)")


# --- stream files ---------------------------------------------------------------------


def test_a_corrupt_send_time_is_refused_where_it_is_read():
    data = bytearray(_stream_bytes())
    rec = _records(bytes(data))[6]
    data[rec : rec + 8] = struct.pack(">Q", 2**63)
    got = []
    with pytest.raises(protocol.FieldOutOfRange, match="send time of record 6 at byte"):
        for r in protocol.iter_records(io.BytesIO(bytes(data))):
            got.append(r)
    assert len(got) == 6


def test_playback_never_waits_long_on_a_recorded_time(tmp_path):
    data = bytearray(_stream_bytes())
    rec = _records(bytes(data))
    data[rec[3] : rec[3] + 8] = struct.pack(">Q", 2**52)  # in range, but years ahead
    data[rec[5] : rec[5] + 8] = struct.pack(">Q", 5)  # and then back before the start
    events, dec, now = play(bytes(data))
    assert dec.applied == 6 and now <= 2 * MAX_GAP_S + 2
    warnings = [e.text for e in events if isinstance(e, Warning)]
    assert len(warnings) == 1 and "never waited on" in warnings[0]


def test_the_client_plays_what_precedes_a_corrupt_time_then_says_so_and_exits_2(tmp_path):
    data = bytearray(_stream_bytes())
    rec = _records(bytes(data))[6]
    data[rec : rec + 8] = struct.pack(">Q", 2**63)
    s = tmp_path / "bad.stream"
    s.write_bytes(bytes(data))
    out = tmp_path / "dump.jsonl"
    t0 = time.monotonic()
    r = run_client("--stream", s, "--no-window", "--dump-jsonl", out, timeout=60)
    assert time.monotonic() - t0 < 30
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "send time of record 6" in r.stderr.strip().splitlines()[-1]
    assert len(out.read_text().splitlines()) == 5


@FUZZ
@given(st.data())
def test_fuzz_stream_files_play_or_fail_cleanly(data):
    base = bytearray(_stream_bytes(8))
    kind = data.draw(st.sampled_from(["flip", "splice", "truncate", "random", "time", "length"]))
    if kind == "flip":
        for _ in range(data.draw(st.integers(1, 20))):
            i = data.draw(st.integers(0, len(base) - 1))
            base[i] = data.draw(st.integers(0, 255))
    elif kind == "splice":
        i = data.draw(st.integers(0, len(base)))
        base[i:i] = data.draw(st.binary(max_size=200))
    elif kind == "truncate":
        base = base[: data.draw(st.integers(0, len(base)))]
    elif kind == "random":
        base = bytearray(b"FCSTREAM\0\x01\0\0" + data.draw(st.binary(max_size=600)))
    else:
        offs = _records(bytes(base))
        o = data.draw(st.sampled_from(offs))
        if kind == "time":
            base[o : o + 8] = struct.pack(">Q", data.draw(st.integers(0, 2**64 - 1)))
        else:
            base[o + 8 : o + 12] = struct.pack(">I", data.draw(st.integers(0, 2**32 - 1)))
    events, dec, _ = play(bytes(base))
    assert isinstance(events[-1], (End, Fatal)), events[-1:]
    for e in events:
        if isinstance(e, (Warning, Fatal)):
            assert "\n" not in e.text and len(e.text) < 400, e.text


# --- FAP files ------------------------------------------------------------------------------

FAP_OK = (
    "2.1 take 25 2\n"
    + "1 " * 68
    + "\n0 "
    + " ".join(["10"] * 76)
    + "\n"
    + "1 " * 68
    + "\n1 "
    + " ".join(["-20"] * 76)
    + "\n"
)


@pytest.mark.parametrize("rate", ["1e-300", "1e-9", "0", "-5", "1e300", "nan"])
def test_absurd_fap_frame_rates_are_refused_naming_the_header(rate):
    text = FAP_OK.replace(" 25 ", f" {rate} ", 1)
    with pytest.raises(FapFormatError, match="line 1: header frame rate"):
        fap_to_stream(text)


def test_the_client_refuses_a_fap_file_with_a_tiny_frame_rate_at_once(tmp_path):
    f = tmp_path / "slow.fap"
    f.write_text(FAP_OK.replace(" 25 ", " 1e-9 ", 1))
    r = run_client("--fap", f, "--no-window", timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "header frame rate" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@FUZZ
@given(st.data())
def test_fuzz_fap_files_convert_or_fail_cleanly(data):
    lines = FAP_OK.splitlines()
    kind = data.draw(st.sampled_from(["token", "line", "random", "number"]))
    if kind == "token":
        i = data.draw(st.integers(0, len(lines) - 1))
        toks = lines[i].split()
        j = data.draw(st.integers(0, len(toks) - 1))
        toks[j] = data.draw(st.text(max_size=30))
        lines[i] = " ".join(toks)
    elif kind == "line":
        i = data.draw(st.integers(0, len(lines)))
        lines.insert(i, data.draw(st.text(max_size=200)))
    elif kind == "number":
        i = data.draw(st.integers(1, len(lines) - 1))
        toks = lines[i].split()
        j = data.draw(st.integers(0, len(toks) - 1))
        toks[j] = repr(data.draw(st.one_of(st.floats(), st.integers(-(10**400), 10**400))))
        lines[i] = " ".join(toks)
    else:
        lines = [data.draw(st.text(max_size=400))]
    text = "\n".join(lines)
    try:
        stream = fap_to_stream(text)
    except FapFormatError as e:
        assert "\n" not in str(e) and len(str(e)) < 400
        return
    events, dec, _ = play(stream)
    assert isinstance(events[-1], End)


# --- calibration packets --------------------------------------------------------------


def _cal_body():
    data = protocol.encode(cases()["calibration"])
    return data[:3], msgpack.unpackb(data[3:])


@pytest.mark.parametrize(
    "key, value", [("face_width", 5e-324), ("mouth_width", 1e-300), ("face_height", 1e300)]
)
def test_a_calibration_with_an_absurd_face_size_is_refused(key, value):
    head, body = _cal_body()
    body["metrics"][key] = value
    with pytest.raises(protocol.FieldOutOfRange, match=f"metrics.{key}"):
        protocol.decode(head + msgpack.packb(body))


def test_a_calibration_with_an_absurd_maximum_is_refused():
    head, body = _cal_body()
    body["maxima"][2] = [5e-324, 1.0]
    with pytest.raises(protocol.FieldOutOfRange, match=r"maxima\[2\]"):
        protocol.decode(head + msgpack.packb(body))


def _values():
    return st.recursive(
        st.none()
        | st.booleans()
        | st.integers(-(2**64), 2**64)
        | st.floats()
        | st.text(max_size=20)
        | st.binary(max_size=20),
        lambda inner: st.lists(inner, max_size=16) | st.dictionaries(st.text(max_size=8), inner, max_size=8),
        max_leaves=40,
    )


@FUZZ
@given(st.data())
@pytest.mark.slow
def test_fuzz_calibration_packets_decode_or_are_refused(data):
    head, body = _cal_body()
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(["top", "metrics", "neutral", "maxima", "size"]))
        v = data.draw(_values())
        if path == "top":
            body[data.draw(st.sampled_from(sorted(body) + ["x"]))] = v
        elif path == "metrics" and isinstance(body.get("metrics"), dict):
            body["metrics"][data.draw(st.sampled_from(sorted(body["metrics"])))] = v
        elif path in ("neutral", "maxima") and isinstance(body.get(path), list) and body[path]:
            body[path][data.draw(st.integers(0, len(body[path]) - 1))] = v
        elif path == "size":
            body["size"] = v
    try:
        cal = protocol.decode(head + msgpack.packb(body))
    except protocol.ProtocolError as e:
        assert len(str(e)) < 600
        return
    except (ValueError, TypeError, OverflowError):  # msgpack refusing to pack the value
        return
    # Accepted: every number the client divides by or draws with is sane.
    m = cal.metrics
    assert all(1.0 <= getattr(m, k) <= 1e5 for k in protocol.layout.METRIC_NAMES)
    assert np.isfinite(cal.neutral_array()).all()
    dec = Decoder()
    dec.feed(protocol.encode(cal), 0.0)
    assert dec.calibration is not None


# --- points JSON -----------------------------------------------------------------------------

GOOD_POINTS = '{"image_size": [512, 512], "points": %s}'


def _good_points_text():
    from protocol.layout import STANDARD_NEUTRAL

    pts = (np.asarray(STANDARD_NEUTRAL) * 0.6 + 40).round(1).tolist()
    return GOOD_POINTS % pts


@pytest.mark.parametrize(
    "text, words",
    [
        (lambda: _good_points_text().replace("512, 512", "1" + "0" * 400 + ", 512"), "image_size"),
        (lambda: _good_points_text().replace("[512, 512]", '{"w": 5}'), "image_size"),
        (
            lambda: '{"image_size": [512, 512], "points": ' + "[" * 100_000 + "]" * 100_000 + "}",
            "nested too deeply",
        ),
        (lambda: '{"image_size": [512, 512], "points": 7}', "14 points"),
        (lambda: '{"image_size": [512, 512], "points": [[1' + "0" * 400 + ", 2]]}", "14 points"),
        (lambda: '{"image_size": [512, 512], "names": 5, "points": []}', "names"),
    ],
)
def test_points_files_with_absurd_values_are_one_line_errors(tmp_path, text, words):
    f = tmp_path / "p.json"
    f.write_text(text())
    with pytest.raises(PointsError, match=words) as e:
        load_points(f)
    assert str(f) in str(e.value) and "\n" not in str(e.value) and len(str(e.value)) < 400


def test_the_client_reports_a_deeply_nested_points_file_in_one_line(tmp_path):
    f = tmp_path / "p.json"
    f.write_text("[" * 100_000 + "]" * 100_000)
    r = run_client("--points", f, "--no-window", "--stream", "-", timeout=60, stdin=open("/dev/null"))
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@FUZZ
@given(st.data())
def test_fuzz_points_files_load_or_fail_cleanly(tmp_path, data):
    text = _good_points_text()
    kind = data.draw(st.sampled_from(["flip", "value", "random"]))
    if kind == "flip":
        b = bytearray(text.encode())
        for _ in range(data.draw(st.integers(1, 8))):
            b[data.draw(st.integers(0, len(b) - 1))] = data.draw(st.integers(32, 126))
        raw = bytes(b)
    elif kind == "value":
        import json

        doc = json.loads(text)
        key = data.draw(st.sampled_from(["image_size", "points", "format", "version", "names"]))
        v = data.draw(_values())
        try:
            raw = json.dumps({**doc, key: v}).encode()
        except (TypeError, ValueError):
            return
    else:
        raw = data.draw(st.binary(max_size=300))
    f = tmp_path / "p.json"
    f.write_bytes(raw)
    try:
        c = load_points(f)
    except PointsError as e:
        assert "\n" not in str(e) and len(str(e)) < 500
        return
    assert np.isfinite(c.points).all() and c.image_size[0] > 0


# --- TOML configs ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text, words",
    [
        ("[tracker]\nmax_dropped = true\n", "max_dropped = True must be an integer"),
        ("[tracker]\nmax_dropped = 99999999999999999\n", "max_dropped"),
        ("[tracker]\nmin_quality = " + "9" * 400 + "\n", "min_quality"),
        ("x = " + "[" * 50_000 + "]" * 50_000 + "\n", "nested too deeply"),
        ("[markers]\nhsv_low = [" + "1" * 400 + ", 1, 1]\n", "hsv_low"),
        ('[tracker]\neyes = "yes"\n', "eyes"),
    ],
)
def test_configs_with_absurd_values_are_one_line_errors(tmp_path, text, words):
    f = tmp_path / "c.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=words) as e:
        load_config(f)
    assert str(f) in str(e.value) and "\n" not in str(e.value) and len(str(e.value)) < 400


def test_the_eyes_can_be_turned_off_in_a_config(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[tracker]\neyes = false\n")
    assert load_config(f).eyes is False and TrackerConfig().eyes is True


@FUZZ
@given(st.data())
def test_fuzz_configs_load_or_fail_cleanly(tmp_path, data):
    base = (
        "[markers]\nhsv_low = [50, 120, 70]\nhsv_high = [74, 255, 255]\nauto_colour = false\n"
        '[tracker]\nsmoothing = "one_euro"\nmax_dropped = 4\nmin_quality = 0.25\n'
    )
    kind = data.draw(st.sampled_from(["flip", "line", "random"]))
    if kind == "flip":
        b = bytearray(base.encode())
        for _ in range(data.draw(st.integers(1, 6))):
            b[data.draw(st.integers(0, len(b) - 1))] = data.draw(st.integers(0, 255))
        raw = bytes(b)
    elif kind == "line":
        key = data.draw(
            st.sampled_from(
                ["max_dropped", "min_quality", "hsv_low", "smoothing", "auto_colour", "one_euro_beta"]
            )
        )
        val = data.draw(
            st.sampled_from(
                [
                    "true",
                    "1e400",
                    "-1",
                    "nan",
                    "inf",
                    '"x"',
                    "[1,2]",
                    "{a=1}",
                    "9" * 400,
                    "[[[[1]]]]",
                    "0x7fffffffffffffff",
                ]
            )
        )
        section = "markers" if key in ("hsv_low", "auto_colour") else "tracker"
        raw = f"[{section}]\n{key} = {val}\n".encode()
    else:
        raw = data.draw(st.binary(max_size=300))
    f = tmp_path / "c.toml"
    f.write_bytes(raw)
    try:
        cfg = load_config(f)
    except ConfigError as e:
        assert "\n" not in str(e) and len(str(e)) < 500
        return
    assert 0 <= cfg.max_dropped <= 10_000 and 0 <= cfg.min_quality <= 1
