#!/usr/bin/env python3
"""Draw a recorded facecast session as one PNG: parameters, tracking status, losses, latency.

    scripts/plot_session.py session.fcs            # a stream file (tracker-server serve --record)
    scripts/plot_session.py dump.jsonl -o out.png  # animation-client --dump-jsonl, or track --jsonl

Panels, top to bottom: the 20 expression parameters grouped by feature (left
brow, right brow, mouth corners, lips; h solid, v dashed), the tracking status
with predicted markers and lost frames, and the latency series the log has.
Needs matplotlib (``pip install 'facecast[plot]'``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from animation_client.playback.session_log import read_session
from animation_client.playback.session_plot import plot


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("session", type=Path, help="stream file, client --dump-jsonl or track --jsonl")
    ap.add_argument("-o", "--out", type=Path, help="PNG to write (default: SESSION.png)")
    ap.add_argument("--title")
    a = ap.parse_args(argv)
    try:
        s = read_session(a.session)
    except UnicodeDecodeError:
        print(
            f"plot_session: error: {a.session} is neither a facecast stream file nor a JSONL "
            "log (a client --dump-jsonl or tracker-server track --jsonl)",
            file=sys.stderr,
        )
        return 2
    except (OSError, ValueError) as e:
        print(f"plot_session: error: {a.session}: {e}", file=sys.stderr)
        return 2
    if a.out is not None and a.out.is_dir():
        print(f"plot_session: error: -o {a.out} is a directory; give a .png file name", file=sys.stderr)
        return 2
    if len(s) == 0:
        print(f"plot_session: error: {a.session} holds no frames to plot", file=sys.stderr)
        return 2
    out = plot(s, a.out or a.session.with_suffix(a.session.suffix + ".png"), a.title)
    for n in s.notes:
        print(f"plot_session: note: {n}", file=sys.stderr)
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
