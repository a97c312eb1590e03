"""``tracker-server`` command line: one sub-command per job, each in its own module.

Every sub-command module provides ``add_arguments(parser)`` and ``run(args) -> int``.
Errors a user can fix are reported as one line on stderr with exit status 2,
never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from facecast_common.errors import UserError
from tracker_server import __version__

__all__ = ["COMMANDS", "UserError", "main"]

# name -> (module, help). Modules are imported only when their command runs.
COMMANDS = {
    "track": ("tracker_server.cli.track", "track a video file offline and write JSONL"),
    "serve": ("tracker_server.cli.serve", "run the tracker daemon (TCP session, UDP frames)"),
    "to-fap": ("tracker_server.cli.fap", "convert a stream file to an MPEG-4 FAP file"),
    "preview": (
        "tracker_server.cli.preview",
        "show what the tracker sees (beads, labels, what it waits for) without serving",
    ),
    "recalibrate": (
        "tracker_server.cli.recalibrate",
        "ask a running daemon to calibrate again (a countdown, then a new epoch for every client)",
    ),
    "web-link": (
        "tracker_server.cli.web_link",
        "print the link that opens the viewer page in a browser (with the key, or a room)",
    ),
    "cameras": (
        "tracker_server.cli.cameras",
        "list the cameras, their sizes and frame rates, and the --source that opens each",
    ),
}


LOG_LEVELS = ["DEBUG", "INFO", "WARNING", "ERROR"]


def _chosen_command(argv) -> str | None:
    """The sub-command named on the command line (the first word that is not a global option)."""
    it = iter(argv)
    for tok in it:
        if tok == "--log-level":
            next(it, None)
        elif not tok.startswith("-"):
            return tok
    return None


def build_parser(argv=()) -> argparse.ArgumentParser:
    """The parser; only the chosen command's module is imported, so one broken
    command cannot take the others down (and start-up stays quick)."""
    p = argparse.ArgumentParser(
        prog="tracker-server", description="facecast tracker: the bead-tracking daemon and offline tools."
    )
    p.add_argument("--version", action="version", version=f"facecast tracker {__version__}")
    p.add_argument(
        "--log-level",
        default="INFO",
        choices=LOG_LEVELS,
        help="how much to log on stderr (default INFO); before or after COMMAND",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = _chosen_command(argv)
    for name, (module, help_) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_, description=help_)
        sp.set_defaults(_module=module)
        # Also accepted after the command; SUPPRESS keeps an earlier one when absent here.
        sp.add_argument(
            "--log-level",
            default=argparse.SUPPRESS,
            choices=LOG_LEVELS,
            help="how much to log on stderr (default INFO)",
        )
        if name == chosen:
            importlib.import_module(module).add_arguments(sp)
    return p


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv).parse_args(argv)
    logging.basicConfig(
        level=args.log_level, stream=sys.stderr, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except UserError as e:
        print(f"tracker-server {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
