"""``tracker-server to-fap STREAM OUT.fap``: convert a recorded facecast stream to an MPEG-4 FAP file."""

from __future__ import annotations

import sys
from pathlib import Path

from protocol.errors import ProtocolError
from protocol.fap import stream_to_fap
from tracker_server.cli import UserError
from tracker_server.safe_output import check_distinct


def add_arguments(p) -> None:
    p.add_argument("stream", help="stream file (scripts/synthetic_stream.py, a recording) or - for stdin")
    p.add_argument("out", type=Path, help="FAP file to write (text, MPEG-4 FAP 2.1 format)")
    p.add_argument("--name", metavar="TEXT", help="name in the FAP header (default: the output file's stem)")
    p.add_argument(
        "--fps", type=float, metavar="FPS", help="FAP frame rate (default: the stream's frame rate)"
    )
    p.add_argument(
        "--mirror",
        action="store_true",
        help="the camera mirrors its image (image left is the performer's left)",
    )


def run(args) -> int:
    if args.fps is not None and not args.fps > 0:
        raise UserError(f"--fps must be positive, got {args.fps}")
    if args.stream != "-":
        try:
            check_distinct({"input stream": Path(args.stream)}, {"the output": args.out})
        except ValueError as e:
            raise UserError(str(e)) from None
    name = args.name or args.out.stem
    try:
        src = sys.stdin.buffer if args.stream == "-" else open(args.stream, "rb")
    except OSError as e:
        raise UserError(f"cannot open stream {args.stream}: {e.strerror or e}") from None
    try:
        import io

        buf = io.StringIO()
        w = stream_to_fap(
            src,
            buf,
            name=name,
            fps=args.fps,
            mirror=args.mirror,
            on_truncated=lambda e: print(f"tracker-server to-fap: warning: {e}", file=sys.stderr),
        )
    except ProtocolError as e:
        raise UserError(f"{args.stream} is not a readable facecast stream: {e}; nothing written") from None
    finally:
        if src is not sys.stdin.buffer:
            src.close()
    if w.count == 0:
        raise UserError(f"{args.stream} has no frames after a calibration; nothing written")
    from facecast_common.safe_output import write_atomic

    try:
        write_atomic(args.out, buf.getvalue())
    except OSError as e:
        raise UserError(f"cannot write {args.out}: {e.strerror or e}") from None
    except ValueError as e:  # a directory, a link or a file of another user
        raise UserError(f"cannot write {args.out}: {e}") from None
    print(f"wrote {args.out}: {w.count} frames at {w.file.fps:g} fps", file=sys.stderr)
    return 0
