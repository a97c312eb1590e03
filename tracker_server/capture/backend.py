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
``/sys/class/video4linux`` on Linux without it. The formats, sizes and frame
rates a camera offers come from V4L2 through ``linuxpy`` on Linux; elsewhere,
and for a device ``linuxpy`` cannot open, only the mode OpenCV opens it in is
known (:func:`camera_modes` says which).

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


# --------------------------------------------------------------------------- modes

# The formats the tracker reads without a conversion: Motion JPEG (decoded only where it looks)
# and YUYV (its luma plane is the grey image).
TRACKING_FORMATS = ("MJPG", "YUYV")


def camera_modes(cam: dict, platform: str | None = None, cv2=None, v4l2=None) -> dict:
    """What capture modes ``cam`` (a :func:`list_cameras` entry) has; never raises.

    Returns ``{"modes": [...], "modes_kind": KIND, "modes_note": TEXT or None}``, each mode
    ``{"format": "MJPG", "width": w, "height": h, "fps": [30, 60]}`` (``fps`` ascending; empty
    when the driver gives no rates; ``"fps_continuous": True`` when any rate between the two is
    offered). ``KIND`` is

    - ``"offered"``: every format, size and rate the device offers, from V4L2 through
      ``linuxpy`` (``v4l2`` is ``linuxpy.video.device`` or a stand-in);
    - ``"current"``: only the mode the camera opens in, through OpenCV (other platforms, and
      Linux devices ``linuxpy`` cannot open); the note says why;
    - ``"unknown"``: nothing could be asked; the note says why.
    """
    platform = platform or current_platform()
    node = _v4l2_node(cam, platform)
    why = "the sizes and rates a camera offers are listed on Linux only"
    if node is not None:
        try:
            if v4l2 is None:
                from linuxpy.video import device

                v4l2 = device
            modes = v4l2_modes(node, v4l2)
        except ImportError:
            why = "linuxpy is not installed, so the sizes and rates it offers are not listed"
        except Exception as e:  # a node that vanished, is busy, refuses us or is no V4L2 device
            why = f"{node} could not be asked for its modes: {_reason(e)}"
        else:
            if modes:
                return {"modes": modes, "modes_kind": "offered", "modes_note": None}
            return {
                "modes": [],
                "modes_kind": "unknown",
                "modes_note": f"{node} offers no video capture formats (most likely a camera's "
                "metadata node; its other /dev/video node is the one to use)",
            }
    try:
        mode = current_mode(cam, platform, cv2)
    except Exception as e:
        failed = _reason(e) if node is None else f"{why}; through OpenCV, {_reason(e)}"
        return {"modes": [], "modes_kind": "unknown", "modes_note": failed}
    return {"modes": [mode], "modes_kind": "current", "modes_note": why}


def v4l2_modes(node: str, v4l2) -> list[dict]:
    """Every capture format, frame size and frame rate of the V4L2 device ``node``.

    ``v4l2`` is ``linuxpy.video.device`` (or a stand-in with its ``Device``, ``BufferType``,
    ``FrameSizeType`` and ``FrameIntervalType``). A stepwise or continuous size range is given
    by its two ends. Raises what opening or asking the device raises.
    """
    out: list[dict] = []
    with v4l2.Device(node) as dev:
        info = dev.info
        for fmt in info.buffer_formats(v4l2.BufferType.VIDEO_CAPTURE):
            fourcc = fourcc_text(int(fmt.pixel_format))
            for size in info.format_frame_sizes(fmt.pixel_format):
                s = size.info
                if size.type == v4l2.FrameSizeType.DISCRETE:
                    dims = [(s.width, s.height)]
                else:
                    dims = list(dict.fromkeys([(s.max_width, s.max_height), (s.min_width, s.min_height)]))
                for w, h in dims:
                    mode: dict = {"format": fourcc, "width": int(w), "height": int(h), "fps": []}
                    rates: set[float] = set()
                    for iv in info.fps_intervals(fmt.pixel_format, w, h):
                        if iv.type != v4l2.FrameIntervalType.DISCRETE:
                            mode["fps_continuous"] = True
                        rates.update(_fps(r) for r in (iv.min_fps, iv.max_fps) if r)
                    mode["fps"] = sorted(rates)
                    out.append(mode)
    return out


def current_mode(cam: dict, platform: str | None = None, cv2=None) -> dict:
    """The mode ``cam`` opens in through OpenCV, as a mode of :func:`camera_modes`.

    ``format`` is None when the backend does not say (AVFoundation often does not). Raises
    RuntimeError when the camera does not open.
    """
    if cv2 is None:
        import cv2
    try:  # OpenCV prints its own warning for every failed open; ours says it better
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    except AttributeError:
        pass
    kind, _, target = cam["source"].partition(":")
    if kind == "v4l2":
        cap = cv2.VideoCapture(target, cv2.CAP_V4L2)
        if not cap.isOpened():
            cap.release()
            raise RuntimeError(f"{target} did not open (busy, or not a capture device)")
    else:
        index, api = parse_webcam(target)
        cap, tried = open_camera(cv2, index, api, platform)
        if cap is None:
            raise RuntimeError(
                f"camera {index} did not open (tried {', '.join(tried)}){permission_hint(platform)}"
            )
    try:
        fcc = int(cap.get(cv2.CAP_PROP_FOURCC))
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0)
        return {
            "format": fourcc_text(fcc) if fcc > 0 else None,
            "width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            "fps": [_fps(fps)] if 0 < fps <= 1000 else [],
        }
    finally:
        cap.release()


def tracking_mode(
    modes: list[dict], size: tuple[int, int] = (640, 480), fps: float = 30.0, mjpg: bool = True
) -> dict | None:
    """The mode a camera with ``modes`` gives when asked for MJPG (``mjpg``), ``size`` and ``fps``.

    This is the choice a UVC driver makes: the asked format when offered, else YUYV (the
    format OpenCV falls back to, and the other one the tracker reads directly); then the
    frame size nearest the asked one (least area in one rectangle but not the other); then
    the nearest rate. ``{"format", "width", "height", "fps"}`` with one ``fps``, or None when
    the camera offers neither MJPG nor YUYV.
    """
    order = TRACKING_FORMATS if mjpg else TRACKING_FORMATS[::-1]
    offered = {m["format"] for m in modes}
    fmt = next((f for f in order if f in offered), None)
    if fmt is None:
        return None
    aw, ah = size

    def mismatch(m):
        overlap = min(m["width"], aw) * min(m["height"], ah)
        return m["width"] * m["height"] + aw * ah - 2 * overlap

    best = min((m for m in modes if m["format"] == fmt), key=mismatch)
    rates = best["fps"]
    rate = min(rates, key=lambda r: abs(r - fps)) if rates else None
    if rate is not None and best.get("fps_continuous") and rates[0] <= fps <= rates[-1]:
        rate = _fps(fps)
    return {"format": fmt, "width": best["width"], "height": best["height"], "fps": rate}


def fourcc_text(code: int) -> str:
    """``0x47504A4D`` -> ``"MJPG"``: a FOURCC code's four characters (little-endian)."""
    text = (code & 0xFFFFFFFF).to_bytes(4, "little").decode("latin-1").strip("\0 ")
    return "".join(c if " " <= c <= "~" else "?" for c in text) or "?"


def _fps(rate) -> float | int:
    # Rates are fractions (30000/1001); two decimals say them, and whole ones print as 30.
    r = round(float(rate), 2)
    return int(r) if r.is_integer() else r


def _v4l2_node(cam: dict, platform: str) -> str | None:
    kind, _, target = cam["source"].partition(":")
    if kind == "v4l2":
        return target
    if kind == "webcam" and cam.get("api") == LABELS["v4l2"]:
        return device_path(int(cam["index"]), platform)
    return None


def _reason(e: BaseException) -> str:
    if isinstance(e, OSError) and e.strerror:
        hint = (
            " (add yourself to the video group, then log in again)" if isinstance(e, PermissionError) else ""
        )
        return e.strerror + hint
    return str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
