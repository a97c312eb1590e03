"""The animation client's VMC output: a decoder sink and a stream/FAP replayer.

The mapping, the OSC encoding and the paced sender live in :mod:`interop.vmc`
and :mod:`interop.blendshapes`, shared with the tracker daemon's
``--vmc-out``; this module adapts them to the client (``--vmc-out`` on
``animation-client``) and to ``python -m animation_client.vmc``, which replays
a recorded stream or an MPEG-4 FAP file to a receiver at its recorded pace.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import dataclass, field

from interop.blendshapes import DEFAULT_MAPPING, ConfigError, load_mapping
from interop.measured import OutputFrame
from interop.outputs import add_app_arguments
from interop.vmc import DEFAULT_PORT, VmcSender, _osc, parse_host_port
from protocol.frame import TIME_MOD, unwrap

log = logging.getLogger(__name__)

__all__ = [
    "VmcSink",
    "OutputSetSink",
    "add_vmc_arguments",
    "make_vmc_sink",
    "make_output_sinks",
    "run_vmc_out",
    "main",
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


def add_vmc_arguments(parser: argparse.ArgumentParser, *, standalone: bool = False) -> None:
    """Add ``--vmc-out HOST:PORT`` and ``--vmc-map FILE.toml`` (and, for the client,
    ``--ifm-out``, ``--vts``, ``--vts-token``, ``--livelink-*``) to a parser."""
    g = parser.add_argument_group(
        "avatar app outputs (VSeeFace, VNyan, Warudo, VMagicMirror, VTube Studio, ...; docs/interop.md)"
    )
    g.add_argument(
        "--vmc-out",
        metavar="HOST:PORT",
        required=standalone,
        help=f"send expression weights and head rotation to a VMC receiver (default port {DEFAULT_PORT})",
    )
    names = ("--vmc-map", "--map") if standalone else ("--vmc-map",)
    g.add_argument(
        *names,
        dest="vmc_map",
        metavar="FILE.toml",
        help="blendshape mapping overrides for every output (docs/interop.md)",
    )
    if standalone:
        return
    add_app_arguments(g, also=True)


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


def make_output_sinks(args) -> list[VmcSink | OutputSetSink]:
    """Sinks for ``--vmc-out``, ``--ifm-out``, ``--vts`` and ``--livelink-out``; ValueError/ConfigError
    for bad input."""
    import types

    from interop.outputs import outputs_from_args

    sinks: list[VmcSink | OutputSetSink] = []
    vmc = make_vmc_sink(args)
    if vmc is not None:
        sinks.append(vmc)
    rest = types.SimpleNamespace(
        ifm_out=getattr(args, "ifm_out", None) or [],
        vts=getattr(args, "vts", None) or [],
        vts_token=getattr(args, "vts_token", None),
        livelink_out=getattr(args, "livelink_out", None) or [],
        livelink_subject=getattr(args, "livelink_subject", None),
        livelink_fps=getattr(args, "livelink_fps", None),
        output_map=getattr(args, "vmc_map", None),
    )
    try:
        outs = outputs_from_args(rest)
    except BaseException:
        for k in sinks:
            k.close()
        raise
    if outs is not None:
        sinks.append(OutputSetSink(outs))
    return sinks


def make_vmc_sink(args) -> VmcSink | None:
    """The sink for ``--vmc-out`` (None when it is not given); ValueError/ConfigError for bad input."""
    if not getattr(args, "vmc_out", None):
        return None
    host, port = parse_host_port(args.vmc_out)
    _osc()
    mapping = load_mapping(args.vmc_map) if getattr(args, "vmc_map", None) else DEFAULT_MAPPING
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


def main(argv=None) -> int:
    """``python -m animation_client.vmc --stream FILE|- --vmc-out HOST:PORT [--map FILE.toml]``."""
    ap = argparse.ArgumentParser(
        prog="python -m animation_client.vmc", description="Replay a facecast stream file to a VMC receiver."
    )
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--stream", metavar="FILE", help="stream file, or - for stdin")
    src.add_argument("--fap", metavar="FILE.fap", help="play an MPEG-4 FAP file instead")
    ap.add_argument("--speed", type=float, default=1.0, help="playback speed factor (default 1)")
    add_vmc_arguments(ap, standalone=True)
    a = ap.parse_args(argv)
    prog = "animation-client vmc"
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format=f"{prog}: %(message)s")
    if not a.speed > 0:
        print(f"{prog}: error: --speed must be positive, got {a.speed}", file=sys.stderr)
        return 2
    try:
        sink = make_vmc_sink(a)
    except (ValueError, ConfigError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    if sink is None:  # an empty --vmc-out passes argparse's required check
        print(
            f"{prog}: error: --vmc-out is empty: give HOST[:PORT] (default port {DEFAULT_PORT})",
            file=sys.stderr,
        )
        return 2
    sender = sink.sender
    import protocol

    try:
        if a.fap:
            st = _play_fap(a.fap, sender, a.speed)
        else:
            f = sys.stdin.buffer if a.stream == "-" else open(a.stream, "rb")
            with f:
                st = run_vmc_out(f, sender, speed=a.speed)
    except OSError as e:
        print(f"{prog}: error: cannot read {a.stream or a.fap}: {e.strerror or e}", file=sys.stderr)
        return 2
    except protocol.ProtocolError as e:
        print(f"{prog}: error: {a.stream}: {e} (sent {sender.stats.sent} frames before it)", file=sys.stderr)
        return 2
    except ValueError as e:  # FapFormatError
        print(f"{prog}: error: {a.fap}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        sender.close()
    s = sender.stats
    print(
        f"{prog}: sent {s.sent} frames to {a.vmc_out} (largest datagram {s.largest} bytes"
        + (f"; {st.bad_packets} bad packets skipped" if st.bad_packets else "")
        + (
            f"; {st.before_calibration} frames before any calibration skipped"
            if st.before_calibration
            else ""
        )
        + ")",
        file=sys.stderr,
    )
    return 0


def _play_fap(path, sender: VmcSender, speed: float) -> ReplayStats:
    import io

    from protocol.fap import fap_to_stream

    with open(path, encoding="utf-8", errors="replace") as fh:
        text = fh.read()
    return run_vmc_out(
        io.BytesIO(fap_to_stream(text)), sender, speed=speed, clock=sender.clock, sleep=sender.sleep
    )


if __name__ == "__main__":
    raise SystemExit(main())
