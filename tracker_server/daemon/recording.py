"""What the daemon keeps on disk: the stream recording, the camera video, the learned config.

:class:`Recorder` is fed on the tracker thread and never stops it: a full disk
stops the recording (logged once), not the daemon. The stream file gets every
calibration before any frame of its epoch and every frame as the room gets it
(signed under the session's stream key, so a recording never verifies in a
live session); it is flushed about once a second. The video goes to the
``VideoRecorder``'s own thread, which drops rather than queues. At each
calibration the bead colour and settings the pipeline used can be written as a
TOML config (``serve --write-config``), whole or not at all.

The stream file is written under a temporary name until the daemon listens
(``pending``): :meth:`commit` then gives it its real name, :meth:`discard`
leaves an earlier recording of that name intact after a failed start.
"""

from __future__ import annotations

import logging
import os
import time
from typing import TYPE_CHECKING, Any, BinaryIO

import protocol
from protocol import CalibrationPacket
from tracker_server.capture.sources import FrameClock

if TYPE_CHECKING:
    from tracker_server.capture.recorder import VideoRecorder
    from tracker_server.safe_output import PendingOutput

log = logging.getLogger("tracker_server.daemon")  # one log name for the daemon

FLUSH_INTERVAL_S = 1.0  # the stream file is flushed about this often


class Recorder:
    """The stream file, the video and the config file of one daemon run (each optional).

    Parameters
    ----------
    clock : FrameClock
        Time stamps of the stream records.
    record : binary file or None
        Open stream file: every calibration and frame sent is appended.
    record_name : str
        Its name, for the log and the status.
    pending : PendingOutput or None
        The stream file's temporary name, committed by :meth:`commit`.
    video : VideoRecorder or None
        Gets every image the tracker takes (``serve --record-video``).
    write_config : path-like or None
        Where to save the bead colour and settings at each calibration (``serve --write-config``).
    """

    def __init__(
        self,
        clock: FrameClock,
        *,
        record: BinaryIO | None = None,
        record_name: str = "",
        pending: PendingOutput | None = None,
        video: VideoRecorder | None = None,
        write_config: str | os.PathLike[str] | None = None,
    ):
        self.clock = clock
        self.name = record_name
        self.video = video
        self.write_config = write_config
        self._file = record
        self._pending = pending
        self._writer = protocol.StreamWriter(record, flush_each=False) if record is not None else None
        self._last_flush = time.monotonic()
        self._closed = False

    @property
    def recording(self) -> bool:
        """True while the stream file is being written."""
        return self._writer is not None

    # ------------------------------------------------------------------ start (loop)

    def commit(self) -> None:
        """The daemon is listening: the stream file takes its real name."""
        if self._pending is not None:
            self._pending.commit()

    def discard(self) -> None:
        """The daemon did not start: drop the stream file, keep any earlier one."""
        if self._pending is not None:
            self._pending.discard()

    # ------------------------------------------------------------------ tracker thread

    def on_image(self, image: Any, index: int | None = None) -> None:
        """One captured image, for the video (never waits: a slow disk drops frames);
        ``index`` its capture count, whose gaps are frames the tracker never took."""
        if self.video is not None:
            self.video.put(image, index)

    def on_calibration(self, cal: CalibrationPacket, pipeline: object) -> None:
        """A new calibration: the config file (from ``pipeline``'s settings), then the stream."""
        if self.write_config is not None:
            self._write_config(cal, pipeline)
        if self._writer is not None:
            try:
                self._writer.write(protocol.encode(cal), self.clock.now_us())
            except OSError as e:  # a full disk stops the recording, not the daemon
                self._failed(e)

    def on_frame(self, data: bytes) -> None:
        """One frame's stream bytes."""
        writer = self._writer
        if writer is None:
            return
        try:
            writer.write(data, self.clock.now_us())
            if time.monotonic() - self._last_flush > FLUSH_INTERVAL_S:
                self._last_flush = time.monotonic()
                writer.flush()
        except OSError as e:  # a full disk stops the recording, not the daemon
            self._failed(e)

    def _write_config(self, cal: CalibrationPacket, pipeline: object) -> None:
        """Keep the settings and the bead colour this calibration used."""
        from tracker_server.config import save_config
        from tracker_server.pipeline import Pipeline

        if not isinstance(pipeline, Pipeline):  # a stand-in for the pipeline has no settings
            return
        try:
            save_config(
                self.write_config,
                pipeline.config,
                pipeline.bead_colour(),
                note=f"written by tracker-server serve at calibration (epoch "
                f"{cal.epoch}); use it with --config",
            )
        except OSError as e:  # the daemon goes on; the user learns why the file is missing
            log.warning("--write-config %s: cannot write it (%s)", self.write_config, e.strerror)
            return
        log.info("bead colour and settings written to %s (use it with --config)", self.write_config)

    def _failed(self, e: OSError) -> None:
        log.error("recording %s failed, stopped: %s", self.name, e.strerror or e)
        self._writer = None
        if self._file is not None:
            try:
                self._file.close()
            except OSError:
                pass

    # ------------------------------------------------------------------ end (after the threads)

    def close(self) -> None:
        """Finish the video, flush and close the stream file (blocking: off the loop)."""
        if self._closed:
            return
        self._closed = True
        if self.video is not None:
            self.video.close()
        if self._writer is not None and self._file is not None:
            try:
                self._writer.flush()
                self._file.close()
                log.info("recording %s closed: %d packets", self.name or "stream", self._writer.records)
                self._writer = None
            except OSError as e:
                self._failed(e)

    def status(self) -> dict[str, Any]:
        """The status fields of the recordings."""
        fields: dict[str, Any] = {"recording": self.name}
        if self.video is not None:
            fields["recording_video"] = self.video.status()
        return fields
