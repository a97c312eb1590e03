#!/usr/bin/env python3
"""Make the pictures of docs/first-session.md from a clip standing in for the camera.

The preview while it looks for the beads and while it tracks them, and the
client's overlay showing the daemon's reason and the recalibration countdown
after R (a real daemon serving the clip; see facecast_demo.first_session).

    python scripts/make_first_session_shots.py                      # the fixtures in tests/data
    python scripts/make_first_session_shots.py DIR --clip man_smile_red.avi --out docs/first-session
    xvfb-run -a python scripts/make_first_session_shots.py ... --window   # the client on Xvfb's display

Without --config the bead colour is learned, as the preview and serve do without one.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2

from facecast_demo.first_session import client_pictures, preview_pictures, scaled

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CLIPS = ("blue_appears.avi", "man_smile_red.avi", "green_smile.avi")


def _hold(clip: Path) -> int:
    """How often to show each frame so that a clip of a few stills plays like a camera."""
    cap = cv2.VideoCapture(str(clip))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    cap.release()
    return 1 if n >= 30 else max(1, 30 // max(1, n))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "clips",
        nargs="?",
        default=str(ROOT / "tests" / "data"),
        metavar="CLIPS_DIR",
        help="folder of clips (default tests/data, the small real-face fixtures)",
    )
    ap.add_argument(
        "--clip",
        metavar="NAME.avi",
        help=f"which clip in CLIPS_DIR (default the first there of {', '.join(DEFAULT_CLIPS)})",
    )
    ap.add_argument("--config", metavar="FILE.toml", help="tracker config (default: learn the bead colour)")
    ap.add_argument(
        "--out", default=str(ROOT / "docs" / "first-session"), metavar="DIR", help="where the PNGs go"
    )
    ap.add_argument(
        "--width", type=int, default=480, metavar="PX", help="preview pictures' width (default 480)"
    )
    ap.add_argument("--size", type=int, default=320, metavar="PX", help="client face size (default 320)")
    ap.add_argument(
        "--window", action="store_true", help="the client in a real window on $DISPLAY (e.g. Xvfb)"
    )
    ap.add_argument("--no-client", action="store_true", help="only the preview pictures")
    args = ap.parse_args(argv)

    clips = Path(args.clips)
    names = [args.clip] if args.clip else [n for n in DEFAULT_CLIPS if (clips / n).is_file()][:1]
    if not names or not (clips / names[0]).is_file():
        print(
            f"make_first_session_shots: no clip {args.clip or ' or '.join(DEFAULT_CLIPS)} in {clips}",
            file=sys.stderr,
        )
        return 2
    clip = clips / names[0]
    config = Path(args.config) if args.config else None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    written = []

    pictures = preview_pictures(clip, config, hold=_hold(clip))
    for name in ("searching", "tracking"):
        if name not in pictures:
            print(
                f"make_first_session_shots: the preview never showed {name!r} on {clip.name}", file=sys.stderr
            )
            continue
        path = out / f"preview_{name}.png"
        cv2.imwrite(str(path), scaled(pictures[name], args.width), [cv2.IMWRITE_PNG_COMPRESSION, 9])
        written.append(path)

    if not args.no_client:
        with tempfile.TemporaryDirectory() as tmp:
            shots = client_pictures(clip, Path(tmp), config, size=args.size, window=args.window, say=print)
        for name in ("reason", "countdown"):
            if name not in shots:
                print(f"make_first_session_shots: the client never showed the {name}", file=sys.stderr)
                continue
            path = out / f"client_{name}.png"
            cv2.imwrite(
                str(path), cv2.cvtColor(shots[name], cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9]
            )
            written.append(path)

    for path in written:
        print(f"{path} ({path.stat().st_size // 1024} KB)")
    return 0 if len(written) == (2 if args.no_client else 4) else 1


if __name__ == "__main__":
    sys.exit(main())
