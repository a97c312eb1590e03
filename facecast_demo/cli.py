"""The demo's command line (``python -m facecast_demo``, ``scripts/demo``)."""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

from facecast_demo import __doc__ as DOC
from facecast_demo.options import DemoOptions
from facecast_demo.report import OUT, DemoError

__all__ = ["build_parser", "have", "main"]


def have(module: str) -> bool:
    """True when ``module`` can be imported (the daemon and client may be missing)."""
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def build_parser() -> argparse.ArgumentParser:
    """The demo's argument parser."""
    ap = argparse.ArgumentParser(prog="scripts/demo", description=(DOC or "").splitlines()[0])
    ap.add_argument(
        "--seconds",
        type=float,
        default=None,
        help="how long to run (default: 10 headless; with a window, until it is closed)",
    )
    ap.add_argument("--webcam", action="store_true", help="use the first camera (webcam:0)")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--headless", action="store_true", help="never open a window")
    mode.add_argument("--window", action="store_true", help="open a window (needs a display)")
    ap.add_argument("--scenario", default="demo", help="synthetic performer scenario")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--tracker-only",
        action="store_true",
        help="track the synthetic performer in this process, no daemon or client",
    )
    ap.add_argument("--out", type=Path, default=OUT, help=f"output folder (default {OUT})")
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run the demo; exit status 2 for an error the user can fix, 130 on Ctrl-C."""
    ap = build_parser()
    try:
        options = DemoOptions.from_namespace(ap.parse_args(argv))
    except ValueError as e:
        ap.error(str(e))
    try:
        if options.tracker_only or not (
            have("tracker_server.cli.serve") and have("animation_client.input.network")
        ):
            from facecast_demo.tracker_only import run_tracker_only

            return run_tracker_only(options)
        from facecast_demo.live import run_live

        return run_live(options)
    except DemoError as e:
        print(f"demo: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
