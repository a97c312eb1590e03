"""Which OpenCV capture backend opens a camera on this operating system, and which cameras there are.

``webcam:N`` opens camera N with the platform's own video API:

=========  ==============================  =====================================
platform   tried in order                  why
=========  ==============================  =====================================
Linux      V4L2 (``/dev/videoN``)          the kernel's video API
Windows    DirectShow, then Media          DirectShow honours MJPG, size and
           Foundation                      frame-rate requests on most UVC
                                           webcams and opens quickly; Media
                                           Foundation (OpenCV's default) is the
                                           fallback for cameras only it serves
macOS      AVFoundation                    the only camera API macOS has
other      OpenCV's choice (CAP_ANY)
=========  ==============================  =====================================

``webcam:N:API`` names the backend (``dshow``, ``msmf``, ``avfoundation``,
``v4l2``, ``any``) when the default does not suit a camera.

Camera names come from ``cv2-enumerate-cameras`` where it is installed (it
asks DirectShow/Media Foundation, AVFoundation or V4L2), and from
``/sys/class/video4linux`` on Linux without it.

Everything takes the platform and the ``cv2`` module as arguments (defaults:
this machine's), so the choices for every platform run in the tests here.
"""

from __future__ import annotations

import glob
import re
import sys
from pathlib import Path

# API name -> OpenCV constant name
APIS = {
    "v4l2": "CAP_V4L2",
    "dshow": "CAP_DSHOW",
    "msmf": "CAP_MSMF",
    "avfoundation": "CAP_AVFOUNDATION",
    "any": "CAP_ANY",
}
LABELS = {
    "v4l2": "V4L2",
    "dshow": "DirectShow",
    "msmf": "Media Foundation",
    "avfoundation": "AVFoundation",
    "any": "OpenCV's default backend",
}


def current_platform() -> str:
    return sys.platform


def platform_apis(platform: str | None = None) -> tuple[str, ...]:
    """The backends ``webcam:N`` tries, in order, on ``platform`` (a ``sys.platform`` value)."""
    platform = platform or current_platform()
    if platform.startswith("linux"):
        return ("v4l2",)
    if platform.startswith(("win", "cygwin")):
        return ("dshow", "msmf")
    if platform == "darwin":
        return ("avfoundation",)
    return ("any",)


def parse_webcam(target: str) -> tuple[int, str | None]:
    """``"0"`` -> (0, None); ``"1:msmf"`` -> (1, "msmf"); ValueError explains a bad one."""
    index, _, api_name = target.partition(":")
    if not index.isdigit():
        raise ValueError(
            f"webcam:{target}: the camera number must be 0, 1, 2, ... (tracker-server cameras lists them)"
        )
    api = api_name.lower() or None
    if api is not None and api not in APIS:
        raise ValueError(f"webcam:{target}: unknown capture backend {api!r}; use one of " + ", ".join(APIS))
    return int(index), api


def device_path(index: int, platform: str | None = None) -> str | None:
    """The device node of camera ``index`` where there is one (Linux), else None."""
    platform = platform or current_platform()
    return f"/dev/video{index}" if platform.startswith("linux") else None


def open_camera(cv2, index: int, api: str | None = None, platform: str | None = None):
    """Open camera ``index``; returns ``(capture, api)`` or ``(None, tried)`` when none opened.

    ``tried`` lists the backends that failed, for the error message.
    """
    apis = (api,) if api else platform_apis(platform)
    tried = []
    for name in apis:
        const = getattr(cv2, APIS[name], None)
        if const is None:  # this OpenCV build lacks the backend
            tried.append(f"{LABELS[name]} (not in this OpenCV)")
            continue
        cap = cv2.VideoCapture(index, const)
        if cap.isOpened():
            return cap, name
        cap.release()
        tried.append(LABELS[name])
    return None, tried


def list_cameras(platform: str | None = None, cv2=None, enumerate_cameras=None) -> list[dict]:
    """Cameras present: ``[{"index", "name", "api", "source"}]``; ``source`` is what to pass to ``--source``.

    Uses ``cv2_enumerate_cameras.enumerate_cameras`` (or the given stand-in)
    for each of the platform's backends, falling back to ``/dev/video*`` on
    Linux. Never raises: a platform that cannot be asked gives an empty list.
    """
    platform = platform or current_platform()
    if enumerate_cameras is None:
        try:
            from cv2_enumerate_cameras import enumerate_cameras
        except Exception:  # not installed, or its native part failed to load
            enumerate_cameras = None
    if cv2 is None:
        try:
            import cv2
        except ImportError:
            cv2 = None
    out: list[dict] = []
    seen = set()
    if enumerate_cameras is not None and cv2 is not None:
        apis = platform_apis(platform)
        for name in apis:
            const = getattr(cv2, APIS[name], None)
            if const is None:
                continue
            try:
                found = enumerate_cameras(const)
            except Exception:
                continue
            for cam in found:
                idx = int(getattr(cam, "index", -1))
                if idx >= const and const:  # some versions report OpenCV's index + API id
                    idx -= const
                if (idx, getattr(cam, "name", "")) in seen:
                    continue
                seen.add((idx, getattr(cam, "name", "")))
                src = f"webcam:{idx}" if name == apis[0] else f"webcam:{idx}:{name}"
                out.append(
                    {
                        "index": idx,
                        "name": getattr(cam, "name", "") or "camera",
                        "api": LABELS[name],
                        "source": src,
                    }
                )
    if not out and platform.startswith("linux"):
        for dev, name in linux_nodes():
            m = re.search(r"(\d+)$", dev)
            out.append(
                {
                    "index": int(m.group(1)) if m else -1,
                    "name": name or dev,
                    "api": "V4L2",
                    "source": f"v4l2:{dev}",
                }
            )
    return out


def find_camera(name: str, cameras: list[dict] | None = None) -> str:
    """The ``--source`` of the camera called ``name`` (``webcam:NAME``).

    A camera whose name is ``name`` (case-insensitive) wins; otherwise the one
    whose name contains it. ValueError says what there is when none or several
    match. ``cameras`` is :func:`list_cameras`'s answer (asked for when None).
    """
    cams = list_cameras() if cameras is None else cameras
    want = name.strip().lower()
    hits = [c for c in cams if c["name"].lower() == want] or [
        c for c in cams if want and want in c["name"].lower()
    ]
    sources = list(dict.fromkeys(c["source"] for c in hits))
    if len(sources) == 1:
        return sources[0]
    listed = "; ".join(f"{c['source']} {c['name']}" for c in cams) or "none found"
    if not sources:
        raise ValueError(
            f"webcam:{name}: no camera has that name (cameras: {listed}); use "
            "webcam:N or webcam:NAME as tracker-server cameras lists them"
        )
    raise ValueError(
        f"webcam:{name}: {len(sources)} cameras match ({listed}); give more of the name, or webcam:N"
    )


def linux_nodes() -> list[tuple[str, str]]:
    def num(p):
        m = re.search(r"(\d+)$", p)
        return int(m.group(1)) if m else -1

    out = []
    for dev in sorted(glob.glob("/dev/video*"), key=num):
        name = ""
        try:
            name = Path(f"/sys/class/video4linux/{Path(dev).name}/name").read_text().strip()
        except OSError:
            pass
        out.append((dev, name))
    return out


def permission_hint(platform: str | None = None) -> str:
    """What else keeps a camera from opening on this platform ('' if nothing to add)."""
    platform = platform or current_platform()
    if platform == "darwin":
        return (
            "; macOS asks once per app for camera access: allow this terminal in System "
            "Settings > Privacy & Security > Camera, then start again"
        )
    if platform.startswith("win"):
        return (
            "; on Windows check Settings > Privacy & security > Camera (let desktop apps "
            "use the camera) and close other programs using it"
        )
    return ""


def cameras_hint(platform: str | None = None, **kw) -> str:
    """One clause for error messages: the cameras present, or that there are none."""
    cams = list_cameras(platform, **kw)
    if not cams:
        return "no cameras were found (is one plugged in, and not in use by another program?)"
    return "cameras present: " + ", ".join(f"{c['source']} ({c['name']})" for c in cams)
