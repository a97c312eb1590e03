"""The protocol in the browser, checked in headless chromium against the reference.

Every golden vector (tests/golden/vectors.json: every packet type, the tags, the
quantisation, the eyes block) is decoded by the page's code and its fields compared
with ``protocol.decode``'s, then encoded again byte for byte; thousands of malformed
and mutated packets are refused for the same reason as the reference refuses them
(and never with anything but a ProtocolError); frame tags and the receiver's
sequence rules (replay, stale, jump) give the reference's answers.
"""

from __future__ import annotations

import json
import random

import pytest
import pytest_asyncio
from web_support import DIST_TEST, Browser, need_browser

import protocol
from protocol.auth import frame_tag, sign_frame
from protocol.vectors import cases

VECTORS = json.loads((DIST_TEST.parent.parent / "tests" / "golden" / "vectors.json").read_text())


# One browser for the module (its tests only evaluate pure functions in one blank page).
pytestmark = pytest.mark.asyncio(loop_scope="module")


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def page():
    need_browser()
    async with Browser() as b:
        p = await b.page("about:blank")
        await p.add_script_tag(path=str(DIST_TEST / "vectors.js"))
        yield p


def _fields(p) -> dict:
    """The reference's decoded fields, named as the page names them."""
    if isinstance(p, protocol.FramePacket):
        hp = p.head_pose
        eyes = None
        if p.eyes is not None:

            def eye(e):
                return (
                    None
                    if e is None
                    else {"openness": e.openness, "gaze": None if e.gaze is None else list(e.gaze)}
                )

            eyes = {"right": eye(p.eyes.right), "left": eye(p.eyes.left)}
        return {
            "seq": p.seq,
            "t_us": p.t_us,
            "epoch": p.epoch,
            "valid": p.valid,
            "predicted": p.predicted,
            "q": [b - 256 if b > 127 else b for b in p.q],
            "headPose": None
            if hp is None
            else {k: getattr(hp, k) for k in ("yaw", "pitch", "roll", "x", "y", "scale")},
            "tag": None if p.tag is None else {"hex": p.tag.hex()},
            "eyes": eyes,
            "poseUnsure": p.pose_unsure,
        }
    if isinstance(p, protocol.CalibrationPacket):
        return {
            "sessionId": {"hex": p.session_id.hex()},
            "epoch": p.epoch,
            "imageSize": list(p.image_size),
            "neutral": [list(xy) for xy in p.neutral],
            "metrics": p.metrics.as_dict(),
            "maxima": [None if m is None else list(m) for m in p.maxima],
            "tracker": p.tracker,
            "trackerVersion": p.tracker_version,
            "t0": p.time_base_us,
        }
    return {"body": {k: (v.hex() if isinstance(v, bytes) else v) for k, v in p.body().items()}}


def _js_body(name: str, js: dict) -> dict:
    """The page's session-message fields under the reference's body keys."""
    rename = {"sessionId": "sid", "firstIndex": "index", "udpPort": "udp"}
    out = {}
    for k, v in js.items():
        if k == "type":
            continue
        if isinstance(v, dict) and set(v) == {"hex"}:
            v = v["hex"]
        if name.startswith("status"):
            v = json.loads(
                json.dumps(v), object_hook=lambda d: d.get("float", d) if set(d) == {"float"} else d
            )
        out[rename.get(k, k)] = int(v) if k == "firstIndex" else v
    if "ext" in out and not out["ext"]:
        del out["ext"]
    return out


async def test_every_golden_vector_decodes_to_the_reference_fields_and_encodes_back_byte_for_byte(page):
    got = await page.evaluate("v => facecastVectors.checkVectors(v)", VECTORS)
    assert set(got) == set(VECTORS) == set(cases())
    for name, hexed in VECTORS.items():
        js = got[name]
        assert "error" not in js, f"{name}: the page refused it: {js}"
        assert js["reencoded"] == hexed, f"{name}: re-encoded differently"
        ref = protocol.decode(bytes.fromhex(hexed))
        want = _fields(ref)
        if "body" in want:
            assert _js_body(name, js["fields"]) == want["body"], name
        else:
            for k, v in want.items():
                assert js["fields"][k] == v, f"{name}.{k}: page {js['fields'][k]!r}, reference {v!r}"
        if isinstance(ref, protocol.FramePacket):
            assert js["params"] == ref.params, name  # the quantisation: q / 127, None where missing


def _malformed() -> list[bytes]:
    """Cut, padded, flag-flipped and mutated copies of every vector, and some garbage."""
    rnd = random.Random(7)
    out: list[bytes] = []
    for hexed in VECTORS.values():
        b = bytes.fromhex(hexed)
        out += [b[:n] for n in range(len(b))]  # every cut
        out.append(b + b"\0")
        if b[2] == 1:  # frames: every flag combination, the -128 byte, each eyes byte
            for f in range(16):
                out.append(b[:3] + bytes([(b[3] & 0xF0) | f]) + b[4:])
            for i in range(12, len(b)):
                out.append(b[:i] + b"\x80" + b[i + 1 :])
                out.append(b[:i] + b"\xff" + b[i + 1 :])
        for _ in range(60):
            m = bytearray(b)
            for _ in range(rnd.randint(1, 3)):
                m[rnd.randrange(3, len(m)) if len(m) > 3 else 0] = rnd.randrange(256)
            out.append(bytes(m))
    out += [bytes(rnd.randrange(256) for _ in range(rnd.randint(0, 60))) for _ in range(300)]
    out += [
        bytes([0xFC, 2, t]) + bytes(rnd.randrange(256) for _ in range(rnd.randint(0, 40))) for t in range(256)
    ]
    return out


async def test_malformed_packets_are_refused_for_the_reference_reason_and_never_throw_anything_else(page):
    inputs = _malformed()
    got = await page.evaluate("h => facecastVectors.refusals(h)", [b.hex() for b in inputs])
    mismatched = []
    for data, js in zip(inputs, got):
        try:
            protocol.decode(data)
            want = None
        except protocol.ProtocolError as e:
            want = e.reason
        have = None if js is None else js["reason"]
        assert not (have or "").startswith("UNCAUGHT"), f"{data.hex()}: {js}"
        if have != want:
            mismatched.append((data.hex(), want, js))
    assert len(inputs) > 3000
    assert not mismatched, f"{len(mismatched)} differ, e.g. {mismatched[:5]}"


async def test_frame_tags_are_the_references_under_any_key_and_index(page):
    rnd = random.Random(3)
    triples = []
    for name in ("frame_minimal", "frame_pose_unsure_eyes_auth", "frame_eyes"):
        unsigned = bytes.fromhex(VECTORS[name])[:-8]
        for _ in range(5):
            triples.append((rnd.randbytes(32).hex(), rnd.randrange(2**52), unsigned.hex()))
    got = await page.evaluate("t => facecastVectors.tags(t)", triples)
    assert got == [frame_tag(bytes.fromhex(k), i, bytes.fromhex(u)).hex() for k, i, u in triples]


async def test_the_receivers_sequence_rules_match_the_reference_replay_stale_jump_and_a_bad_tag(page):
    psk = b"the show's key"
    cal = cases()["calibration"]
    key = protocol.derive_stream_key(psk, cal.session_id)
    frame = cases()["frame_minimal"]._replace(epoch=cal.epoch % 16)
    packets = []
    for index in [0, 1, 2, 2, 1, 5, 200, 201, 202, 203, 204, 205, 3 * 65536, 206]:
        packets.append(sign_frame(key, index, frame._replace(t_us=(index * 33_333) % 2**32)))
    forged = bytearray(packets[1])
    forged[-1] ^= 1
    packets.insert(3, bytes(forged))
    ref = protocol.FrameReceiver(psk)
    ref.set_calibration(cal)
    want = []
    for data in packets:
        try:
            a = ref.receive(data)
            want.append({"index": a.index, "t_us": a.t_us, "lost": a.lost, "calibrated": a.calibrated})
        except protocol.ProtocolError as e:
            want.append({"reason": e.reason})
    got = await page.evaluate(
        "([k, c, p]) => facecastVectors.receive(k, c, p)",
        [psk.hex(), protocol.encode(cal).hex(), [p.hex() for p in packets]],
    )
    assert [{k: v for k, v in g.items() if k != "message"} for g in got] == want
    assert {"reason": "replay"} in want and {"reason": "bad_tag"} in want and {"reason": "jump"} in want
