"""The demo's picture helpers: rows, contact sheet and display detection."""

from __future__ import annotations

import socket

import numpy as np

from facecast_demo import media as demo_media


def test_side_by_side_scales_panels_to_one_height_in_order():
    a = np.full((480, 640, 3), 200, np.uint8)
    b = np.full((100, 100, 3), 50, np.uint8)
    row = demo_media.side_by_side([a, b], ["a", "b"], height=240, gap=4)
    top = demo_media.STRIP  # titles sit in a strip above the pictures
    assert row.shape == (top + 240, 320 + 4 + 240, 3)
    assert row[top + 120, 100, 0] == 200 and row[top + 120, 320 + 4 + 100, 0] == 50
    assert row[top + 120, 321, 0] == 30  # the gap
    assert (row[top : top + 3, :320] == 200).all()  # the picture starts below its title


def test_contact_sheet_grid_and_even_picks():
    frames = [np.full((90, 160, 3), 10 * i, np.uint8) for i in range(12)]
    sheet = demo_media.contact_sheet(frames, [str(i) for i in range(12)], columns=3, width=480)
    cell = 90 + demo_media.STRIP  # captions in a strip below each frame
    assert sheet.shape == (4 * cell + 4, 480 + 4, 3)
    assert sheet[2 + cell * 3 + 10, 2 + 160 * 2 + 10, 0] == 110  # frame 11, bottom right
    assert (sheet[2 + cell * 3 + 85 : 2 + cell * 3 + 90, 2 + 160 * 2 + 10, 0] == 110).all()
    assert demo_media.pick_evenly(100, 12)[0] == 0 and demo_media.pick_evenly(100, 12)[-1] == 99
    assert len(set(demo_media.pick_evenly(100, 12))) == 12
    assert demo_media.pick_evenly(5, 12) == [0, 1, 2, 3, 4]


def test_expressive_picks_skip_the_neutral_hold_and_take_the_peaks():
    activity = np.zeros(400)
    activity[100:] = 0.2
    peaks = [110, 160, 187, 260, 385]  # in the middle halves of their stretches
    activity[peaks] = 1.0
    picks = demo_media.pick_expressive(activity, 12)
    assert len(picks) == 12 and min(picks) >= 100 and picks == sorted(picks)
    assert set(peaks) <= set(picks)
    assert demo_media.pick_expressive(np.zeros(5), 12) == [0, 1, 2, 3, 4]
    assert len(set(demo_media.pick_expressive(np.zeros(50), 12))) == 12


def test_display_detection(tmp_path):
    assert not demo_media.display_available({})
    assert not demo_media.display_available({"DISPLAY": ":12345"})  # no such X socket
    path = tmp_path / "wl"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(str(path))
    s.listen(1)
    try:
        assert demo_media.display_available({"WAYLAND_DISPLAY": str(path)})
        assert demo_media.display_available({"WAYLAND_DISPLAY": "wl", "XDG_RUNTIME_DIR": str(tmp_path)})
    finally:
        s.close()
    assert not demo_media.display_available({"WAYLAND_DISPLAY": str(path)})


def test_video_out_writes_a_readable_avi(tmp_path):
    import cv2

    v = demo_media.VideoOut(tmp_path / "v.avi", 30)
    for i in range(10):
        v.write(np.full((121, 161, 3), 20 * i, np.uint8))
    v.close()
    cap = cv2.VideoCapture(str(tmp_path / "v.avi"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 10


class _Perf:
    """Ground truth only: frame i's parameter m10.h is i / 1000."""

    fps = 30.0

    def truth(self, i):
        p = np.full((14, 2), np.nan)
        p[[2, 3, 4, 5, 6, 7, 10, 11, 12, 13]] = 0.0
        p[10, 0] = i / 1000
        return None, None, p, None


def _row(seq, frame, t_frame):
    p = _Perf().truth(frame)[2]
    return {
        "seq": seq,
        "t_us": round(t_frame * 1e6 / 30),
        "params": [None if np.isnan(r[0]) else [float(r[0]), float(r[1])] for r in p],
    }


def test_performer_indices_follow_drops_and_stalls():
    from facecast_demo import performer as demo

    rows = [_row(s, s + 3, s + 3) for s in range(0, 10)]  # 3 frames before calibration
    rows += [_row(10, 15, 15)]  # frames 13, 14 captured, not sent
    rows += [_row(11, 16, 19)]  # the source stalled 3 frames
    rows += [_row(s, s + 5, s + 8) for s in range(12, 20)]
    truth = [round(r["params"][10][0] * 1000) for r in rows]  # the frame each row shows
    assert truth[:12] == [3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 15, 16]
    assert demo.performer_indices(_Perf(), rows) == truth
