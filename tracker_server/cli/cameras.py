"""``tracker-server cameras``: list the cameras this machine has and the ``--source`` that opens each.

tracker-server cameras
webcam:0   Integrated Camera (DirectShow)
webcam:1   USB Video Device (DirectShow)
"""

from __future__ import annotations

import sys


def add_arguments(p) -> None:
    p.add_argument("--json", action="store_true", help="print the list as JSON")


def run(args) -> int:
    from tracker_server.capture.backend import LABELS, list_cameras, platform_apis

    cams = list_cameras()
    if args.json:
        import json

        print(json.dumps(cams, indent=2))
        return 0
    if not cams:
        apis = ", ".join(LABELS[a] for a in platform_apis())
        print(
            f"tracker-server cameras: no cameras found through {apis}; is one plugged in and "
            "not in use by another program?",
            file=sys.stderr,
        )
        return 1
    width = max(len(c["source"]) for c in cams)
    for c in cams:
        print(f"{c['source']:<{width}}  {c['name']} ({c['api']})")
    return 0
