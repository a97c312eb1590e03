"""Camera frames decoded only where the tracker looks: partial JPEG decoding through restart
intervals, YUYV conversion in part, and the tracker's results unchanged by either."""

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker_server.capture import frames
from tracker_server.capture.frames import FrameError, JpegFrame, YuyvFrame, decode_jpeg
from tracker_server.capture.sources import EndOfSource, FileSource, SourceError
from tracker_server.config import TrackerConfig
from tracker_server.pipeline import Pipeline
from tracker_server.synthetic.performer import SyntheticPerformer
from tracker_server.vision import kernels


def encode(img, rst=0, sampling=cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420, quality=85):
    p = [cv2.IMWRITE_JPEG_QUALITY, quality, cv2.IMWRITE_JPEG_SAMPLING_FACTOR, sampling]
    if rst:
        p += [cv2.IMWRITE_JPEG_RST_INTERVAL, rst]
    return cv2.imencode(".jpg", img, p)[1].tobytes()


@pytest.fixture(scope="module")
def performer():
    perf = SyntheticPerformer("calm", size=(640, 480), n_frames=16)
    return perf, [f.image for f in perf]


def contains(valid, rect, size):
    x0, y0, x1, y1 = max(0, rect[0]), max(0, rect[1]), min(size[0], rect[2]), min(size[1], rect[3])
    return any(v[0] <= x0 and v[1] <= y0 and x1 <= v[2] and y1 <= v[3] for v in valid)


@pytest.mark.parametrize(
    "sampling",
    [
        cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420,
        cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422,
        cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444,
    ],
)
@pytest.mark.parametrize("rst", [1, 4, 40, 80])  # MCUs: one, a few, a 4:2:0 row, two rows
def test_partial_decoding_equals_full_decoding_on_the_regions(performer, sampling, rst):
    _, images = performer
    rng = np.random.default_rng(rst)
    # a noisy frame too: smooth synthetic skin would hide an upsampling difference at a cut
    noisy = (images[3].astype(int) + rng.integers(-40, 41, images[3].shape)).clip(0, 255)
    for img in (images[3], noisy.astype(np.uint8)):
        data = encode(img, rst, sampling)
        full = decode_jpeg(data)
        assert JpegFrame(data).layout.restart == rst
        for _ in range(8):
            rects = []
            for _ in range(rng.integers(1, 5)):
                x, y = rng.integers(-20, 640), rng.integers(-20, 480)
                rects.append((x, y, x + rng.integers(1, 90), y + rng.integers(1, 90)))
            out, valid = JpegFrame(data).partial(rects, np.zeros_like(full))
            for r in rects:
                assert contains(valid, r, (640, 480)), (r, valid)
            for x0, y0, x1, y1 in valid:
                np.testing.assert_array_equal(out[y0:y1, x0:x1], full[y0:y1, x0:x1])


def test_a_small_region_decodes_a_small_part(performer):
    _, images = performer
    data = encode(images[0], rst=4)
    out, valid = JpegFrame(data).partial([(300, 200, 330, 230)])
    ((x0, y0, x1, y1),) = valid
    assert (x1 - x0) * (y1 - y0) < 0.05 * 640 * 480


def test_without_restart_markers_the_frame_is_decoded_whole(performer):
    _, images = performer
    data = encode(images[0])
    f = JpegFrame(data)
    assert f.layout.restart == 0 and not f.layout.splittable
    out, valid = f.partial([(10, 10, 20, 20)])
    assert valid == [(0, 0, 640, 480)]
    np.testing.assert_array_equal(out, cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR))


def test_reduced_decoding_is_dct_scaled(performer):
    _, images = performer
    f = JpegFrame(encode(images[0], rst=40))
    for k in (2, 4, 8):
        small = f.reduced(k)
        assert small.shape == (480 // k, 640 // k, 3)
        ref = cv2.resize(images[0], (640 // k, 480 // k), interpolation=cv2.INTER_AREA)
        assert np.abs(small.astype(int) - ref).mean() < 6


def test_without_simplejpeg_opencv_decodes_the_same(performer, monkeypatch):
    _, images = performer
    data = encode(images[1], rst=4)
    with_sj = JpegFrame(data).partial([(100, 100, 200, 200)])
    monkeypatch.setattr(frames, "simplejpeg", None)
    full = decode_jpeg(data)
    np.testing.assert_array_equal(full, cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR))
    out, valid = JpegFrame(data).partial([(100, 100, 200, 200)])
    assert valid == with_sj[1]
    for x0, y0, x1, y1 in valid:
        np.testing.assert_array_equal(out[y0:y1, x0:x1], full[y0:y1, x0:x1])
    assert JpegFrame(data).reduced(2).shape == (240, 320, 3)


def test_yuyv_converted_in_part_equals_converted_whole(performer):
    _, images = performer
    yuyv = cv2.cvtColor(
        images[2], cv2.COLOR_BGR2YUV_YUYV if hasattr(cv2, "COLOR_BGR2YUV_YUYV") else cv2.COLOR_BGR2YUV
    )
    if yuyv.ndim == 3 and yuyv.shape[2] == 3:  # no direct encoder: build 4:2:2 by hand
        y = yuyv[:, :, 0]
        uv = np.empty_like(y)
        uv[:, 0::2], uv[:, 1::2] = yuyv[:, 0::2, 1], yuyv[:, 0::2, 2]
        yuyv = np.dstack([y, uv])
    f = YuyvFrame(yuyv)
    full = cv2.cvtColor(yuyv, cv2.COLOR_YUV2BGR_YUYV)
    out, valid = f.partial([(101, 50, 203, 120), (0, 300, 33, 480)])
    assert contains(valid, (101, 50, 203, 120), (640, 480))
    for x0, y0, x1, y1 in valid:
        np.testing.assert_array_equal(out[y0:y1, x0:x1], full[y0:y1, x0:x1])
    np.testing.assert_array_equal(f.full(), full)
    assert f.reduced(2).shape == (240, 320, 3)


def test_capture_buffers_are_recognised():
    jpeg = np.frombuffer(encode(np.zeros((16, 16, 3), np.uint8)), np.uint8)
    assert isinstance(frames.from_capture(jpeg.reshape(1, -1)), JpegFrame)
    assert isinstance(frames.from_capture(np.zeros((4, 6, 2), np.uint8)), YuyvFrame)
    bgr = np.zeros((4, 6, 3), np.uint8)
    assert frames.from_capture(bgr) is bgr
    with pytest.raises(FrameError, match="neither JPEG bytes, YUYV nor BGR"):
        frames.from_capture(np.zeros((4, 6), np.float32))
    with pytest.raises(FrameError):
        JpegFrame(b"not a jpeg at all")


def test_damaged_jpegs_give_a_frame_error_or_an_image_never_a_crash(performer):
    _, images = performer
    data = bytearray(encode(images[0][:128, :128], rst=2))
    rng = np.random.default_rng(7)
    for k in range(300):
        d = bytearray(data)
        if k % 3 == 0:
            d = d[: rng.integers(2, len(d))]
        else:
            for _ in range(rng.integers(1, 8)):
                d[rng.integers(0, len(d))] = rng.integers(0, 256)
        try:
            f = JpegFrame(bytes(d))
            out, valid = f.partial([(10, 10, 40, 40)])
            assert out.dtype == np.uint8 and out.ndim == 3
        except FrameError:
            pass


def track_all(images_or_frames, cfg):
    pipe = Pipeline(cfg, session_id=b"framestx")
    out = [pipe.process(f, i * 33_333) for i, f in enumerate(images_or_frames)]
    return pipe, out


@pytest.mark.parametrize("rst", [4, 40])
def test_the_tracker_gives_the_same_markers_from_partial_decoding(performer, rst):
    perf, images = performer
    cfg = TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high)
    data = [encode(im, rst) for im in images]
    ref_pipe, ref = track_all([decode_jpeg(d) for d in data], cfg)
    pipe, got = track_all([JpegFrame(d) for d in data], cfg)
    assert pipe.regions.partial >= len(data) - 3  # all but the first after calibrating
    for a, b in zip(ref, got):
        assert a.status == b.status
        np.testing.assert_array_equal(a.markers, b.markers)
        assert a.packet == b.packet


@pytest.mark.parametrize("compiled", [True, False])
def test_a_search_outside_the_decoded_area_is_tracked_again_on_the_whole_frame(performer, compiled):
    if compiled and not kernels.AVAILABLE:
        pytest.skip("numba is not installed")
    perf, images = performer
    cfg = TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high)
    data = [encode(im, 4) for im in images]
    pipe, _ = track_all([JpegFrame(d) for d in data[:4]], cfg)
    tracker = pipe.tracker
    tracker.compiled = compiled
    before = tracker.snapshot()
    real_track = type(tracker).track
    seen = []

    def track(self, image):
        # the first attempt reads (compiled: says it read) a corner the area does not cover
        result = real_track(self, image)
        seen.append(image)
        if len(seen) == 1:
            if compiled:
                self._outside[0] = True
            else:
                self.searched = list(self.searched) + [[0, 0, 8, 8]]
            self.drops = 99  # state the retry must undo
        return result

    tracker.track = track.__get__(tracker)
    r = pipe.process(JpegFrame(data[4]), 4 * 33_333)
    assert pipe.regions.retried == 1 and len(seen) == 2
    np.testing.assert_array_equal(seen[1], decode_jpeg(data[4]))
    assert tracker.drops == 0 and r.status == "tracked"
    assert before["last"] is not tracker.last  # it did track (state moved on once)


def test_a_motion_jpeg_file_is_served_undecoded(tmp_path, performer):
    _, images = performer
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(
        str(path),
        cv2.CAP_FFMPEG,
        cv2.VideoWriter_fourcc(*"MJPG"),
        60,
        (640, 480),
        [cv2.VIDEOWRITER_PROP_RAW_VIDEO, 1],
    )
    assert w.isOpened()
    data = [encode(im, 40) for im in images[:3]]
    for d in data:
        w.write(np.frombuffer(d, np.uint8).reshape(1, -1))
    w.release()
    src = FileSource(str(path), fast=True, loop=True)
    assert src.encoded and src.fps == 60
    got = [src.read()[0] for _ in range(5)]
    assert all(isinstance(f, JpegFrame) and f.size == (640, 480) for f in got)
    assert got[0].data == data[0] and got[3].data == data[0]  # looped
    np.testing.assert_array_equal(got[1].full(), decode_jpeg(data[1]))
    plain = FileSource(str(path), fast=True, encoded=False)
    assert not plain.encoded and plain.read()[0].shape == (480, 640, 3)


def test_damaged_frames_in_a_motion_jpeg_file_are_skipped_and_logged(tmp_path, performer, caplog):
    _, images = performer
    path = tmp_path / "bad.avi"
    w = cv2.VideoWriter(
        str(path),
        cv2.CAP_FFMPEG,
        cv2.VideoWriter_fourcc(*"MJPG"),
        30,
        (640, 480),
        [cv2.VIDEOWRITER_PROP_RAW_VIDEO, 1],
    )
    good = encode(images[0], 40)
    for data in (good, b"\x00\x01junk, not a jpeg" * 4, good):
        w.write(np.frombuffer(data, np.uint8).reshape(1, -1))
    w.release()
    caplog.set_level("WARNING", logger="tracker_server.capture")
    src = FileSource(str(path), fast=True)
    assert src.read()[0].data == good and src.read()[0].data == good
    assert src.damaged == 1 and "bad.avi: damaged frame skipped (1 so far)" in caplog.text
    with pytest.raises(EndOfSource):
        src.read()


def test_a_file_of_nothing_but_damaged_frames_is_a_source_error(tmp_path):
    path = tmp_path / "junk.avi"
    w = cv2.VideoWriter(
        str(path),
        cv2.CAP_FFMPEG,
        cv2.VideoWriter_fourcc(*"MJPG"),
        30,
        (32, 32),
        [cv2.VIDEOWRITER_PROP_RAW_VIDEO, 1],
    )
    for _ in range(3):
        w.write(np.frombuffer(b"\x00\x01junk, not a jpeg" * 4, np.uint8).reshape(1, -1))
    w.release()
    with pytest.raises(SourceError, match="junk.avi yields no frames"):
        FileSource(str(path), fast=True).read()


def test_a_camera_sending_damaged_frames_skips_them_then_gives_up(monkeypatch):
    from tracker_server.capture import sources as capture

    good = np.frombuffer(encode(np.zeros((16, 16, 3), np.uint8)), np.uint8).reshape(1, -1)
    junk = np.frombuffer(b"\x00junk" * 8, np.uint8).reshape(1, -1)

    class Camera:
        def __init__(self, target, api):
            self.frames = [good, junk, good] + [junk] * 40

        def isOpened(self):
            return True

        def set(self, prop, value):
            return True

        def get(self, prop):
            return {
                cv2.CAP_PROP_FRAME_WIDTH: 16,
                cv2.CAP_PROP_FRAME_HEIGHT: 16,
                cv2.CAP_PROP_FPS: 60.0,
                cv2.CAP_PROP_FOURCC: cv2.VideoWriter_fourcc(*"MJPG"),
            }.get(prop, 0)

        def read(self):
            return True, self.frames.pop(0)

        def release(self):
            pass

    monkeypatch.setattr(cv2, "VideoCapture", Camera)
    monkeypatch.setattr(capture.os.path, "exists", lambda p: True)
    src = capture.DeviceSource(capture.parse_source("webcam:0"))
    assert src.encoded and src.fps == 60.0
    assert isinstance(src.read()[0], JpegFrame)  # the first, read while opening
    assert isinstance(src.read()[0], JpegFrame) and src.damaged == 1
    with pytest.raises(SourceError, match="only damaged frames"):
        src.read()


def test_an_unpaced_source_is_read_as_fast_as_frames_are_taken_not_faster():
    # Undecoded frames are read in microseconds: a capture thread spinning on them would
    # only overwrite frames and starve the tracker. Unpaced, every frame is taken.
    from tracker_server.capture.sources import CaptureThread, FrameClock

    class Fast:
        description, fps, paced = "fast", 30.0, False

        def __init__(self):
            self.i = 0

        def read(self):
            self.i += 1
            return np.zeros((2, 2, 3), np.uint8), self.i

        def close(self):
            pass

    cap = CaptureThread(Fast(), Fast, clock=FrameClock())
    cap.start()
    try:
        got = [cap.slot.take(timeout=1).index for _ in range(50)]
    finally:
        cap.stop()
    assert got == list(range(50)) and cap.slot.dropped == 0


@pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed")
def test_the_compiled_tracker_tells_when_it_read_beyond_what_was_decoded(performer):
    perf, images = performer
    cfg = TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high)
    pipe, _ = track_all(images[:4], cfg)
    tracker = pipe.tracker
    state = tracker.snapshot()
    h, w = images[4].shape[:2]
    for decoded, beyond in (
        (np.array([[0, 0, w, h]]), False),
        (np.array([[0, 0, w, h // 2]]), True),  # the mouth's region lies in the lower half
        (np.array([[0, 0, w, h // 2], [0, h // 2, w, h]]), True),  # a window across the cut
    ):
        tracker.restore(state)
        tracker.decoded = decoded.astype(np.int64)
        tracker.track(images[4])
        assert tracker.read_outside is beyond
    tracker.restore(state)
    tracker.decoded = tracker.whole
    tracker.compiled = False
    tracker.track(images[4])
    assert not tracker.read_outside


# ---------------------------------------------------------------- restart markers that lie


def _intervals(data: bytes) -> tuple[int, list[int]]:
    """(scan start, offsets of the restart markers) of a JPEG with restart intervals."""
    lay = frames.jpeg_layout(data)
    a = np.frombuffer(data, np.uint8)
    at = np.flatnonzero((a[:-1] == 0xFF) & ((a[1:] & 0xF8) == 0xD0))
    return lay.scan_at, [int(x) for x in at if x >= lay.scan_at]


def _drop_interval(data: bytes, k: int) -> bytes:
    """The JPEG with restart interval ``k`` cut out (and its marker): a camera's lost USB chunk."""
    scan, at = _intervals(data)
    start = scan if k == 0 else at[k - 1] + 2
    return data[:start] + data[at[k] + 2 :]


def _split_interval(data: bytes, k: int) -> bytes:
    """A restart marker inserted in the middle of interval ``k``: one interval more."""
    scan, at = _intervals(data)
    start = scan if k == 0 else at[k - 1] + 2
    mid = (start + at[k]) // 2
    while data[mid - 1] == 0xFF:
        mid += 1
    return data[:mid] + bytes((0xFF, 0xD0 + (k & 7))) + data[mid:]


@pytest.mark.parametrize("damage", ["drop", "split"])
def test_a_frame_whose_restart_markers_lie_is_counted_damaged_not_tracked(performer, damage):
    # Before: the partial decoder spliced the interval it took for the face's rows, the
    # beads came out up to 16.8 px away (0.31 px on the intact frame) and no frame was
    # counted damaged. Now the markers are checked against the image's size and order.
    perf, images = performer
    cfg = TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high)
    data = [encode(im, 40) for im in images]
    pipe = Pipeline(cfg, session_id=b"framestx")
    ref = Pipeline(cfg, session_id=b"framestx")
    for i, d in enumerate(data[:10]):
        pipe.process(JpegFrame(d), i * 33_333)
        ref.process(JpegFrame(d), i * 33_333)
    assert pipe.regions.partial >= 6
    bad = _drop_interval(data[10], 14) if damage == "drop" else _split_interval(data[10], 14)
    with pytest.raises(FrameError, match="damaged JPEG"):
        JpegFrame(bad)
    # the same bytes handed to the pipeline as a frame that was already wrapped
    frame = JpegFrame(data[10])
    frame.data = bad
    frame._starts = None
    got = pipe.process(frame, 10 * 33_333)
    truth = ref.process(JpegFrame(data[10]), 10 * 33_333)
    assert truth.status == "tracked"
    assert got.status == "dropped" and "damaged" in got.reason and pipe.damaged == 1
    nxt = pipe.process(JpegFrame(data[11]), 11 * 33_333)
    want = ref.process(JpegFrame(data[11]), 11 * 33_333)
    np.testing.assert_allclose(nxt.markers, want.markers, atol=0.5)


@settings(max_examples=200, deadline=None)
@given(
    rst=st.sampled_from([1, 3, 8, 20, 40, 80]),
    edits=st.lists(
        st.tuples(st.sampled_from(["drop", "split", "renumber", "flip", "cut"]), st.integers(0, 10**6)),
        min_size=1,
        max_size=3,
    ),
)
def test_fuzzed_restart_intervals_give_an_error_or_the_pixels_of_a_whole_decode(rst, edits):
    img = _FUZZ_IMAGE
    data = encode(img, rst)
    for kind, r in edits:
        try:
            scan, at = _intervals(data)
        except FrameError:
            break
        if not at:
            break
        k = r % len(at)
        if kind == "drop":
            data = _drop_interval(data, k)
        elif kind == "split":
            data = _split_interval(data, k)
        elif kind == "renumber":
            b = bytearray(data)
            b[at[k] + 1] = 0xD0 + ((b[at[k] + 1] + 1 + r % 6) & 7)
            data = bytes(b)
        elif kind == "flip":
            b = bytearray(data)
            i = scan + r % (len(b) - scan - 2)
            b[i] ^= 1 << (r % 8)
            data = bytes(b)
        else:
            data = data[: scan + r % (len(data) - scan)]
    try:
        f = JpegFrame(data)
        out, valid = f.partial([(20, 20, 90, 60), (100, 70, 150, 120)])
    except FrameError:
        return
    ref = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if ref is None:
        return
    for x0, y0, x1, y1 in valid:
        np.testing.assert_array_equal(out[y0:y1, x0:x1], ref[y0:y1, x0:x1])


_FUZZ_IMAGE = (np.random.default_rng(3).integers(0, 255, (128, 160, 3))).astype(np.uint8)
_FUZZ_IMAGE = cv2.GaussianBlur(_FUZZ_IMAGE, (7, 7), 2)
