"""The demo's options, parsed once (:mod:`facecast_demo.cli`) and frozen."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

__all__ = ["DemoOptions"]


@dataclass(frozen=True)
class DemoOptions:
    """What the demo was asked to do."""

    seconds: float | None = None  # None: 10 s headless, until the window closes with one
    webcam: bool = False  # the first camera instead of the synthetic performer
    headless: bool = False  # never open a window
    window: bool = False  # open one (needs a display)
    scenario: str = "demo"  # the synthetic performer's scenario
    seed: int = 0
    tracker_only: bool = False  # track in this process: no daemon, no client
    out: Path = Path("out/demo")

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace) -> DemoOptions:
        """The options of a parsed demo command line; ValueError when they cannot be used."""
        if ns.seconds is not None and ns.seconds <= 0:
            raise ValueError("--seconds must be positive")
        return cls(
            seconds=ns.seconds,
            webcam=ns.webcam,
            headless=ns.headless,
            window=ns.window,
            scenario=ns.scenario,
            seed=ns.seed,
            tracker_only=ns.tracker_only,
            out=Path(ns.out),
        )
