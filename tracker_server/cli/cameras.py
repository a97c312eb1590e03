"""``tracker-server cameras``: the cameras this machine has, the ``--source`` that opens each, and its modes.

tracker-server cameras
webcam:0  Integrated Camera (V4L2)
  MJPG 1920x1080 1280x720 640x480* @ 30 fps
  YUYV 640x480* 320x240 @ 30 fps; 1280x720 @ 10 fps
* the mode tracker-server serve opens with its defaults (MJPG near 640x480 at 30 fps; ...)

On Linux the modes are every format, size and rate the device offers (V4L2,
through linuxpy); elsewhere only the mode the camera opens in is known, and
the line says "current mode". A camera that cannot be asked says
"(modes unknown: why)" and the others are still listed. With no camera at all
the exit status is 1, the list printed or not: ``--json`` prints ``[]`` and says
why on stderr, so a script sees the same answer as a person.
"""

from __future__ import annotations

import sys

# What ``tracker-server serve`` asks a camera for unless told otherwise (its --size, --fps and
# --no-mjpg defaults); the listing marks the mode that request gets.
SERVE_SIZE, SERVE_FPS, SERVE_MJPG = (640, 480), 30.0, True


def add_arguments(p) -> None:
    p.add_argument(
        "--json",
        action="store_true",
        help="print the list as JSON: per camera its source, name, api, modes "
        "[{format, width, height, fps: [...]}], modes_kind (offered, current or unknown), "
        "modes_note and tracking_mode",
    )


def run(args) -> int:
    from tracker_server.capture.backend import (
        LABELS,
        camera_modes,
        list_cameras,
        platform_apis,
        tracking_mode,
    )

    cams = []
    for cam in list_cameras():
        entry = {**cam, **camera_modes(cam)}
        offered = entry["modes_kind"] == "offered"
        entry["tracking_mode"] = (
            tracking_mode(entry["modes"], SERVE_SIZE, SERVE_FPS, SERVE_MJPG) if offered else None
        )
        cams.append(entry)
    if args.json:
        import json

        print(json.dumps(cams, indent=2))
    if not cams:
        apis = ", ".join(LABELS[a] for a in platform_apis())
        print(
            f"tracker-server cameras: no cameras found through {apis}; is one plugged in and "
            "not in use by another program?",
            file=sys.stderr,
        )
        return 1
    if args.json:
        return 0
    width = max(len(c["source"]) for c in cams)
    for c in cams:
        print(f"{c['source']:<{width}}  {c['name']} ({c['api']})")
        for line in mode_lines(c):
            print("  " + line)
    if any(c["tracking_mode"] for c in cams):
        w, h = SERVE_SIZE
        print(
            f"* the mode tracker-server serve opens with its defaults (MJPG near {w}x{h} at "
            f"{SERVE_FPS:g} fps; its --size, --fps and --no-mjpg ask for others)"
        )
    return 0


def mode_lines(cam: dict) -> list[str]:
    """The lines under a camera: its modes grouped by format, its current mode, or why neither."""
    kind, note, modes = cam["modes_kind"], cam.get("modes_note"), cam["modes"]
    if kind == "offered":
        return format_modes(modes, cam.get("tracking_mode"))
    if kind == "current" and modes:
        m = modes[0]
        fmt = f"{m['format']} " if m["format"] else ""
        return [f"current mode: {fmt}{m['width']}x{m['height']}{_rates(m)} (the mode it opens in; {note})"]
    return [f"(modes unknown: {note})"]


def format_modes(modes: list[dict], mark: dict | None = None) -> list[str]:
    """One line per format: its sizes, largest first, grouped by the frame rates they share.

    ``[MJPG 1280x720 @ 30, MJPG 640x480 @ 30, MJPG 640x480 @ 60]`` ->
    ``["MJPG 1280x720 @ 30 fps; 640x480 @ 30, 60 fps"]``. The size of ``mark`` (a
    :func:`~tracker_server.capture.backend.tracking_mode`) gets a ``*``.
    """
    merged: dict[str, dict[tuple[int, int], set[float]]] = {}
    continuous: set[tuple[str, int, int]] = set()
    for m in modes:
        merged.setdefault(m["format"], {}).setdefault((m["width"], m["height"]), set()).update(m["fps"])
        if m.get("fps_continuous"):
            continuous.add((m["format"], m["width"], m["height"]))
    lines = []
    for fmt, sizes in merged.items():
        groups: dict[str, list[str]] = {}
        for (w, h), fps in sorted(sizes.items(), key=lambda kv: -kv[0][0] * kv[0][1]):
            rates = _rates({"fps": sorted(fps), "fps_continuous": (fmt, w, h) in continuous})
            star = "*" if mark and (mark["format"], mark["width"], mark["height"]) == (fmt, w, h) else ""
            groups.setdefault(rates, []).append(f"{w}x{h}{star}")
        lines.append(f"{fmt} " + "; ".join(" ".join(dims) + rates for rates, dims in groups.items()))
    return lines


def _rates(mode: dict) -> str:
    fps = mode["fps"]
    if not fps:
        return " (rate not given)"
    if mode.get("fps_continuous") and len(fps) > 1:
        return f" @ {fps[0]:g}-{fps[-1]:g} fps"
    return " @ " + ", ".join(f"{r:g}" for r in fps) + " fps"
