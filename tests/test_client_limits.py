"""Resources beyond what the machine takes: textures larger than the GPU's limit."""

from __future__ import annotations

import json

import cv2
import numpy as np

from animation_client.points import load_points
from animation_client.texture import fit_texture

from tests.client_support import jaw, neutral_params, run_client, write_stream


def test_fit_texture_scales_down_keeping_the_aspect_and_says_so():
    t = np.zeros((600, 20000, 4), np.uint8)
    small, note = fit_texture(t, 16384)
    assert small.shape == (491, 16384, 4) and "20000x600" in note and "16384" in note
    same, none = fit_texture(t[:, :1000], 16384)
    assert same is not None and none is None and same.shape == (600, 1000, 4)


def test_a_texture_larger_than_the_gpu_takes_is_drawn_scaled_with_a_warning(tmp_path):
    w, h = 33_000, 160   # wider than any GPU's GL_MAX_TEXTURE_SIZE (16384 or 32768)
    base = load_points(None)
    pts = base.points * (w / base.image_size[0], h / base.image_size[1])
    (tmp_path / "big.json").write_text(json.dumps({"image_size": [w, h],
                                                   "points": pts.round(1).tolist()}))
    cv2.imwrite(str(tmp_path / "big.png"), np.full((h, w, 3), 180, np.uint8))
    write_stream(tmp_path / "s.fcs", [(0.2, neutral_params()), (0.2, jaw(0.5))])
    r = run_client("--stream", tmp_path / "s.fcs", "--headless", "--fast", "--frames", 5,
                   "--face", "morph", "--texture", tmp_path / "big.png",
                   "--points", tmp_path / "big.json", "--size", 96, timeout=120)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert "exceeds this GPU's limit" in r.stderr
