#!/usr/bin/env python3
"""Regenerate tests/golden/vectors.json (and room_vectors.json) from protocol/vectors.py.

Only run this when the wire format changes on purpose (with a version bump);
the test suite checks that the encoder still produces exactly these bytes.
``--check`` compares instead of writing (exit 1 when the vectors differ).
room_vectors.json holds the rooms' keys and calibration proofs (docs/rooms.md).
"""

import argparse
import json
import sys
from pathlib import Path

import protocol
from protocol.vectors import cases, room_cases

ROOT = Path(__file__).resolve().parent.parent

PATH = ROOT / "tests" / "golden" / "vectors.json"
ROOM_PATH = ROOT / "tests" / "golden" / "room_vectors.json"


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
    out = Path(args.out)
    files = [(out, vectors()), (out.with_name(ROOM_PATH.name), room_cases())]
    status = 0
    for path, doc in files:
        text = json.dumps(doc, indent=1, sort_keys=True) + "\n"
        if args.check:
            same = path.is_file() and path.read_text() == text
            print(f"{path}: {'up to date' if same else 'differs from the encoder'}")
            status |= 0 if same else 1
            continue
        path.write_text(text)
        print(f"wrote {len(doc)} vectors to {path}")
    return status


if __name__ == "__main__":
    sys.exit(main())
