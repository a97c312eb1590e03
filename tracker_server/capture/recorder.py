"""``serve --record-video``: keep the camera's frames, so a take can be tracked again offline.

A performer's first session is where the settings are wrong: the colour, the
light, a bead that falls off. With the frames kept, ``tracker-server track`` can
re-run the take with other settings, and a short clip can be shared when asking
for help. Frames are handed over from the tracker thread without waiting; a
thread of its own decodes (when the camera's bytes were kept undecoded) and
encodes them, so a slow disk never holds up tracking. When it falls behind,
frames are dropped and counted, never queued without bound; and the frames a
busy tracker never took from the camera (the gaps in the capture count: the
camera's newest frame overwrote them) are counted as dropped too, since the
video lacks them just the same.

The file is Motion JPEG in AVI (OpenCV's MJPG, quality 95): about 30 kB a
640x480 frame, a megabyte a second at 30 fps, and readable by every player and
by ``track``. It is written under a temporary name and moved into place when
the daemon stops, so a failed run never destroys an earlier recording.
"""

from __future__ import annotations

import logging
import queue
import threading

import numpy as np

from tracker_server.safe_output import PendingOutput

log = logging.getLogger(__name__)
QUEUE_FRAMES = 8  # about a quarter of a second at 30 fps
JPEG_QUALITY = 95


def _image(frame) -> np.ndarray:
    """A BGR image from what capture delivered: an array, or an undecoded camera frame."""
    return frame if isinstance(frame, np.ndarray) else frame.full()


class VideoRecorder:
    """Writes frames to ``path`` from a thread of its own.

    Parameters
    ----------
    path : path-like
        The ``.avi`` file; checked now (a directory, or one that does not exist, is a
        ValueError; an unwritable one OSError), written under a temporary name, readable
        by its owner only, until :meth:`close`.
    fps : float
        Frame rate written into the file.
    """

    def __init__(self, path, fps: float):
        self.pending = PendingOutput(path, private=True)  # a video of the performer's face
        self.pending.open("wb").close()  # created owner-only; the encoder writes over it
        self.fps = float(fps)
        self.written = 0
        self.dropped = 0  # frames captured while recording that are not in the video
        self._last_index: int | None = None
        self.error: str | None = None
        self._q: queue.Queue = queue.Queue(maxsize=QUEUE_FRAMES)
        self._thread = threading.Thread(target=self._run, name="video recorder", daemon=True)
        self._thread.start()

    def put(self, frame, index: int | None = None) -> None:
        """Hand over one captured frame (tracker thread; never blocks). ``index``: its
        capture count; the frames between it and the last one were captured, never
        taken by the tracker, and are missing from the video."""
        if index is not None:
            if self._last_index is not None and index > self._last_index + 1:
                self.dropped += index - self._last_index - 1
            self._last_index = index
        if self.error is not None:
            return
        try:
            self._q.put_nowait(frame)
        except queue.Full:
            self.dropped += 1

    def status(self) -> dict:
        return {
            "path": str(self.pending.path),
            "written": self.written,
            "dropped": self.dropped,
            "error": self.error or "",
        }

    def close(self) -> None:
        """Write what is queued, close the file and move it into place."""
        self._q.put(None)
        self._thread.join(10.0)
        if self.written and self.error is None:
            self.pending.commit()
            log.info(
                "video recording %s closed: %d frames (%d dropped)",
                self.pending.path,
                self.written,
                self.dropped,
            )
        else:
            self.pending.discard()

    def _run(self) -> None:
        import cv2

        writer, size = None, None
        while True:
            frame = self._q.get()
            if frame is None:
                break
            if self.error is not None:
                continue
            try:
                img = _image(frame)
                if writer is not None and img.shape[:2] != size:
                    self.dropped += 1  # the camera changed mode: one video has one size
                    continue
                if writer is None:
                    h, w = size = img.shape[:2]
                    writer = cv2.VideoWriter(
                        str(self.pending.temp), cv2.VideoWriter.fourcc(*"MJPG"), self.fps, (w, h)
                    )
                    if not writer.isOpened():
                        raise OSError(f"cannot write {self.pending.path}")
                    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, JPEG_QUALITY)
                writer.write(img)
                self.written += 1
            except Exception as e:  # a full disk or a broken frame stops the video, not the daemon
                self.error = f"{type(e).__name__}: {e}"
                log.warning("--record-video %s stopped: %s", self.pending.path, self.error)
        if writer is not None:
            writer.release()
