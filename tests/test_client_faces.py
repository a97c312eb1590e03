"""Cartoon parts follow the parameters with the cartoon's own maxima; blinks; mouth hysteresis;
morph face mouth interior; conformation points files."""

import json

import numpy as np
import pytest
from client_support import brows, jaw, neutral_params

from animation_client.faces import texture
from animation_client.faces.cartoon import PRESETS, Blinker, CartoonFace, MouthLatch
from animation_client.faces.morph_face import MorphFace
from animation_client.faces.points import DEFAULT_POINTS, Conformation, PointsError, load_points, save_points
from animation_client.faces.shapes import Part


def part(parts, name, k=0):
    return [p for p in parts if p.name == name][k]


def names(parts):
    return [p.name for p in parts]


@pytest.fixture
def face():
    return CartoonFace(PRESETS["standard"], rng=np.random.default_rng(0))


def test_bottom_lip_down_moves_lip_chin_and_jaw(face):
    n = face.parts(neutral_params(), 0.0)
    o = face.parts(jaw(0.8), 0.0)
    for name in ("lip_bottom", "chin", "face"):  # the face's outline holds the jaw
        dy = part(o, name).vertices()[:, 1].max() - part(n, name).vertices()[:, 1].max()
        assert dy > 10, name
    # The top lip and the eyes do not move with the jaw.
    assert part(o, "lip_top").vertices()[:, 1].min() <= part(n, "lip_top").vertices()[:, 1].min() + 1
    np.testing.assert_allclose(part(o, "eye_white").triangles, part(n, "eye_white").triangles, atol=1.0)


def test_mouth_opens_past_threshold_with_hysteresis(face):
    assert "mouth" not in names(face.parts(jaw(0.1), 0.0))
    assert "mouth" in names(face.parts(jaw(0.4), 0.0))
    # Between the thresholds it stays as it was.
    sep_mid = (face.mouth.open_at + face.mouth.close_at) / 2
    amount = sep_mid * face.maxima[13, 1] / (face.maxima[13, 1] * 1.1)
    assert "mouth" in names(face.parts(jaw(amount), 0.0))
    assert "mouth" not in names(face.parts(jaw(0.0), 0.0))
    assert "mouth" not in names(face.parts(jaw(amount), 0.0))


def test_latch():
    m = MouthLatch(0.2, 0.1)
    assert [m.update(s) for s in (0.15, 0.25, 0.15, 0.05, 0.15)] == [False, True, True, False, False]
    with pytest.raises(ValueError):
        MouthLatch(0.1, 0.2)


def test_brows_rise_with_brow_parameters(face):
    n = part(face.parts(neutral_params(), 0), "brow").vertices()[:, 1].mean()
    up = part(face.parts(brows(0.8), 0), "brow").vertices()[:, 1].mean()
    down = part(face.parts(brows(-0.5), 0), "brow").vertices()[:, 1].mean()
    assert up < n - 5 and down > n + 3


def test_eyes_follow_brows_and_smile(face):
    def eye_height(params):
        v = part(face.parts(params, 0), "eye_white").vertices()[:, 1]
        return np.ptp(v)

    rest = eye_height(neutral_params())
    smile = neutral_params()
    smile[[10, 11], 1] = -0.8
    assert eye_height(brows(0.8)) > rest * 1.15
    assert eye_height(brows(-0.8)) < rest * 0.85
    assert eye_height(smile) < rest * 0.9


def test_parameters_apply_with_each_cartoons_own_maxima():
    narrow = CartoonFace(PRESETS["narrow"], rng=np.random.default_rng(0))
    wide = CartoonFace(PRESETS["wide"], rng=np.random.default_rng(0))
    p = neutral_params()
    p[11] = (0.5, 0.0)  # right mouth corner outwards by half its maximum
    dn = narrow.positions(p)[11, 0] - narrow.neutral[11, 0]
    dw = wide.positions(p)[11, 0] - wide.neutral[11, 0]
    assert dn == pytest.approx(0.5 * (narrow.metrics.face_width - narrow.metrics.mouth_width) / 2)
    assert dw == pytest.approx(0.5 * (wide.metrics.face_width - wide.metrics.mouth_width) / 2)
    assert dw > dn * 1.3


def test_blinks_about_seventeen_times_a_minute_reproducibly():
    def blink_times(seed):
        b = Blinker(np.random.default_rng(seed))
        t = np.arange(0, 700, 1 / 60)
        c = np.array([b.closure(x) for x in t])
        starts = t[1:][(c[1:] > 0.99) & (c[:-1] <= 0.99)]
        return starts, c

    s1, c = blink_times(3)
    s2, _ = blink_times(3)
    np.testing.assert_array_equal(s1, s2)
    assert 160 <= len(s1) <= 240  # 700 s / 3.5 s = 200: a person's resting rate
    assert (np.diff(s1) >= 0.8).all()
    assert c.max() == 1.0 and (c == 0).mean() > 0.9


def test_lids_cover_the_eyes_during_a_blink():
    face = CartoonFace(PRESETS["standard"], rng=np.random.default_rng(1))
    t_closed = face.blinker._next if face.blinker._next else None
    face.parts(neutral_params(), 0.0)
    t_closed = face.blinker._next + face.blinker.close_s + 0.01
    assert "lid" not in names(face.parts(neutral_params(), t_closed - 0.5))
    lids = [p for p in face.parts(neutral_params(), t_closed) if p.name == "lid"]
    eye = part(face.parts(neutral_params(), t_closed), "eye_white").vertices()
    assert len(lids) == 2
    assert lids[0].vertices()[:, 1].max() >= eye[:, 1].max()


def test_morph_mouth_interior_fills_the_opening_and_fades_in_as_the_lips_part():
    conf = load_points(None)
    m = MorphFace(conf, cells=80)
    m.update(neutral_params())
    assert m.mouth_parts() == []  # closed: the picture's own lips, nothing drawn over them
    m.update(jaw(0.05))
    slight = m.mouth_parts()
    m.update(jaw(0.9))
    opened = m.mouth_parts()

    def area(parts):
        t = [p for p in parts if p.name == "mouth"][0].triangles
        a, b, c = t[:, 0], t[:, 1], t[:, 2]
        u, v = b - a, c - a
        return np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]).sum() / 2

    # The inside's outline is the opening: the slit's nodes where the mesh has them.
    top, bot = m.positions[m.mesh.slit[0]], m.positions[m.mesh.slit[1]]
    poly = np.concatenate([top, bot[::-1]])
    x, y = poly[:, 0], poly[:, 1]
    opening = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    assert area(opened) == pytest.approx(opening, rel=0.05)
    parted = (m.destination(jaw(0.9))[13, 1] - m.destination(jaw(0.9))[12, 1]) - (
        conf.points[13, 1] - conf.points[12, 1]
    )
    assert area(opened) > 0.3 * parted * (conf.points[11, 0] - conf.points[10, 0])
    # It fades in over the first pixels: barely there when the lips barely part.
    assert [p for p in slight if p.name == "mouth"][0].colour[3] < 255
    assert [p for p in opened if p.name == "mouth"][0].colour[3] == 255
    # Teeth one by one, each of its own height: not stretched with the opening.
    teeth = [p for p in opened if p.name == "teeth"]
    assert len(teeth) >= 8
    assert max(np.ptp(t.vertices()[:, 1]) for t in teeth) < 0.5 * np.ptp(poly[:, 1])


def test_shipped_default_face_matches_its_generator(tmp_path):
    png, js = texture.write_assets(tmp_path)
    assert json.loads(js.read_text()) == json.loads(DEFAULT_POINTS.read_text())
    shipped = texture.load_texture(None)
    assert shipped.shape == (512, 512, 4)
    # Anti-aliased drawing may differ by a grey level between OpenCV versions.
    diff = np.abs(shipped.astype(int) - texture.load_texture(png).astype(int))
    assert diff.mean() < 0.5 and (diff > 8).mean() < 0.01
    assert texture.DEFAULT_TEXTURE.stat().st_size < 200_000


def test_points_round_trip(tmp_path):
    conf = load_points(None)
    p = tmp_path / "p.json"
    save_points(p, Conformation(conf.points + 1, conf.image_size))
    again = load_points(p)
    np.testing.assert_allclose(again.points, conf.points + 1)


@pytest.mark.parametrize(
    "doc, match",
    [
        ("not json", "not valid JSON"),
        ('{"points": []}', "lacks the key 'image_size'"),
        ('{"points": [[1, 2]], "image_size": [512, 512]}', "exactly 14 points"),
        ('{"points": [[1, 2]] * 14, "image_size": [512, 512]}', "not valid JSON"),
        ('{"format": "other", "points": [], "image_size": [1, 1]}', "format"),
    ],
)
def test_bad_points_files_are_named(tmp_path, doc, match):
    p = tmp_path / "bad.json"
    p.write_text(doc)
    with pytest.raises(PointsError, match=match):
        load_points(p)


def test_points_outside_the_texture_or_degenerate(tmp_path):
    conf = load_points(None)
    pts = conf.points.tolist()
    pts[3] = [600, 10]
    with pytest.raises(PointsError, match="point 3 .*outside"):
        save_points(tmp_path / "x.json", Conformation(np.array(pts), (512, 512)))
    flat = np.tile([[100.0, 100.0]], (14, 1))
    p = tmp_path / "flat.json"
    p.write_text(json.dumps({"points": flat.tolist(), "image_size": [512, 512]}))
    with pytest.raises(PointsError, match="degenerate"):
        load_points(p)
    with pytest.raises(PointsError, match="does not exist"):
        load_points(tmp_path / "missing.json")


def test_point_editor_selects_places_drags_and_saves(tmp_path):
    from animation_client.faces.points import PointEditor

    conf = load_points(None)
    ed = PointEditor(conf)
    ed.click(conf.points[12] + (3, -2))  # near the top lip point: select it
    assert ed.selected == 12
    ed.click((256, 360))  # elsewhere: the selected point goes there
    np.testing.assert_allclose(ed.points[12], (256, 360))
    ed.drag((258, 362))
    ed.next()
    assert ed.selected == 13
    path = tmp_path / "edited.json"
    ed.save(path)
    np.testing.assert_allclose(load_points(path).points[12], (258, 362))
    # Points that no longer make a face are refused, and nothing is written.
    for i in range(14):
        ed.selected = i
        ed.drag((100, 100))
    with pytest.raises(PointsError):
        ed.save(tmp_path / "bad.json")
    assert not (tmp_path / "bad.json").exists()


def test_views_remake_a_face_only_when_its_inputs_change():
    """A held or neutral stream gives the same parameters frame after frame: the views keep
    the last frame's geometry instead of recomputing it, and recompute at once when the
    parameters, the pose or the eyes change."""
    from animation_client.gl.view import CartoonView, MorphView

    cartoon = CartoonView(CartoonFace(PRESETS["standard"], rng=np.random.default_rng(0)))
    morph = MorphView(MorphFace(load_points(None), cells=40), texture.load_texture(None), 512.0)
    made = {"cartoon": 0, "morph": 0}
    frame, warp = cartoon.face.frame, morph.face.update

    def counted(name, fn):
        def call(*a, **k):
            made[name] += 1
            return fn(*a, **k)

        return call

    cartoon.face.frame = counted("cartoon", frame)
    morph.face.update = counted("morph", warp)
    still = np.zeros((3, 2))  # a head pose at rest
    eyes = np.array([[0.8, 0.8], [0.0, 0.0], [0.0, 0.0]])  # measured, open, ahead: no blinks
    for k in range(5):
        for v in (cartoon, morph):
            v.update(neutral_params(), k / 60, still, eyes)
    assert made == {"cartoon": 1, "morph": 1}
    first = cartoon.parts
    for v in (cartoon, morph):
        v.update(jaw(0.5), 5 / 60, still, eyes)
    assert made == {"cartoon": 2, "morph": 2}
    assert (
        part(cartoon.parts, "lip_bottom").vertices()[:, 1].max()
        > part(first, "lip_bottom").vertices()[:, 1].max()
    )
    shut = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])  # the same face, eyes closing
    for v in (cartoon, morph):
        v.update(jaw(0.5), 6 / 60, still, shut)
    assert made == {"cartoon": 3, "morph": 2}  # the morph's mesh is the same; its lids move
    turned = np.array([[0.0, 0.0], [0.0, 0.0], [15.0, 0.0]])
    for v in (cartoon, morph):
        v.update(jaw(0.5), 7 / 60, turned, shut)
    assert made == {"cartoon": 4, "morph": 3}


def test_vertex_colours_follow_a_fading_part_of_an_unchanged_layout():
    """The vertex colours of a list of parts are kept while its colours stay the same; a part
    that fades (same shape, another alpha) gets its new colour at once."""
    from animation_client.faces.shapes import ellipse, vertex_attributes

    def parts(alpha):
        return [
            Part.of_fan("face", (200, 150, 100, 255), ellipse(50, 50, 30, 40, 12), (250, 200, 150, 255)),
            Part.of_fan("mouth", (90, 20, 30, alpha), ellipse(50, 70, 10, 4, 10)),
        ]

    _, shown, _ = vertex_attributes(parts(255))
    _, again, _ = vertex_attributes(parts(255))
    _, faded, _ = vertex_attributes(parts(64))
    np.testing.assert_array_equal(again, shown)
    face = 12 * 3
    np.testing.assert_array_equal(faded[:face], shown[:face])
    np.testing.assert_allclose(faded[face:, 3], 64 / 255)
    np.testing.assert_allclose(shown[face:, 3], 1.0)
    np.testing.assert_allclose(
        shown[0], np.array([250, 200, 150, 255]) / 255, rtol=1e-6
    )  # a fan centre: inner
