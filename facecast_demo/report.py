"""What a demo run leaves behind, and how it speaks: the contact sheet, the log lines, the plot."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from facecast_common.errors import UserError
from facecast_demo.media import VideoOut, contact_sheet
from facecast_demo.options import DemoOptions
from facecast_devtools.processes import ROOT

__all__ = ["DemoError", "OUT", "finish", "log"]

OUT = ROOT / "out" / "demo"
PLOT_SCRIPT = ROOT / "scripts" / "plot_session.py"


class DemoError(UserError):
    """Something the user can fix; printed as one line."""


def log(msg: str) -> None:
    """A line of the demo's progress on stdout."""
    print(f"demo: {msg}", flush=True)


def finish(a: DemoOptions, sheet: list[np.ndarray], captions: list[str], video: VideoOut, wall: float) -> int:
    """Write the contact sheet, say where everything is and plot the daemon's recording."""
    import cv2

    if not sheet:
        raise DemoError("no frames were rendered; see the messages above")
    a.out.mkdir(parents=True, exist_ok=True)
    png = a.out / "contact_sheet.png"
    cv2.imwrite(str(png), contact_sheet(sheet, captions, columns=2, width=1600))
    log(f"{video.frames} frames rendered in {wall:.1f} s")
    log(f"video:         {video.path}")
    log(f"contact sheet: {png}")
    # The daemon's recording of what it sent: plotted (with its capture-to-send latency),
    # and playable again through the client.
    stream = a.out / "session.stream"
    if stream.exists():
        log(f"recording:     {stream} (replay: animation-client --stream {stream})")
        _plot(stream, a.out / "session.png")
    return 0


def _plot(stream: Path, png: Path) -> None:
    """The session plot, by the plotting script's own command line (it needs matplotlib)."""
    from importlib.util import find_spec

    if find_spec("matplotlib") is None or not PLOT_SCRIPT.exists():
        return
    r = subprocess.run(
        [
            sys.executable,
            str(PLOT_SCRIPT),
            str(stream),
            "-o",
            str(png),
            "--title",
            "demo: what the daemon sent",
        ],
        capture_output=True,
        text=True,
        cwd=str(ROOT),
    )
    if r.returncode == 0:
        log(f"session plot:  {r.stdout.strip().splitlines()[-1]}")
    else:
        why = (r.stderr.strip().splitlines() or ["no output"])[-1]
        log(f"no session plot: {why.removeprefix('plot_session: error: ')}")
