#!/usr/bin/env python3
"""Regenerate tests/golden/vectors.json from protocol/vectors.py.

Only run this when the wire format changes on purpose (with a version bump);
the test suite checks that the encoder still produces exactly these bytes.
``--check`` compares instead of writing (exit 1 when the vectors differ).
"""

import argparse
import json
import sys
from pathlib import Path

import protocol
from protocol.vectors import cases

ROOT = Path(__file__).resolve().parent.parent

PATH = ROOT / "tests" / "golden" / "vectors.json"


def vectors() -> dict:
    """Each case's name and its encoding in hex."""
    return {name: protocol.encode(pkt).hex() for name, pkt in cases().items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--check", action="store_true", help="only compare the encoder's bytes with the stored vectors"
    )
    ap.add_argument(
        "--out",
        default=str(PATH),
        metavar="FILE.json",
        help=f"where to write (default {PATH.relative_to(ROOT)})",
    )
    args = ap.parse_args(argv)
    text = json.dumps(vectors(), indent=1, sort_keys=True) + "\n"
    out = Path(args.out)
    if args.check:
        same = out.is_file() and out.read_text() == text
        print(f"{out}: {'up to date' if same else 'differs from the encoder'}")
        return 0 if same else 1
    out.write_text(text)
    print(f"wrote {len(json.loads(text))} vectors to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
