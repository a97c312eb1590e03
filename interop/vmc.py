"""Drive 3-D avatars in VMC-protocol apps (VSeeFace, VNyan, Warudo, EVMC4U, VMC4UE, VMC4B).

The VMC protocol is OSC 1.0 over UDP (receivers listen on 39539 by default).
Per facecast frame this module sends ONE datagram, an OSC bundle holding::

    /VMC/Ext/Blend/Val  (string name, float weight)   one per expression weight
    /VMC/Ext/Blend/Apply                              after all the values
    /VMC/Ext/Bone/Pos   (string "Head", float px py pz qx qy qz qw)   when the head pose is measured and sure
    /VMC/Ext/Bone/Pos   (string "LeftEye" | "RightEye", ...)          for each eye whose gaze is measured
    /VMC/Ext/OK         (int loaded=1, int calibration state, int calibration mode=0, int tracking)
    /VMC/Ext/T          (float seconds since the first frame)

Shared by the animation client (``animation_client.output.avatar_sinks``) and the tracker
daemon (``tracker-server serve --vmc-out``), so both send the same bytes from
the same mapping and TOML file.

OSC messages are built with python-osc (the ecosystem's OSC library): each
distinct message (address, type tags, name) is built once by python-osc's
``OscMessageBuilder`` and a frame splices in its numbers, which gives the
same bytes as building every message and the bundle through python-osc
(:func:`encode_frame_python_osc`, compared in the tests) at a twentieth of
the cost (scripts/bench_interop.py). The tests also compare python-osc's
bytes with the OSC 1.0 and VMC specifications' examples.

Size: the default mapping (24 ARKit shapes + 9 VRM presets, with a head pose)
makes a 1672-byte datagram: well inside one UDP datagram (limit 65 507 bytes)
but above a 1500-byte Ethernet MTU (1472 bytes of UDP payload), so on a LAN
the kernel sends it as two IP fragments (on loopback, MTU 65 536, it is one
packet). ARKit only (``options.vrm = false``) is 1340 bytes and VRM only
(``options.arkit = false``) 516 bytes: either fits one MTU.

Only what was measured is sent (interop.measured): a shape whose marker was
predicted or whose eye was not measured is left out, so is the Head bone while
the tracker is unsure of the pose and an eye bone while that eye's gaze is
unknown; the receiver keeps its own behaviour (its last value, its auto-blink).

Pacing: one datagram per frame, never a burst. :class:`VmcSender` keeps at
least ``min_interval`` (default 1/240 s) between datagrams, sleeping the
difference when frames arrive bunched; :func:`run_vmc_out` replays a stream at
its recorded timestamps and, when it falls behind by more than ``max_lag``
(a stalled pipe), re-anchors its clock instead of catching up in a burst.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import time
from dataclasses import dataclass

import numpy as np

from protocol.frame import Eyes, HeadPose
from protocol.layout import EXPRESSION

from .blendshapes import (
    DEFAULT_MAPPING,
    Mapping,
    eye_rotation,
    head_rotation,
    output_weights,
    performer_eyes,
)
from .measured import HeadHold, OutputFrame, measured_params

log = logging.getLogger(__name__)

DEFAULT_PORT = 39539
MAX_DATAGRAM = 65507  # largest UDP payload over IPv4
ETHERNET_PAYLOAD = 1472  # 1500-byte MTU minus IPv4 and UDP headers
CALIBRATED = 3  # /VMC/Ext/OK calibration state "Calibrated"


def message(address: str, *args) -> bytes:
    """One OSC message; Python str -> 's', float -> 'f' (32-bit), int -> 'i' (32-bit)."""
    return _build(address, args).dgram


class MissingPythonOsc(ValueError):
    """python-osc is not installed (it is the ``vmc`` extra)."""


def _osc():
    # Imported on first use, so the client's command line (add_vmc_arguments)
    # works without the optional dependency.
    try:
        from pythonosc import osc_bundle_builder, osc_message_builder
    except ImportError:
        raise MissingPythonOsc(
            "VMC output needs python-osc: pip install 'facecast[vmc]' (or pip install python-osc)"
        ) from None
    return osc_message_builder.OscMessageBuilder, osc_bundle_builder


def _build(address, args):
    OscMessageBuilder, _ = _osc()
    b = OscMessageBuilder(address=address)
    for a in args:
        if isinstance(a, bool) or isinstance(a, int):
            b.add_arg(int(a), OscMessageBuilder.ARG_TYPE_INT)
        elif isinstance(a, float):
            b.add_arg(a, OscMessageBuilder.ARG_TYPE_FLOAT)
        elif isinstance(a, str):
            b.add_arg(a, OscMessageBuilder.ARG_TYPE_STRING)
        else:
            raise TypeError(f"OSC argument {a!r} is not str, float or int")
    return b.build()


def encode_frame_python_osc(
    weights: dict[str, float],
    head: tuple | None,
    t: float,
    *,
    calibrated: bool = True,
    tracking: bool = True,
    bones: tuple = (),
) -> bytes:
    """The bundle of one frame built entirely with python-osc's builders (the reference encoding)."""
    _, bundles = _osc()
    bb = bundles.OscBundleBuilder(bundles.IMMEDIATELY)
    for m in _frame_messages(weights, head, t, calibrated, tracking, bones):
        bb.add_content(_build(*m))
    return bb.build().dgram


def _frame_messages(weights, head, t, calibrated, tracking, bones=()):
    for name, w in weights.items():
        yield "/VMC/Ext/Blend/Val", (name, float(w))
    yield "/VMC/Ext/Blend/Apply", ()
    if head is not None:
        pos, q = head
        yield "/VMC/Ext/Bone/Pos", ("Head", *map(float, pos), *map(float, q))
    for name, pos, q in bones:
        yield "/VMC/Ext/Bone/Pos", (name, *map(float, pos), *map(float, q))
    yield "/VMC/Ext/OK", (1, CALIBRATED if calibrated else 0, 0, 1 if tracking else 0)
    yield "/VMC/Ext/T", (float(t),)


_BUNDLE_HEAD = b"#bundle\0" + struct.pack(">Q", 1)  # OSC timetag 1: "immediately"
_F32 = struct.Struct(">f")
_BONE = struct.Struct(">7f")
_SIZE = struct.Struct(">i")


class _Templates:
    """python-osc-built messages, kept with their trailing numbers cut off.

    Building ~35 messages per frame through python-osc costs about 20 times the
    bytes' worth (scripts/bench_interop.py); the address, type tags and name
    strings of a message never change, so python-osc builds each message once
    and a frame only splices in its 4-byte big-endian numbers. The result is
    byte-identical to :func:`encode_frame_python_osc` (tested).
    """

    def __init__(self):
        self.blend: dict[str, bytes] = {}
        self.apply = _build("/VMC/Ext/Blend/Apply", ()).dgram
        self.bones = {
            name: _build("/VMC/Ext/Bone/Pos", (name,) + (0.0,) * 7).dgram[:-28]
            for name in ("Head", "LeftEye", "RightEye")
        }
        self.bone = self.bones["Head"]
        self.t = _build("/VMC/Ext/T", (0.0,)).dgram[:-4]
        self.ok = {(c, k): _build("/VMC/Ext/OK", (1, c, 0, k)).dgram for c in (0, CALIBRATED) for k in (0, 1)}

    def val(self, name: str) -> bytes:
        b = self.blend.get(name)
        if b is None:
            if len(self.blend) > 4096:  # names come from a mapping; bound it anyway
                self.blend.clear()
            b = self.blend[name] = _build("/VMC/Ext/Blend/Val", (name, 0.0)).dgram[:-4]
        return b


_TEMPLATES: _Templates | None = None


def encode_frame(
    weights: dict[str, float],
    head: tuple | None,
    t: float,
    *,
    calibrated: bool = True,
    tracking: bool = True,
    bones: tuple = (),
) -> bytes:
    """The bundle of one frame (sans-I/O).

    Parameters
    ----------
    weights : dict
        ``{name: weight}``, sent in order, then ``/VMC/Ext/Blend/Apply``.
    head : ((px, py, pz), (qx, qy, qz, qw)) or None
        Local position (metres) and rotation of the ``Head`` bone.
    t : float
        Sender time in seconds for ``/VMC/Ext/T``.
    bones : sequence of (name, (px, py, pz), (qx, qy, qz, qw))
        Further bones after the head: ``LeftEye``, ``RightEye``.
    """
    global _TEMPLATES
    tp = _TEMPLATES
    if tp is None:
        tp = _TEMPLATES = _Templates()
    msgs = [tp.val(name) + _F32.pack(w) for name, w in weights.items()]
    msgs.append(tp.apply)
    if head is not None:
        pos, q = head
        msgs.append(tp.bone + _BONE.pack(*pos, *q))
    for name, pos, q in bones:
        msgs.append(tp.bones[name] + _BONE.pack(*pos, *q))
    msgs.append(tp.ok[(CALIBRATED if calibrated else 0, 1 if tracking else 0)])
    msgs.append(tp.t + _F32.pack(t))
    data = _BUNDLE_HEAD + b"".join(_SIZE.pack(len(m)) + m for m in msgs)
    if len(data) > MAX_DATAGRAM:
        raise ValueError(
            f"VMC frame of {len(data)} bytes does not fit one UDP datagram "
            f"({MAX_DATAGRAM}); send fewer shapes"
        )
    return data


_EYE_POSITION = (0.0, 0.0, 0.0)


def frame_datagram(
    params,
    head_pose: HeadPose | None,
    t: float,
    mapping: Mapping = DEFAULT_MAPPING,
    *,
    calibrated: bool = True,
    eyes: Eyes | None = None,
) -> bytes:
    """Parameters (14, 2), head pose and eyes -> one datagram; what is given is sent.

    Stateless: NaN rows (missing markers) and eyes not measured leave their shapes
    out, a None head pose leaves the Head bone out. :class:`VmcFrames` decides
    what was measured.
    """
    w = output_weights(params, mapping, eyes)
    head = None
    if mapping.head and head_pose is not None:
        head = (mapping.head_position, head_rotation(head_pose, mapping))
    bones = []
    if mapping.eye_bones and eyes is not None:
        for name, e in zip(("LeftEye", "RightEye"), performer_eyes(eyes, mapping.mirror)):
            if e is not None and e.gaze is not None:
                bones.append((name, _EYE_POSITION, eye_rotation(e.gaze, mapping)))
    # Tracking is bad when every expression marker is lost.
    tracking = bool(np.isfinite(np.asarray(params, float)[list(EXPRESSION)]).any())
    return encode_frame(w, head, t, calibrated=calibrated, tracking=tracking, bones=tuple(bones))


class VmcFrames:
    """Frames -> VMC datagrams with only what was measured (interop.measured).

    A predicted marker's shapes and an eye not measured are left out; the Head
    bone is left out while the pose is unsure (the receiver holds it) and eased
    back onto the measured pose after.
    """

    def __init__(self, mapping: Mapping = DEFAULT_MAPPING):
        self.mapping = mapping
        self.head = HeadHold()

    def encode(self, frame: OutputFrame, *, calibrated: bool = True) -> bytes:
        m = self.mapping
        params = measured_params(frame.params, frame.predicted, m.send_predicted)
        pose, held = self.head.update(frame.head_pose, frame.pose_unsure, frame.t)
        return frame_datagram(
            params, None if held else pose, frame.t, m, calibrated=calibrated, eyes=frame.eyes
        )


def parse_host_port(text: str, default_port: int = DEFAULT_PORT) -> tuple[str, int]:
    """``HOST:PORT``, ``HOST`` or ``[IPv6]:PORT`` -> (host, port); ValueError explains a bad one."""
    s = text.strip()
    if s.startswith("["):
        host, _, rest = s[1:].partition("]")
        port_s = rest[1:] if rest.startswith(":") else ""
        if rest and not rest.startswith(":"):
            raise ValueError(f"bad address {text!r}: expected [IPv6]:PORT")
    elif s.count(":") == 1:
        host, port_s = s.split(":")
    else:
        host, port_s = s, ""
    if not host:
        raise ValueError(f"bad address {text!r}: no host (try 127.0.0.1:{default_port})")
    if not port_s:
        return host, default_port
    if not port_s.isdigit() or not 0 < int(port_s) < 65536:
        raise ValueError(f"bad port in {text!r}: expected 1..65535 (the default is {default_port})")
    return host, int(port_s)


@dataclass
class SendStats:
    sent: int = 0
    bytes: int = 0
    largest: int = 0
    errors: int = 0
    waits: int = 0


class VmcSender:
    """Paced UDP sender of VMC frames: one datagram per :meth:`send_frame`, at most one per ``min_interval``."""

    def __init__(
        self,
        host: str,
        port: int = DEFAULT_PORT,
        mapping: Mapping = DEFAULT_MAPPING,
        *,
        min_interval: float = 1 / 240,
        clock=time.monotonic,
        sleep=time.sleep,
    ):
        try:
            info = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except socket.gaierror as e:
            raise ValueError(f"cannot resolve VMC receiver {host!r}: {e.strerror}") from None
        family, _, _, _, address = info[0]
        self.address = address
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.mapping = mapping
        self.min_interval = min_interval
        self.clock, self.sleep = clock, sleep
        self.stats = SendStats()
        self._last = -math.inf
        self._warned = False
        self.frames = VmcFrames(mapping)

    def send(self, frame: OutputFrame, *, calibrated: bool = True) -> int:
        """Encode (only what was measured) and send one frame; returns the datagram size (0 if the send failed)."""
        return self.send_datagram(self.frames.encode(frame, calibrated=calibrated))

    def send_frame(self, params, head_pose: HeadPose | None, t: float, *, calibrated: bool = True) -> int:
        """Encode and send one frame of bare parameters and head pose (all taken as measured)."""
        return self.send(OutputFrame(np.asarray(params, float), head_pose, t), calibrated=calibrated)

    def send_datagram(self, data: bytes) -> int:
        wait = self._last + self.min_interval - self.clock()
        if wait > 0:
            self.stats.waits += 1
            self.sleep(wait)
        self._last = self.clock()
        try:
            self.sock.sendto(data, self.address)
        except OSError as e:
            # A receiver that is not running yet is normal for UDP; say so once, keep going.
            self.stats.errors += 1
            if not self._warned:
                log.warning("VMC send to %s failed: %s (is the receiver running?)", self.address, e)
                self._warned = True
            return 0
        st = self.stats
        st.sent += 1
        st.bytes += len(data)
        st.largest = max(st.largest, len(data))
        return len(data)

    def close(self) -> None:
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
