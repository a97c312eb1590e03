"""Avatar-app outputs the tracker daemon feeds: paced, non-blocking, each in its own thread.

The daemon hands every tracked frame to :meth:`OutputSet.offer` from its
tracker thread. That call only stores the frame in each output's bounded
queue (two frames; when full the oldest is dropped and counted) and returns:
mapping, encoding and sending happen in the output's own thread, so a slow,
dead or unreachable receiver can never delay the tracker or the facecast
clients. UDP outputs keep at least ``min_interval`` between datagrams (never
a burst into a receiver's socket buffer) and send on a non-blocking socket; a
failed send is counted and reported as one warning line at most every 10 s.

Outputs: :class:`UdpOutput` with :class:`VmcEncoder` (VMC protocol),
:class:`IfmFrameEncoder` (iFacialMocap) or
:class:`interop.livelink.LiveLinkEncoder` (Live Link Face, for Unreal), and
:class:`interop.vtube_studio.VtsOutput` (VTube Studio plugin). Each sends only
what was measured (:mod:`interop.measured`).
"""

from __future__ import annotations

import collections
import logging
import math
import os
import socket
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from facecast_common.rate_limit import RateLimitedWarning

from .blendshapes import DEFAULT_MAPPING, Mapping
from .measured import OutputFrame

__all__ = [
    "OutputFrame",
    "OutputSet",
    "OutputSpec",
    "UdpOutput",
    "VmcEncoder",
    "IfmFrameEncoder",
    "outputs_from_spec",
]

log = logging.getLogger("interop.outputs")

QUEUE_FRAMES = 2


class VmcEncoder:
    """Frames -> VMC bundles (interop.vmc), with the mapping of the output."""

    protocol = "VMC"

    def __init__(self, mapping: Mapping = DEFAULT_MAPPING):
        from . import vmc

        vmc._osc()  # python-osc missing is a start-up error, not a per-frame one
        self.mapping = mapping
        self._frames = vmc.VmcFrames(mapping)

    def encode(self, frame: OutputFrame) -> bytes | None:
        return self._frames.encode(frame)


class IfmFrameEncoder:
    """Frames -> iFacialMocap datagrams."""

    protocol = "iFacialMocap"

    def __init__(self, mapping: Mapping = DEFAULT_MAPPING):
        from .ifacialmocap import IfmEncoder

        self._enc = IfmEncoder(mapping)

    def encode(self, frame: OutputFrame) -> bytes | None:
        return self._enc.encode(
            frame.params,
            frame.head_pose,
            eyes=frame.eyes,
            predicted=frame.predicted,
            pose_unsure=frame.pose_unsure,
            t=frame.t,
        )


@dataclass
class UdpStats:
    offered: int = 0
    sent: int = 0
    bytes: int = 0
    largest: int = 0
    dropped: int = 0  # overwritten in the queue before the thread took them
    skipped: int = 0  # the encoder had nothing to send (e.g. nothing tracked)
    send_errors: int = 0
    encode_errors: int = 0


class UdpOutput:
    """One UDP receiver fed by its own thread from a bounded queue."""

    def __init__(
        self,
        host: str,
        port: int,
        encoder,
        *,
        min_interval: float = 1 / 240,
        clock=time.monotonic,
        sleep=None,
    ):
        try:
            info = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        except socket.gaierror as e:
            raise ValueError(f"cannot resolve {encoder.protocol} receiver {host!r}: {e.strerror}") from None
        family, _, _, _, address = info[0]
        self.address = address
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.encoder = encoder
        self.name = f"{encoder.protocol} {host}:{port}"
        self.min_interval = min_interval
        self.clock = clock
        self.stats = UdpStats()
        self.warn = RateLimitedWarning(log, self.name)
        self._queue: collections.deque = collections.deque(maxlen=QUEUE_FRAMES)
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._sleep = sleep or self._stop.wait
        self._last = -math.inf
        self._thread = threading.Thread(target=self._run, name=f"output {self.name}", daemon=True)

    def describe(self) -> str:
        return self.name

    def start(self) -> None:
        self._thread.start()

    def offer(self, frame: OutputFrame) -> None:
        with self._cond:
            if len(self._queue) == QUEUE_FRAMES:
                self.stats.dropped += 1
            self._queue.append(frame)
            self.stats.offered += 1
            self._cond.notify()

    def close(self, timeout: float = 2.0) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify()
        if self._thread.is_alive():
            self._thread.join(timeout)
        self.sock.close()

    def status(self) -> dict:
        s = self.stats
        return {
            "sent": s.sent,
            "dropped": s.dropped,
            "skipped": s.skipped,
            "send_errors": s.send_errors,
            "largest": s.largest,
        }

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._cond:
                while not self._queue and not self._stop.is_set():
                    self._cond.wait(0.5)
                if self._stop.is_set():
                    return
                frame = self._queue.popleft()
            self.send(frame)

    def send(self, frame: OutputFrame) -> int:
        """Encode and send one frame now (paced); returns the datagram size, 0 if nothing went."""
        try:
            data = self.encoder.encode(frame)
        except Exception as e:  # an encoder bug costs a frame, not the output
            self.stats.encode_errors += 1
            self.warn(f"cannot encode a frame: {type(e).__name__}: {e}")
            return 0
        if not data:
            self.stats.skipped += 1
            return 0
        wait = self._last + self.min_interval - self.clock()
        if wait > 0:
            self._sleep(wait)
        self._last = self.clock()
        try:
            self.sock.sendto(data, self.address)
        except OSError as e:
            # Nobody listening (ICMP port unreachable), buffer full, network down: the
            # frame is lost, the next one is tried; UDP receivers may start at any time.
            self.stats.send_errors += 1
            self.warn(f"send failed: {e.strerror or e} (is the receiver running?)")
            return 0
        if self.stats.send_errors:
            self.warn.reset()
        s = self.stats
        s.sent += 1
        s.bytes += len(data)
        s.largest = max(s.largest, len(data))
        return len(data)


class Output(Protocol):
    """One avatar-app output as :class:`OutputSet` drives it (:class:`UdpOutput`, the
    VTube Studio plugin): ``offer`` never blocks; the sending is the output's own thread's."""

    def describe(self) -> str: ...
    def start(self) -> None: ...
    def offer(self, frame: OutputFrame) -> None: ...
    def close(self) -> None: ...
    def status(self) -> dict: ...


class OutputSet:
    """All of the daemon's outputs; the one object its tracker thread talks to."""

    def __init__(self, outputs: Iterable[Output]):
        self.outputs = list(outputs)
        self._t0: int | None = None
        self.image_size: tuple[int, int] | None = None

    def start(self) -> None:
        for o in self.outputs:
            o.start()
            log.info("output: %s", o.describe())

    def offer(self, packet, t_us: int, calibration=None) -> None:
        """Hand one frame packet (protocol.FramePacket) to every output; never blocks.

        ``t_us`` is the frame's capture time on the daemon's 64-bit clock (not the
        packet's wrapping 32-bit field); outputs see seconds since the first frame.
        """
        if self._t0 is None:
            self._t0 = t_us
        if calibration is not None:
            self.image_size = tuple(calibration.image_size)
        frame = OutputFrame.from_packet(packet, (t_us - self._t0) / 1e6, self.image_size, t_us)
        for o in self.outputs:
            o.offer(frame)

    def close(self) -> None:
        for o in self.outputs:
            try:
                o.close()
            except Exception as e:
                log.warning("output %s did not close cleanly: %s", o.describe(), e)

    def status(self) -> dict:
        return {o.describe(): o.status() for o in self.outputs}

    def __len__(self) -> int:
        return len(self.outputs)


# --------------------------------------------------------------------------- what was asked for


@dataclass(frozen=True)
class OutputSpec:
    """The avatar-app outputs asked for: receivers as typed (``HOST[:PORT]``), and their options.

    The command lines fill it (interop.cli); :func:`outputs_from_spec` checks and opens it.
    ``livelink_subject`` and ``livelink_fps`` None mean the Live Link defaults.
    """

    vmc_out: tuple[str, ...] = ()
    ifm_out: tuple[str, ...] = ()
    vts: tuple[str, ...] = ()
    vts_token: str | None = None
    livelink_out: tuple[str, ...] = ()
    livelink_subject: str | None = None
    livelink_fps: float | None = None
    output_map: str | None = None

    def __bool__(self) -> bool:
        return bool(self.vmc_out or self.ifm_out or self.vts or self.livelink_out)


def outputs_from_spec(spec: OutputSpec) -> OutputSet | None:
    """The outputs asked for (None when none); ValueError/ConfigError with a one-line message
    naming the flag."""
    from . import ifacialmocap, livelink, vtube_studio
    from . import vmc as vmc_mod
    from .blendshapes import load_mapping

    vmc_out, ifm_out, vts, livelink_out = spec.vmc_out, spec.ifm_out, spec.vts, spec.livelink_out
    if not spec:
        return None
    path = spec.output_map
    mapping = load_mapping(path) if path else DEFAULT_MAPPING
    seen = set()
    outs: list[Output] = []

    def target(text, port, flag):
        try:
            host, p = vmc_mod.parse_host_port(text, port)
        except ValueError as e:
            raise ValueError(f"{flag} {text!r}: {e}") from None
        if (flag, host, p) in seen:
            raise ValueError(f"{flag} {host}:{p} is given twice")
        seen.add((flag, host, p))
        return host, p

    try:
        for text in vmc_out:
            host, port = target(text, vmc_mod.DEFAULT_PORT, "--vmc-out")
            outs.append(UdpOutput(host, port, VmcEncoder(mapping)))
        for text in ifm_out:
            host, port = target(text, ifacialmocap.DEFAULT_PORT, "--ifm-out")
            outs.append(UdpOutput(host, port, IfmFrameEncoder(mapping)))
        given = spec.livelink_subject, spec.livelink_fps
        subject = livelink.DEFAULT_SUBJECT if given[0] is None else str(given[0])
        fps = float(livelink.DEFAULT_FPS if given[1] is None else given[1])
        if livelink_out:
            try:
                livelink.check_subject(subject)
            except ValueError as e:
                raise ValueError(f"--livelink-subject: {e}") from None
            try:
                livelink.frame_rate(fps)
            except ValueError as e:
                raise ValueError(f"--livelink-fps: {e}") from None
        for text in livelink_out:
            host, port = target(text, livelink.DEFAULT_PORT, "--livelink-out")
            outs.append(UdpOutput(host, port, livelink.LiveLinkEncoder(mapping, subject, fps=fps)))
        token = spec.vts_token
        if vts and token and os.path.exists(token) and not os.path.isfile(token):
            raise ValueError(
                f"--vts-token {token}: not a regular file; give the path of a file "
                "facecast may create (it keeps the VTube Studio token there)"
            )
        for text in vts:
            host, port = target(text, vtube_studio.DEFAULT_PORT, "--vts")
            outs.append(
                vtube_studio.VtsOutput(host, port, mapping, token_path=Path(token) if token else None)
            )
    except BaseException:
        for o in outs:
            if isinstance(o, UdpOutput):
                o.sock.close()
        raise
    return OutputSet(outs)
