"""Debian's chromium for the browser viewer's tests and benchmark: where it is and how it runs.

Headless, with nothing it would fetch or sync on its own; each run gives it a fresh
profile (``--user-data-dir``, through Playwright's persistent context).
"""

from __future__ import annotations

import os

CHROMIUM = os.environ.get("FACECAST_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
)
