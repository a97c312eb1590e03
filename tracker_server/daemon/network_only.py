"""A daemon with a stand-in tracker: the session and fan-out path alone, deterministic.

Network tests and ``scripts/bench_daemon.py --network-only`` are about
sessions and fan-out, not vision, so they run the real :class:`Daemon` over a
tiny source (8x8 images, failures on demand) and a stand-in pipeline with the
real :class:`~tracker_server.pipeline.Pipeline`'s surface that calibrates on the
first frame and on request and then plays scripted expression parameters.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass

import numpy as np

import protocol
from protocol import CalibrationPacket
from protocol.layout import STANDARD_NEUTRAL
from tracker_server.capture.sources import CaptureThread, FrameClock, Source, SourceError, _Pacer
from tracker_server.daemon.service import Daemon
from tracker_server.daemon.session_server import Limits
from tracker_server.synthetic.expressions import ExpressionScript

NEUTRAL = STANDARD_NEUTRAL


class FakeSource(Source):
    """8x8 frames paced at ``fps``; ``broken`` (shared Event) makes reads and re-opens fail."""

    def __init__(self, fps: float = 60.0, broken: threading.Event | None = None):
        self.description = "fake:test"
        self.fps = fps
        self.broken = broken or threading.Event()
        self._pacer = _Pacer(fps)
        self._i = 0

    def read(self):
        if self.broken.is_set():
            raise SourceError("fake:test stopped delivering frames (unplugged)")
        img = np.full((8, 8, 3), self._i % 256, np.uint8)
        self._i += 1
        return img, self._pacer.wait()


@dataclass(frozen=True)
class FakeResult:
    index: int
    status: str
    markers: np.ndarray
    predicted: np.ndarray
    params: np.ndarray | None
    packet: protocol.FramePacket | None
    new_calibration: CalibrationPacket | None
    reason: str = ""
    pose_quality: float | None = None
    pose_unsure: bool = False


class FakePipeline:
    """Calibrates on the first frame and on request (epoch + 1); then scripted parameters."""

    def __init__(self, session_id: bytes, *, delay: float = 0.0, extras: bool = False):
        self.session_id = session_id
        # extras: every frame also carries a head pose, eyes and, on odd frames, the
        # pose-unsure flag, for the tests of the negotiated frame parts
        self.extras = extras
        self.calibration: CalibrationPacket | None = None
        self._recal = True
        self._epoch = -1
        self._i = 0
        self._seq = 0
        self.script = ExpressionScript(seed=1, duration=600)
        self.delay = delay
        self.t0: int | None = None

    def request_recalibration(self):
        self._recal = True

    def process(self, image, t_us):
        if self.delay:
            time.sleep(self.delay)
        i, self._i = self._i, self._i + 1
        new = None
        status = "tracked"
        if self._recal:
            self._recal = False
            self._epoch += 1
            self.t0 = t_us
            new = self.calibration = CalibrationPacket.from_neutral(
                self.session_id,
                self._epoch,
                (image.shape[1], image.shape[0]),
                NEUTRAL,
                tracker="fake",
                tracker_version="1",
                time_base_us=t_us,
            )
            status = "calibrated"
        params = self.script.params((t_us - self.t0) / 1e6)
        if self.extras:
            pkt = protocol.FramePacket.from_params(
                self._seq,
                t_us,
                self._epoch,
                params,
                head_pose=protocol.HeadPose(yaw=(i % 20) - 10.0),
                eyes=protocol.Eyes(protocol.EyeState(0.8, (i % 10 - 5.0, 2.0)), protocol.EyeState(0.1)),
                pose_unsure=bool(i % 2),
            )
        else:
            pkt = protocol.FramePacket.from_params(self._seq, t_us, self._epoch, params)
        self._seq += 1
        return FakeResult(i, status, NEUTRAL.copy(), np.zeros(14, bool), params, pkt, new)


def make_daemon(
    *,
    psk=None,
    fps=60.0,
    max_clients=32,
    broken=None,
    limits=None,
    record=None,
    backoff=(0.05, 0.2),
    send_delay_ms=0.0,
    pipeline_delay=0.0,
    recalibrate_countdown_s=0.0,
    extras=False,
) -> Daemon:
    sid = os.urandom(8)
    broken = broken or threading.Event()
    clock = FrameClock()
    src = FakeSource(fps, broken)

    def reopen():
        if broken.is_set():
            raise SourceError("fake:test is not there")
        return FakeSource(fps, broken)

    cap = CaptureThread(src, reopen, clock=clock, backoff=backoff)
    lim = limits or Limits(
        max_clients=max_clients, handshake_timeout=1.0, message_timeout=1.0, close_grace=0.5
    )
    return Daemon(
        cap,
        FakePipeline(sid, delay=pipeline_delay, extras=extras),
        session_id=sid,
        psk=psk,
        limits=lim,
        record=record,
        record_name="test.stream" if record else "",
        send_delay_ms=send_delay_ms,
        recalibrate_countdown_s=recalibrate_countdown_s,
    )
