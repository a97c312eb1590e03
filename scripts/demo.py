#!/usr/bin/env python3
"""facecast demo: the tracker daemon on a synthetic performer and the client connected to it.

The demo lives in the package (``python -m facecast_demo --help``);
this file keeps ``python scripts/demo.py`` working for an installed checkout
(``scripts/setup.sh`` installs it).
"""

from facecast_demo.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
