"""The browser viewer's test helpers: Debian's chromium driven by Playwright, the built
page, daemons that serve it, and a NATS server with its WebSocket listener.

Chromium is the Debian package scripts/setup.sh installs (Playwright's own browser
download cannot be used here); it runs headless with a fresh profile per launch.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import time
from pathlib import Path

import pytest

from facecast_devtools.browser import CHROMIUM, CHROMIUM_ARGS
from facecast_devtools.nats_server import NatsServer

ROOT = Path(__file__).resolve().parent.parent
DIST = ROOT / "web" / "dist"
DIST_TEST = ROOT / "web" / "dist-test"
OUT = ROOT / "out" / "web"


def need_browser() -> None:
    """Skip (on a machine set up without them) unless chromium and the built page are there;
    under CI a missing piece is a failure, since scripts/setup.sh installs both."""
    missing = [
        what
        for what, ok in (
            (CHROMIUM, Path(CHROMIUM).exists()),
            ("web/dist (scripts/setup.sh builds it)", (DIST / "index.html").exists()),
            ("web/dist-test", (DIST_TEST / "vectors.js").exists()),
        )
        if not ok
    ]
    try:
        import playwright  # noqa: F401
    except ImportError:
        missing.append("playwright (pip install -e .[test])")
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"the browser tests need {', '.join(missing)}: scripts/setup.sh installs them")
        pytest.skip(f"no {', '.join(missing)}")


class Browser:
    """One headless chromium (async Playwright) with a fresh profile; ``page()`` opens tabs."""

    def __init__(self):
        self._profile = tempfile.mkdtemp(prefix="facecast-chromium-")

    async def __aenter__(self):
        from playwright.async_api import async_playwright

        self._pw = await async_playwright().start()
        self.context = await self._pw.chromium.launch_persistent_context(
            self._profile,
            executable_path=CHROMIUM,
            args=list(CHROMIUM_ARGS),
            headless=True,
            viewport={"width": 1100, "height": 620},
            device_scale_factor=1,
        )
        return self

    async def page(self, url: str | None = None):
        page = await self.context.new_page()
        page.errors = []
        page.on("pageerror", lambda e: page.errors.append(str(e)))
        if url is not None:
            await page.goto(url)
        return page

    async def __aexit__(self, *exc):
        await self.context.close()
        await self._pw.stop()
        shutil.rmtree(self._profile, ignore_errors=True)


async def wait_for(page, expression: str, timeout: float = 10.0, what: str | None = None):
    """Poll ``expression`` in the page until it is truthy; its value."""
    deadline = time.monotonic() + timeout
    while True:
        value = await page.evaluate(expression)
        if value:
            return value
        if time.monotonic() > deadline:
            stats = await page.evaluate("window.facecast ? JSON.stringify(facecast.stats()) : 'no facecast'")
            raise AssertionError(f"timed out waiting for {what or expression}; page: {stats[:1500]}")
        await page.wait_for_timeout(50)


async def stats(page) -> dict:
    return await page.evaluate("facecast.stats()")


def shot_path(name: str) -> Path:
    OUT.mkdir(parents=True, exist_ok=True)
    return OUT / name


WS_RE = re.compile(r"Listening for websocket clients on wss?://[\d.]+:(\d+)")


class NatsWithWebSocket(NatsServer):
    """A nats-server that also listens for WebSocket clients (browsers) on a port it picks."""

    def __init__(self, conf: str = "", **kw):
        super().__init__(conf="websocket { host: 127.0.0.1, port: -1, no_tls: true }\n" + conf, **kw)
        self.ws_port = 0

    def start(self, timeout: float = 10.0):
        super().start(timeout)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in self.log_lines:
                m = WS_RE.search(line)
                if m:
                    self.ws_port = int(m.group(1))
                    return self
            time.sleep(0.02)
        self.stop()
        raise RuntimeError(
            "nats-server did not open its WebSocket listener:\n" + "\n".join(self.log_lines[-20:])
        )

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.ws_port}"
