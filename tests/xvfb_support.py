"""A virtual X display for the tests that open real windows."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess

import pytest


@contextlib.contextmanager
def virtual_display(size: str = "1280x720x24"):
    """Start Xvfb on a free display; yields the environment with DISPLAY set to it."""
    if shutil.which("Xvfb") is None:
        pytest.skip("Xvfb is not installed")
    r_fd, w_fd = os.pipe()
    xvfb = subprocess.Popen(
        ["Xvfb", "-displayfd", str(w_fd), "-screen", "0", size],
        pass_fds=(w_fd,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(w_fd)
    try:
        with os.fdopen(r_fd) as f:
            display = f.readline().strip()
        assert display, "Xvfb did not report a display"
        yield dict(os.environ, DISPLAY=f":{display}")
    finally:
        xvfb.terminate()
        xvfb.wait(10)
