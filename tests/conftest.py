"""Settings for the whole suite.

Child processes the tests start (``python scripts/X.py``, ``python -m tracker_server ...``)
import the packages of this checkout: PYTHONPATH starts with the repository root, so a test
never runs the code of another installed copy (an editable install made from a different
clone, or an older wheel).
"""

from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

os.environ["PYTHONPATH"] = os.pathsep.join(
    [str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
)
