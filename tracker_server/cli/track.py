"""``tracker-server track VIDEO --jsonl OUT.jsonl [--config FILE.toml]``: offline tracking.

Processes a video as fast as it decodes (no real-time pacing) and writes one
JSON object per input frame, in order (design.md, "Contract: offline tracking
output")::

    {"frame": 0, "status": "calibrated" | "tracked" | "dropped" | "searching",
     "markers": [[x, y] or null, ... 14], "predicted": [false, ... 14],
     "params": [[h, v] or null, ... 14] or null,
     "head_pose": {...} or null,
     "eyes": {"right": {"openness", "iris": [x, y] or null, "gaze": [yaw, pitch] or null,
              "quality"} or null, "left": ...} or null}

``eyes`` (docs/design.md): openness and gaze as the frame packet carries them (1/200,
0.5 degree), the iris in the eye's own frame (half corner-to-corner distances), null
for an eye not measured this frame, and null for the whole field while no face is
tracked or when the eyes were not found at calibration.

Without ``--config`` the default green bounds are tried first and the bead
colour is learned from the calibration frame if they do not fit; learned bounds
are printed so they can be kept in a config file.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from pathlib import Path

import cv2

from protocol.fap import fap_writer_for
from tracker_server.capture.frames import FrameError, JpegFrame
from tracker_server.capture.sources import MAX_FRAME_SIDE, SourceError, _open_raw_jpeg, check_frame_size
from tracker_server.cli import UserError
from tracker_server.cli.tracker_view import draw_tracker_view
from tracker_server.config import ConfigError, TrackerConfig, load_config
from tracker_server.safe_output import PendingOutput, check_distinct
from tracker_server.vision.waiting import Notice

log = logging.getLogger(__name__)


def add_arguments(p) -> None:
    p.add_argument("video", help="video file to track (any format OpenCV reads)")
    p.add_argument("--jsonl", metavar="OUT.jsonl", help="where to write one JSON object per frame")
    p.add_argument(
        "--fap",
        metavar="OUT.fap",
        help="also (or instead) write an MPEG-4 FAP file (docs/interop.md); one FAP frame per video frame",
    )
    p.add_argument(
        "--config",
        metavar="FILE.toml",
        help="bead colour and tracker options (default: "
        "green beads, colour learned at calibration if they do not fit)",
    )
    p.add_argument(
        "--debug-video",
        metavar="OUT.avi",
        help="also write an annotated video (search regions, markers, labels, dropped frames)",
    )
    p.add_argument("--progress", action="store_true", help="report progress on stderr even for short videos")
    p.add_argument("--max-frames", type=_positive_int, default=None, metavar="N", help="stop after N frames")


def _positive_int(text: str) -> int:
    import argparse

    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {n}")
    return n


def _point(xy):
    x, y = float(xy[0]), float(xy[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        return None
    return [round(x, 3), round(y, 3)]


def _eye(reading, sent) -> dict | None:
    if reading is None or sent is None:
        return None
    return {
        "openness": round(sent.openness, 3),
        "iris": None if reading.iris is None else [round(v, 3) for v in reading.iris],
        "gaze": None if sent.gaze is None else [round(v, 1) for v in sent.gaze],
        "quality": round(reading.quality, 3),
    }


def eyes_record(result) -> dict | None:
    """The ``eyes`` field of one FrameResult: what the packet carries, and the iris."""
    eyes = result.eyes if result.status in ("calibrated", "tracked") else None
    wire = None if result.packet is None else result.packet.eyes
    if eyes is None or wire is None:
        return None
    return {"right": _eye(eyes[0], wire.right), "left": _eye(eyes[1], wire.left)}


def record(result) -> dict:
    """The JSON object of one FrameResult (design.md schema)."""
    params = None
    if result.packet is not None:
        params = result.packet.params
    pose = result.head_pose if result.status in ("calibrated", "tracked") else None
    return {
        "frame": int(result.index),
        "status": result.status,
        "markers": [_point(p) for p in result.markers],
        "predicted": [bool(b) for b in result.predicted],
        "params": params,
        "head_pose": None
        if pose is None
        else {
            "yaw": round(pose.yaw, 3),
            "pitch": round(pose.pitch, 3),
            "roll": round(pose.roll, 3),
            "x": round(pose.x, 2),
            "y": round(pose.y, 2),
            "scale": round(pose.scale, 5),
        },
        "pose_quality": None if pose is None or result.pose_quality is None else result.pose_quality,
        "eyes": eyes_record(result),
    }


def _open_output(pending, encoding="utf-8"):
    try:
        return pending.open("w", encoding=encoding)
    except OSError as e:
        raise UserError(f"{pending.path}: cannot write output ({e.strerror})") from None


def run(args) -> int:
    if args.config:
        try:
            config = load_config(args.config)
        except ConfigError as e:
            raise UserError(str(e)) from None
    else:
        config = TrackerConfig(auto_colour=True)
    if not args.jsonl and not args.fap:
        raise UserError("nothing to write: give --jsonl OUT.jsonl and/or --fap OUT.fap")
    video = Path(args.video)
    if video.is_dir():
        raise UserError(f"{video} is a directory, not a video file")
    if not video.is_file():
        raise UserError(f"{video}: no such video file")
    named = {"--jsonl": args.jsonl, "--fap": args.fap, "--debug-video": args.debug_video}
    try:
        check_distinct({"input video": video}, {k: Path(v) for k, v in named.items() if v})
        pending = {k: PendingOutput(v) for k, v in named.items() if v}
    except ValueError as e:
        raise UserError(str(e)) from None
    for p in pending.values():
        if p.note:
            print(f"track: {p.note}", file=sys.stderr)
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise UserError(f"{video}: cannot open as a video (unknown format or codec)")
    try:
        check_frame_size(
            int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0),
            int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0),
            str(video),
        )
    except SourceError as e:
        cap.release()
        raise UserError(str(e)) from None
    fps = cap.get(cv2.CAP_PROP_FPS)
    fps = fps if fps and 1.0 <= fps <= 1000.0 else 30.0
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    try:
        return _track(args, video, cap, config, fps, total, pending)
    except OSError as e:  # a full disk or a vanished directory while writing
        for p in pending.values():
            p.discard()
        raise UserError(
            f"cannot write the output ({e.strerror or e}); nothing was replaced, "
            "free some space or choose another place"
        ) from None
    except BaseException:
        for p in pending.values():
            p.discard()
        raise
    finally:
        cap.release()


def _track(args, video, cap, config, fps, total, pending) -> int:
    from tracker_server.pipeline import Pipeline

    out = _open_output(pending["--jsonl"]) if "--jsonl" in pending else None
    fap_out = _open_output(pending["--fap"], encoding="ascii") if "--fap" in pending else None
    fap = fap_writer_for(None, fps, video.stem, out=fap_out) if fap_out else None
    pipeline = Pipeline(config, fps=fps)
    # A Motion JPEG video is read as the live file source reads it: its frames undecoded,
    # decoded by the tracker (libjpeg-turbo, around the search regions). FFmpeg's decoder
    # upsamples the chroma otherwise (up to 45 levels apart on real clips), and tracking its
    # pixels gave other bead centres than serving the same video live.
    raw = _open_raw_jpeg(cv2, str(video))
    writer = None
    show_progress = args.progress or total > 300
    counts: dict[str, int] = {}
    t_start = last_report = time.monotonic()
    n = 0
    frame = None
    learned_reported = False
    waiting = Notice()
    try:
        while args.max_frames is None or n < args.max_frames:
            t_us = round(n * 1e6 / fps)
            jpeg = None
            if raw is not None:
                ok, data = raw.read()
                if not ok or data is None:
                    break
                try:
                    jpeg = JpegFrame(data)
                except FrameError as e:
                    result = pipeline.damaged_frame(e)
                else:
                    if jpeg.size is not None and max(jpeg.size) > MAX_FRAME_SIDE:
                        raise UserError(
                            f"{video}: frame {n} is {jpeg.size[0]}x{jpeg.size[1]}, more "
                            f"than {MAX_FRAME_SIDE} pixels per side"
                        )
                    result = pipeline.process(jpeg, t_us)
            else:
                ok, frame = cap.read()
                if not ok:
                    break
                if n == 0 and (frame is None or frame.ndim != 3):
                    raise UserError(f"{video}: frames are not 3-channel colour images")
                if frame.shape[0] > MAX_FRAME_SIDE or frame.shape[1] > MAX_FRAME_SIDE:
                    raise UserError(
                        f"{video}: frame {n} is {frame.shape[1]}x{frame.shape[0]}, more "
                        f"than {MAX_FRAME_SIDE} pixels per side"
                    )
                result = pipeline.process(frame, t_us)
            if out is not None:
                out.write(json.dumps(record(result), separators=(",", ":")) + "\n")
            if fap is not None:
                fap.add(result.packet, calibration=pipeline.calibration)
            counts[result.status] = counts.get(result.status, 0) + 1
            if pipeline.learned_bounds is not None and not learned_reported:
                b = pipeline.learned_bounds
                print(
                    f"learned bead colour; keep it in your config:\n  [markers]\n"
                    f"  hsv_low = {list(b.low)}\n  hsv_high = {list(b.high)}",
                    file=sys.stderr,
                )
                learned_reported = True
            if result.status == "calibrated":
                log.info("frame %d: calibrated (epoch %d)", result.index, pipeline.epoch)
                waiting.reset()
            elif result.status == "searching" and result.reason.startswith("looking for"):
                line = waiting.update(result.reason, n / fps)  # video time: same lines every run
                if line:
                    print(f"track: frame {n}: {line}", file=sys.stderr)
            if args.debug_video and jpeg is not None:
                try:
                    frame = jpeg.full()
                except FrameError:
                    frame = None
            if args.debug_video and frame is not None:
                if writer is None:
                    h, w = frame.shape[:2]
                    writer = cv2.VideoWriter(
                        str(pending["--debug-video"].temp), cv2.VideoWriter.fourcc(*"FFV1"), fps, (w, h)
                    )
                    if not writer.isOpened():
                        raise UserError(
                            f"{args.debug_video}: cannot write a video there (give it an .avi name)"
                        )
                writer.write(draw_tracker_view(frame, result, frame_number=True))
            n += 1
            now = time.monotonic()
            if show_progress and now - last_report >= 2.0:
                of = f"/{total}" if total else ""
                print(f"track: frame {n}{of}, {n / (now - t_start):.0f} frames/s", file=sys.stderr)
                last_report = now
    except KeyboardInterrupt:
        print(f"track: interrupted after {n} frames; keeping what was tracked", file=sys.stderr)
    finally:
        if raw is not None:
            raw.release()
        if out is not None:
            out.close()
        if fap is not None:
            fap.close()  # also on interruption: the frames tracked so far make a valid file
        if fap_out is not None:
            fap_out.close()
        if writer is not None:
            writer.release()
    if n == 0:
        raise UserError(f"{video}: no frames could be decoded")
    for p in pending.values():
        p.commit()
    if pipeline.calibration is None:
        last = "never calibrated"
        print(
            f"track: warning: {last}; is the bead colour right? (--config, see docs/tracker.md)",
            file=sys.stderr,
        )
    summary = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
    dest = " and ".join(str(d) for d in (args.jsonl, args.fap) if d)
    print(f"track: {n} frames ({summary}) -> {dest}", file=sys.stderr)
    return 0
