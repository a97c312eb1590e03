"""Resources beyond what the machine takes: textures larger than the GPU's limit."""

from __future__ import annotations

import json

import cv2
import numpy as np
from client_support import jaw, neutral_params, run_client, write_stream

from animation_client.faces.points import load_points
from animation_client.faces.texture import fit_texture
from facecast_devtools.hostile_files import jpeg_declaring


def test_fit_texture_scales_down_keeping_the_aspect_and_says_so():
    t = np.zeros((600, 20000, 4), np.uint8)
    small, note = fit_texture(t, 16384)
    assert small.shape == (491, 16384, 4) and "20000x600" in note and "16384" in note
    same, none = fit_texture(t[:, :1000], 16384)
    assert same is not None and none is None and same.shape == (600, 1000, 4)


def test_a_texture_larger_than_the_gpu_takes_is_drawn_scaled_with_a_warning(tmp_path):
    w, h = 33_000, 160  # wider than any GPU's GL_MAX_TEXTURE_SIZE (16384 or 32768)
    base = load_points(None)
    pts = base.points * (w / base.image_size[0], h / base.image_size[1])
    (tmp_path / "big.json").write_text(json.dumps({"image_size": [w, h], "points": pts.round(1).tolist()}))
    cv2.imwrite(str(tmp_path / "big.png"), np.full((h, w, 3), 180, np.uint8))
    write_stream(tmp_path / "s.fcs", [(0.2, neutral_params()), (0.2, jaw(0.5))])
    r = run_client(
        "--stream",
        tmp_path / "s.fcs",
        "--headless",
        "--fast",
        "--frames",
        5,
        "--face",
        "morph",
        "--texture",
        tmp_path / "big.png",
        "--points",
        tmp_path / "big.json",
        "--size",
        96,
        timeout=120,
    )
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert "exceeds this GPU's limit" in r.stderr


def test_a_texture_declaring_gigapixels_is_refused_before_decoding(tmp_path):
    import struct
    import zlib

    import pytest

    from animation_client.faces.texture import TextureError, image_header_size, load_texture

    ihdr = struct.pack(">IIBBBBB", 50_000, 50_000, 8, 6, 0, 0, 0)
    png = (
        b"\x89PNG\r\n\x1a\n"
        + struct.pack(">I", 13)
        + b"IHDR"
        + ihdr
        + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
        + b"\0" * 64
    )
    f = tmp_path / "bomb.png"
    f.write_bytes(png)
    with pytest.raises(TextureError, match="50000x50000 pixels"):
        load_texture(f)
    ok, jpg = cv2.imencode(".jpg", np.zeros((37, 91, 3), np.uint8))
    assert image_header_size(jpg.tobytes()) == (91, 37)
    ok, small = cv2.imencode(".png", np.zeros((5, 7, 3), np.uint8))
    assert image_header_size(small.tobytes()) == (7, 5)


def test_stream_read_ahead_is_bounded_in_bytes():
    import io
    import time

    import protocol
    from animation_client.input.stream import MAX_PREFETCH_BYTES, StreamSource

    buf = io.BytesIO()
    w = protocol.StreamWriter(buf, flush_each=False)
    for i in range(400):  # 400 records of 60 KB: 24 MB
        w.write(b"\xfc\x02\x18" + bytes(60_000), 1000 + i)
    src = StreamSource("big.stream", fileobj=io.BytesIO(buf.getvalue()))
    try:
        time.sleep(0.5)
        assert src._bytes_read <= MAX_PREFETCH_BYTES
        assert src._bytes_read >= MAX_PREFETCH_BYTES // 2  # it did read ahead
    finally:
        src.close()


def test_a_texture_whose_size_lies_beyond_the_first_64_kib_is_refused_before_decoding(tmp_path):
    # 66 kB on disk, 30000x20000 declared after 64 KiB of metadata: before, only the first
    # 64 KiB were read, the size was not found, and decoding took 2.1 GB
    import pytest

    from animation_client.faces.texture import TextureError, image_header_size, load_texture

    data = jpeg_declaring(30_000, 20_000, 66_000)
    assert 66_000 < len(data) < 68_000
    f = tmp_path / "bomb.jpg"
    f.write_bytes(data)
    assert image_header_size(data) == (30_000, 20_000)
    with pytest.raises(TextureError, match=r"bomb\.jpg is a JPEG of 30000x20000 pixels"):
        load_texture(f)


def test_a_texture_in_a_format_whose_size_is_not_checked_is_refused(tmp_path):
    import pytest

    from animation_client.faces.texture import TextureError, load_texture

    ok, tif = cv2.imencode(".tiff", np.zeros((8, 8, 3), np.uint8))
    f = tmp_path / "face.tiff"
    f.write_bytes(tif.tobytes())
    with pytest.raises(TextureError, match=r"face\.tiff: not a PNG, JPEG, BMP or WebP image"):
        load_texture(f)
    for ext in (".png", ".jpg", ".bmp", ".webp"):
        ok, enc = cv2.imencode(ext, np.full((9, 13, 3), 200, np.uint8))
        g = tmp_path / f"face{ext}"
        g.write_bytes(enc.tobytes())
        assert load_texture(g).shape == (9, 13, 4), ext


def test_texture_headers_fuzzed_give_a_size_or_a_one_line_error(tmp_path):
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from animation_client.faces.texture import MAX_TEXTURE_PIXELS, TextureError, load_texture

    seeds = [jpeg_declaring(40, 30, 70_000)]
    for ext in (".png", ".jpg", ".bmp", ".webp"):
        seeds.append(cv2.imencode(ext, np.full((9, 13, 3), 90, np.uint8))[1].tobytes())
    f = tmp_path / "fuzz.img"

    @settings(max_examples=150, deadline=None)
    @given(
        st.sampled_from(seeds),
        st.lists(st.tuples(st.integers(0, 80), st.integers(0, 255)), max_size=6),
        st.integers(0, 100),
    )
    def check(seed, flips, cut):
        data = bytearray(seed)
        for at, v in flips:
            data[at % len(data)] = v
        f.write_bytes(bytes(data[: max(1, len(data) - cut)]))
        try:
            img = load_texture(f)
        except TextureError as e:
            assert "\n" not in str(e)
        else:
            assert img.ndim == 3 and img.shape[2] == 4 and img.shape[0] * img.shape[1] <= MAX_TEXTURE_PIXELS

    check()
