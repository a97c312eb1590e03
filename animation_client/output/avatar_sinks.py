"""The animation client's avatar-app outputs: decoder sinks and a stream/FAP replayer.

The mapping, the OSC encoding and the paced sender live in :mod:`interop.vmc`
and :mod:`interop.blendshapes`, and the other apps' outputs in
:mod:`interop.outputs`, shared with the tracker daemon; this module adapts them
to the client (``--vmc-out``, ``--ifm-out``, ``--vts``, ``--livelink-out`` on
``animation-client``; the flags are declared in :mod:`animation_client.cli`)
and to ``python -m animation_client.vmc_replay``, which replays a recorded stream or
an MPEG-4 FAP file to a receiver at its recorded pace.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace

from interop.blendshapes import DEFAULT_MAPPING, ConfigError, load_mapping
from interop.measured import OutputFrame
from interop.outputs import OutputSpec
from interop.vmc import VmcSender, _osc, parse_host_port
from protocol.frame import TIME_MOD, unwrap

log = logging.getLogger(__name__)

__all__ = [
    "VmcSink",
    "OutputSetSink",
    "make_vmc_sink",
    "make_output_sinks",
    "run_vmc_out",
    "play_fap",
    "ConfigError",
]


class VmcSink:
    """Per-frame callback for the animation client.

    Called as the decoder calls its sinks, ``sink(frame, calibration)`` with an
    ``animation_client.playback.decoder.AppliedFrame`` (its ``packet`` and unwrapped
    ``t_us`` are used), or as ``sink(packet, calibration, t_us)`` with a bare
    :class:`protocol.FramePacket`.
    """

    def __init__(self, sender: VmcSender):
        self.sender = sender
        self._t0: int | None = None
        self._last = 0

    def __call__(self, frame, calibration, t_us: int | None = None) -> None:
        packet = getattr(frame, "packet", frame)
        if t_us is None:
            t_us = frame.t_us
        if self._t0 is None:
            self._t0 = self._last = t_us
        elif t_us < TIME_MOD:
            # A 32-bit wire timestamp wraps every 71 minutes: keep /VMC/Ext/T monotonic.
            t_us = unwrap(t_us, self._last, TIME_MOD)
        self._last = t_us
        self.sender.send(
            OutputFrame.from_packet(packet, (t_us - self._t0) / 1e6, wall_us=t_us),
            calibrated=calibration is not None,
        )

    def close(self) -> None:
        self.sender.close()


class OutputSetSink:
    """Decoder sink feeding the daemon's output threads (interop.outputs) from the client.

    Called as the decoder calls its sinks, ``sink(frame, calibration)`` with an
    ``AppliedFrame``; hands the frame over without blocking the client.
    """

    def __init__(self, outputs):
        self.outputs = outputs
        outputs.start()

    def __call__(self, frame, calibration) -> None:
        self.outputs.offer(frame.packet, frame.t_us, calibration)

    def close(self) -> None:
        self.outputs.close()


def make_output_sinks(spec: OutputSpec) -> list[VmcSink | OutputSetSink]:
    """Sinks for ``--vmc-out``, ``--ifm-out``, ``--vts`` and ``--livelink-out``; ValueError/ConfigError
    for bad input.

    VMC goes through the client's own :class:`VmcSink` (its /VMC/Ext/T follows the stream's
    capture times); the other apps through :mod:`interop.outputs`, as from the daemon.
    """
    from interop.outputs import outputs_from_spec

    sinks: list[VmcSink | OutputSetSink] = []
    try:
        for target in spec.vmc_out:
            vmc = make_vmc_sink(target, spec.output_map)
            if vmc is not None:
                sinks.append(vmc)
        outs = outputs_from_spec(replace(spec, vmc_out=()))
    except BaseException:
        for k in sinks:
            k.close()
        raise
    if outs is not None:
        sinks.append(OutputSetSink(outs))
    return sinks


def make_vmc_sink(vmc_out: str | None, vmc_map: str | None = None) -> VmcSink | None:
    """The sink for ``--vmc-out`` (None when it is not given); ValueError/ConfigError for bad input."""
    if not vmc_out:
        return None
    host, port = parse_host_port(vmc_out)
    _osc()
    mapping = load_mapping(vmc_map) if vmc_map else DEFAULT_MAPPING
    return VmcSink(VmcSender(host, port, mapping))


@dataclass
class ReplayStats:
    frames: int = 0
    before_calibration: int = 0
    bad_packets: int = 0
    reanchors: int = 0
    errors: list = field(default_factory=list)


def run_vmc_out(
    f, sender: VmcSender, *, speed: float = 1.0, max_lag: float = 0.5, clock=time.monotonic, sleep=time.sleep
) -> ReplayStats:
    """Replay a stream file (or pipe) to a VMC receiver, paced by the record timestamps.

    Raises ``protocol.StreamTruncated`` after sending every complete record of
    a file that ends mid-record; other undecodable packets are skipped and
    counted in ``bad_packets``.
    """
    import protocol
    from protocol import CalibrationPacket, FramePacket, ProtocolError

    st = ReplayStats()
    cal = None
    t_first = None
    wall0 = 0.0
    for rec in protocol.iter_records(f):
        try:
            pkt = protocol.decode(rec.data)
        except ProtocolError as e:
            st.bad_packets += 1
            st.errors.append(str(e))
            continue
        if isinstance(pkt, CalibrationPacket):
            cal = pkt
            continue
        if not isinstance(pkt, FramePacket):
            continue
        if cal is None:
            st.before_calibration += 1
            continue
        if t_first is None:
            t_first, wall0 = rec.t_us, clock()
        rel = (rec.t_us - t_first) / 1e6
        target = wall0 + rel / speed
        now = clock()
        if target > now:
            sleep(target - now)
        elif now - target > max_lag:
            wall0 = now - rel / speed  # fell behind (stalled input): resume from here, no burst
            st.reanchors += 1
        sender.send(OutputFrame.from_packet(pkt, rel, wall_us=rec.t_us))
        st.frames += 1
    return st


def play_fap(path, sender: VmcSender, speed: float) -> ReplayStats:
    """Replay an MPEG-4 FAP file to a VMC receiver at its frame rate (as :func:`run_vmc_out`)."""
    import io

    from protocol.fap import fap_to_stream

    with open(path, encoding="utf-8", errors="replace") as fh:
        text = fh.read()
    return run_vmc_out(
        io.BytesIO(fap_to_stream(text)), sender, speed=speed, clock=sender.clock, sleep=sender.sleep
    )
