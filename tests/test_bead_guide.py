"""The bead guide's picture and the performer-side names it uses."""

import subprocess
import sys

import numpy as np
import pytest
from e2e_support import ROOT, python_env

from protocol.layout import LEFT_BROW, MARKER_NAMES, N_MARKERS, PERFORMER_NAMES, performer_name
from tracker_server.synthetic import bead_guide as make_bead_guide


def test_performer_names_swap_the_image_sides():
    # Image-left beads are on the performer's right (an unmirrored camera).
    assert len(PERFORMER_NAMES) == N_MARKERS
    image_left = [m for m, name in enumerate(MARKER_NAMES) if "_l" in name]
    image_right = [m for m, name in enumerate(MARKER_NAMES) if "_r" in name]
    assert len(image_left) == len(image_right) == 6
    assert all(performer_name(m).startswith("your right ") for m in image_left)
    assert all(performer_name(m).startswith("your left ") for m in image_right)
    assert [performer_name(m).split(",")[-1].strip() for m in LEFT_BROW] == [
        "outer end",
        "middle",
        "inner end",
    ]


def test_guide_rings_every_bead_and_labels_it():
    img = make_bead_guide.render_guide(240)
    h, w = img.shape[:2]
    assert (h, w) == (240 + make_bead_guide.HEADER + make_bead_guide.FOOTER, 240 + 2 * make_bead_guide.MARGIN)
    ring = np.all(img == make_bead_guide.RING_BGR, axis=2)
    # Every bead has ring pixels around it, and the label columns hold text.
    from tracker_server.synthetic.performer import SyntheticPerformer

    markers = SyntheticPerformer("calm", size=(240, 240), n_frames=1).frame(0).markers
    for x, y in markers + (make_bead_guide.MARGIN, make_bead_guide.HEADER):
        box = ring[int(y) - 12 : int(y) + 13, int(x) - 12 : int(x) + 13]
        assert box.any()
    text = np.all(img == make_bead_guide.LABEL_BGR, axis=2)
    assert text[:, : make_bead_guide.MARGIN].sum() > 200
    assert text[:, -make_bead_guide.MARGIN :].sum() > 200


def test_guide_script_writes_a_png_and_refuses_bad_options(tmp_path):
    out = tmp_path / "beads.png"
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "make_bead_guide.py"), "--out", str(out), "--size", "240"],
        capture_output=True,
        text=True,
        env=python_env(),
    )
    assert done.returncode == 0 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "make_bead_guide.py"),
            "--out",
            str(tmp_path / "no" / "x.png"),
        ],
        capture_output=True,
        text=True,
        env=python_env(),
    )
    assert bad.returncode == 2 and "does not exist" in bad.stderr and "Traceback" not in bad.stderr
    with pytest.raises(ValueError, match="too small"):
        make_bead_guide.render_guide(100)
