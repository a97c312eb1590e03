"""Your own face in one step: the calibration frame, beads painted out, becomes the morph's picture
with its points placed from the beads; the preview saves it with S and the client shows it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from client_support import jaw, load_png, run_client, write_stream

from facecast_common.face_picture import (
    FacePictureError,
    bead_mask,
    face_picture,
    points_path,
    write_face_picture,
)

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data"


@pytest.fixture(scope="module")
def frame():
    """The real clip's calibration frame (green beads) and its true bead centres."""
    img = cv2.VideoCapture(str(DATA / "green_smile.avi")).read()[1]
    truth = json.loads((DATA / "green_smile.truth.json").read_text())
    return img, np.array(truth["frames"][0]["markers"], float)


def green(bgr):
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    return cv2.inRange(hsv, (50, 120, 70), (74, 255, 255)) > 0


def test_the_beads_are_painted_out_and_the_points_sit_where_they_were(frame):
    img, markers = frame
    assert green(img).sum() > 200  # the frame has its beads
    mask = bead_mask(img, markers)
    assert (mask[green(img)] > 0).mean() > 0.97  # every bead pixel is masked ...
    assert (mask > 0).mean() < 0.03  # ... and little else
    rgb, points = face_picture(img, markers, size=256)
    assert rgb.shape == (256, 256, 3)
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    assert green(bgr).sum() < 5  # no bead left
    # Upright: the forehead and cheekbone beads level; the face width scaled, not squashed.
    d = (points[1] - points[0]) + (points[9] - points[8])
    assert abs(math.degrees(math.atan2(d[1], d[0]))) < 0.5
    ratio_before = np.hypot(*(markers[9] - markers[8])) / np.hypot(*(markers[13] - markers[3]))
    ratio_after = np.hypot(*(points[9] - points[8])) / np.hypot(*(points[13] - points[3]))
    assert ratio_after == pytest.approx(ratio_before, rel=1e-6)
    # Each point is where its bead was: the skin there now looks like the skin around it.
    lab = cv2.cvtColor(bgr, cv2.COLOR_BGR2LAB).astype(float)
    for x, y in points[[3, 6, 12, 13]]:
        xi, yi = int(round(x)), int(round(y))
        spot = lab[yi - 1 : yi + 2, xi - 1 : xi + 2].reshape(-1, 3).mean(axis=0)
        ring = lab[yi - 9 : yi + 10, xi - 9 : xi + 10].reshape(-1, 3).mean(axis=0)
        assert np.abs(spot - ring).max() < 25
    with pytest.raises(FacePictureError, match="all 14"):
        face_picture(img, np.vstack([markers[:13], [np.nan, np.nan]]))


def test_the_preview_saves_the_face_and_the_client_shows_it_without_points(tmp_path):
    from tracker_server.cli import main as tracker_main

    out = tmp_path / "faces" / "me.png"
    out.parent.mkdir()
    rc = tracker_main(
        [
            "preview",
            "--source",
            f"file:{DATA / 'green_smile.avi'}",
            "--config",
            str(DATA / "green_smile.toml"),
            "--headless",
            "--frames",
            "1",
            "--save-face-at",
            "0",
            "--face-out",
            str(out),
        ]
    )
    assert rc == 0
    assert out.is_file() and points_path(out).is_file()
    doc = json.loads(points_path(out).read_text())
    assert doc["format"] == "facecast-points" and doc["image_size"] == [512, 512]
    # One step: the picture alone, the client finds its points beside it.
    write_stream(tmp_path / "s.fcs", [(0.5, jaw(0.0)), (0.5, jaw(0.9))])
    r = run_client(
        "--stream",
        tmp_path / "s.fcs",
        "--headless",
        "--fast",
        "--face",
        "morph",
        "--texture",
        out,
        "--frames",
        "50",
        "--size",
        "256",
        "--screenshot-dir",
        tmp_path / "shots",
        "--screenshot-every",
        "49",
    )
    assert r.returncode == 0, r.stderr
    open_ = load_png(tmp_path / "shots" / "frame_00049.png")
    closed = load_png(tmp_path / "shots" / "frame_00000.png")
    # The performer's own face, not the painted default: its picture fills the panel ...
    pic = cv2.resize(
        cv2.cvtColor(cv2.imread(str(out)), cv2.COLOR_BGR2RGB), (256, 256), interpolation=cv2.INTER_AREA
    )
    assert np.abs(closed.astype(int) - pic.astype(int)).mean() < 6
    # ... and its mouth opens where the beads said the lips were.
    lips = np.array(doc["points"])[[12, 13]].mean(axis=0) / 2
    y0, x0 = int(lips[1]), int(lips[0])
    window = (slice(y0 - 6, y0 + 25), slice(x0 - 20, x0 + 20))
    assert np.abs(open_[window].astype(int) - closed[window].astype(int)).max(axis=2).mean() > 20


def test_a_texture_without_its_points_is_one_line_saying_where_they_go(tmp_path):
    tex = tmp_path / "photo.png"
    cv2.imwrite(str(tex), np.full((60, 90, 3), 128, np.uint8))
    write_stream(tmp_path / "s.fcs", [(0.1, jaw(0.0))])
    r = run_client("--stream", tmp_path / "s.fcs", "--headless", "--frames", "1", "--texture", tex)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "photo.json" in r.stderr and "preview writes both with S" in r.stderr


def test_a_face_picture_that_cannot_be_written_is_said(tmp_path, frame):
    img, markers = frame
    rgb, points = face_picture(img, markers, size=64)
    with pytest.raises(ValueError, match="does not exist"):
        write_face_picture(tmp_path / "missing" / "face.png", rgb, points)
    # The preview's S says it in one line and goes on.
    from tracker_server.cli.preview_window import FaceKeeper

    said: list[str] = []
    keeper = FaceKeeper(tmp_path / "missing" / "face.png", say=said.append)
    keeper.frame = (img, markers)
    assert keeper.save() is None
    assert len(said) == 1 and said[0].startswith("face not saved: ") and "does not exist" in said[0]
    png, js = write_face_picture(tmp_path / "face", rgb, points)
    assert png.suffix == ".png" and js == tmp_path / "face.json"


def test_a_wide_photo_keeps_its_aspect_and_covers_the_panel_around_the_head():
    from animation_client.faces.morph_face import MorphFace
    from animation_client.faces.points import Conformation, load_points

    base = load_points(None)
    pts = base.points * (540 / 512) + (300, 0)  # a face a little right of the middle of 960x540
    face = MorphFace(Conformation(pts, (960, 540)), canvas=512)
    assert face.scale[0] == face.scale[1]  # not squashed into the square
    corners = face.to_canvas(np.array([[0.0, 0.0], [960.0, 540.0]]))
    assert corners[0, 0] <= 0 and corners[0, 1] <= 0 and corners[1, 0] >= 512 and corners[1, 1] >= 512
    head = face.to_canvas(np.array([face.head.centre]))[0]
    assert abs(head[0] - 256) < 1 and abs(head[1] - 256) < 60  # the head in the middle
