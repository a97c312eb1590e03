#!/usr/bin/env python3
"""Draw the bead guide picture: where the 14 beads go, named in the performer's terms.

The picture itself (the synthetic performer's neutral face, each bead ringed and
named) is drawn by tracker_server.synthetic.bead_guide; this is its command line.

    python scripts/make_bead_guide.py [--out docs/beads.png] [--size 560]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2

from tracker_server.synthetic.bead_guide import render_guide

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--out",
        default=str(ROOT / "docs" / "beads.png"),
        metavar="FILE.png",
        help="where to write the picture (default docs/beads.png)",
    )
    ap.add_argument(
        "--size", type=int, default=560, metavar="PX", help="height of the face panel in pixels (default 560)"
    )
    args = ap.parse_args(argv)
    out = Path(args.out)
    if not out.parent.is_dir():
        print(f"make_bead_guide: directory {out.parent} does not exist", file=sys.stderr)
        return 2
    try:
        img = render_guide(args.size)
    except ValueError as e:
        print(f"make_bead_guide: {e}", file=sys.stderr)
        return 2
    if not cv2.imwrite(str(out), img, [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        print(f"make_bead_guide: cannot write {out}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
