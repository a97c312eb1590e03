"""Jitter buffer, interpolation, hold and ease to neutral; decoder ordering and epochs."""

import numpy as np
import pytest
from client_support import calibration, jaw, neutral_params

import protocol
from animation_client.playback.decoder import Decoder, JsonlDump
from animation_client.playback.timeline import Playback, PlaybackConfig


def ramp(i):
    """Bottom lip parameter rising steadily with the frame index."""
    return jaw(min(1.0, i / 60))


def feed_30hz(pb, n, jitter_s=0.0, rng=None, start=0, t_base=5.0):
    """Frames i = start..n-1 captured at 30 Hz, arriving 20 ms later plus jitter."""
    arrivals = []
    for i in range(start, n):
        t = t_base + i / 30
        arrive = t + 0.020 + (rng.uniform(0, jitter_s) if rng is not None else 0.0)
        arrivals.append((arrive, i, t))
    return sorted(arrivals)


def play(pb, arrivals, until, rate=60.0, t_from=None):
    """Interleave arrivals and 60 Hz samples; returns (times, samples)."""
    out = []
    k = 0
    t = arrivals[0][0] if t_from is None else t_from
    while t < until:
        while k < len(arrivals) and arrivals[k][0] <= t:
            a, i, tc = arrivals[k]
            pb.push(i, round(tc * 1e6), ramp(i), a)
            k += 1
        out.append((t, pb.sample(t)))
        t += 1 / rate
    return out


@pytest.mark.parametrize("jitter, delay", [(0.0, 1 / 30), (0.012, 1 / 30 + 0.015)])
def test_60hz_output_from_30hz_input_is_smooth(jitter, delay):
    # Interpolating needs the next frame, hence one frame of delay; network
    # jitter needs that much more on top (the buffer is configurable).
    pb = Playback(PlaybackConfig(delay_s=delay))
    arr = feed_30hz(pb, 60, jitter, np.random.default_rng(4))
    out = play(pb, arr, arr[-1][0] - 0.05, t_from=arr[0][0])
    v = np.array([s.params[13, 1] for _, s in out])
    states = {s.state for _, s in out}
    assert states == {"playing"}
    steps = np.diff(v)
    assert (steps >= -1e-12).all(), "playback went backwards"
    # The ramp rises 1/60 per 30 Hz frame, so 1/120 per display tick: with one
    # frame of buffer every tick is interpolated, with no holds and no catch-up jumps.
    assert steps.max() <= 1.2 / 120
    assert steps[5:].min() >= 0.8 / 120


def test_without_a_buffer_a_guess_bridges_the_jitter_where_holding_jumps():
    # No buffer: every tick is past the newest frame. Holding it shows as holds and
    # catch-up jumps; extrapolating (with its error fading out) keeps the ramp moving.
    arr = feed_30hz(None, 60, 0.012, np.random.default_rng(4))
    held = Playback(PlaybackConfig(delay_s=0.0, extrapolate_s=0.0))
    steps = np.diff([s.params[13, 1] for _, s in play(held, arr, arr[-1][0] - 0.05)])
    assert steps.max() > 1.5 / 120 and steps[5:].min() < 0.5 / 120
    guessed = Playback(PlaybackConfig(delay_s=0.0))
    out = play(guessed, arr, arr[-1][0] - 0.05)
    steps = np.diff([s.params[13, 1] for _, s in out])
    assert (steps >= -1e-12).all()
    assert 0.3 / 120 < steps[5:].min() and steps[5:].max() < 1.5 / 120
    assert any(s.extrapolated for _, s in out)


def test_hold_with_indicator_then_ease_to_neutral():
    cfg = PlaybackConfig(delay_s=1 / 30, stall_s=0.25, hold_s=1.0, ease_s=1.0)
    pb = Playback(cfg)
    for i in range(30):
        pb.push(i, round((i / 30) * 1e6), jaw(0.8), i / 30 + 0.01)
    last = 29 / 30 + 0.01
    s = pb.sample(last + 0.1)
    assert s.state == "playing" and s.params[13, 1] == pytest.approx(0.8)
    s = pb.sample(last + 0.5)
    assert s.state == "holding" and s.params[13, 1] == pytest.approx(0.8)
    s = pb.sample(last + 0.25 + 1.0 + 0.5)
    assert s.state == "easing" and 0.0 < s.params[13, 1] < 0.8
    mid = s.params[13, 1]
    s = pb.sample(last + 0.25 + 1.0 + 0.75)
    assert s.params[13, 1] < mid
    s = pb.sample(last + 5)
    assert s.state == "neutral" and s.params[13, 1] == pytest.approx(0.0)
    # Frames resume: the face blends back rather than jumping.
    t = last + 6
    pb.push(100, round((100 / 30) * 1e6 + 1e6 * 3), jaw(0.8), t)
    first = pb.sample(t + 0.02).params[13, 1]
    assert 0.0 <= first < 0.8
    assert pb.sample(t + 0.5).params[13, 1] == pytest.approx(0.8)


def test_missing_markers_keep_their_last_value():
    pb = Playback()
    pb.push(0, 0, jaw(0.5), 0.0)
    p = jaw(0.9)
    p[13] = np.nan
    pb.push(1, 33_333, p, 0.033)
    s = pb.sample(1.0)
    assert s.params[13, 1] == pytest.approx(0.5)
    assert s.params[10, 1] == pytest.approx(0.18)
    assert np.isnan(s.params[[0, 1, 8, 9]]).all()


def test_waiting_until_first_frame_shows_neutral():
    s = Playback().sample(3.0)
    assert s.state == "waiting"
    np.testing.assert_array_equal(np.nan_to_num(s.params), 0)


def frame_bytes(seq, epoch=0, amount=0.5, t0=1_000_000):
    return protocol.encode(protocol.FramePacket.from_params(seq, t0 + seq * 33_333, epoch, jaw(amount)))


def test_decoder_drops_stale_duplicate_and_reordered_frames(tmp_path):
    d = Decoder()
    got = []
    d.sinks.append(lambda f, cal: got.append(f.index))
    d.feed(protocol.encode(calibration()), 0.0)
    for seq in [0, 1, 2, 2, 5, 3, 4, 6, 1, 7]:
        d.feed(frame_bytes(seq), 0.0)
    assert got == [0, 1, 2, 5, 6, 7]
    assert d.dropped.get("replay", 0) + d.dropped.get("stale", 0) == 4
    assert d.receiver.lost == 2


def test_frames_of_a_new_epoch_wait_for_their_calibration():
    d = Decoder()
    got = []
    d.sinks.append(lambda f, cal: got.append((f.index, cal.epoch)))
    d.feed(protocol.encode(calibration(0)), 0.0)
    d.feed(frame_bytes(0, epoch=0), 0.0)
    d.feed(frame_bytes(1, epoch=1), 0.1)
    d.feed(frame_bytes(2, epoch=1), 0.2)
    assert got == [(0, 0)] and d.pending == 2 and d.waiting_since == 0.1
    d.feed(protocol.encode(calibration(1)), 0.3)
    assert got == [(0, 0), (1, 1), (2, 1)] and d.pending == 0
    d.feed(frame_bytes(3, epoch=1), 0.4)
    assert got[-1] == (3, 1)


def test_frames_before_any_calibration_wait_and_keep_their_full_capture_time():
    base = 1_797_000_000_000_000
    d = Decoder()
    got = []
    d.sinks.append(lambda f, cal: got.append((f.index, f.t_us)))
    d.feed(protocol.encode(protocol.FramePacket.from_params(0, (base + 40_000) % 2**32, 0, jaw(0.2))), 0.0)
    assert got == []
    d.feed(protocol.encode(calibration(t0=base)), 0.1)
    d.feed(protocol.encode(protocol.FramePacket.from_params(1, (base + 73_333) % 2**32, 0, jaw(0.2))), 0.2)
    assert got == [(0, base + 40_000), (1, base + 73_333)]


def test_malformed_packets_are_counted_not_raised():
    d = Decoder()
    d.feed(b"\xfc\x01\x01garbage", 0.0)
    d.feed(b"hello", 0.0)
    d.feed(b"\xfc\x01\x02\x00", 0.0)
    assert sum(d.dropped.values()) == 3 and d.applied == 0


def test_jsonl_dump_lines(tmp_path):
    path = tmp_path / "d.jsonl"
    d = Decoder()
    with open(path, "w") as f:
        d.sinks.append(JsonlDump(f))
        d.feed(protocol.encode(calibration()), 0.0)
        d.feed(frame_bytes(0, amount=0.5), 0.0)
        import json

        line = json.loads(path.read_text().splitlines()[0])  # flushed already
    assert line["seq"] == 0 and line["t_us"] == 1_000_000
    assert line["params"][13] == [0.0, 64 / 127] and line["params"][0] is None


def test_head_pose_is_interpolated_and_eased_with_the_expression():
    from animation_client.playback.timeline import pose_rows

    pb = Playback(PlaybackConfig(delay_s=0.0, stall_s=0.25, hold_s=0.5, ease_s=0.5))
    pb.push(0, 0, neutral_params(), 0.0, pose_rows(0.0, 1.0, 0.0, 0.0))
    pb.push(1, 100_000, neutral_params(), 0.0, pose_rows(10.0, 1.1, 0.2, -0.1, 20.0, -8.0))
    s = pb.sample(0.05)  # halfway between the two captures
    np.testing.assert_allclose(s.pose, [[5.0, 0.05], [0.1, -0.05], [10.0, -4.0]], atol=1e-9)
    pb.push(2, 133_333, neutral_params(), 0.1)  # no pose: the last one holds
    assert pb.sample(0.2).pose[0, 0] == pytest.approx(10.0)
    assert np.abs(pb.sample(3.0).pose).max() == pytest.approx(0.0)  # eased to no motion


def test_head_pose_rolls_shifts_and_scales_about_the_pivot():
    from animation_client.faces.head import HeadGeometry, Pose

    geo = HeadGeometry((100, 100), (50, 60), (100, 100), 40)
    f = Pose.from_rows(np.array([[90.0, 0.0], [0.5, 0.0], [0.0, 0.0]]))
    np.testing.assert_allclose(geo.apply(np.array([[110.0, 100.0]]), f), [[120.0, 110.0]], atol=1e-9)
    g = Pose.from_rows(np.array([[0.0, 1.0], [0.0, 0.0]]))  # two rows: no turn
    np.testing.assert_allclose(geo.apply(np.array([[110.0, 90.0]]), g), [[120.0, 80.0]])
    assert geo.apply(np.ones((3, 2)), Pose.from_rows(None)).sum() == 6


def test_a_display_that_cannot_keep_up_drops_display_frames_never_stream_frames():
    """Display ticks far slower than the stream (a software rasteriser on a busy PC): every
    stream frame still reaches the sinks, in order, and each tick shows the newest state."""
    from animation_client.input.events import Packet
    from animation_client.input.source import QuietSource
    from animation_client.playback.player import Player

    class Source(QuietSource):
        live = True

        def __init__(self):
            self.pending = [Packet(protocol.encode(calibration(t0=1_000_000)))]

        def add(self, i):
            f = protocol.FramePacket.from_params(i, 1_000_000 + i * 16_667, 0, ramp(i))
            self.pending.append(Packet(protocol.encode(f)))

        def poll(self, now):
            out, self.pending = self.pending, []
            return out

        def close(self):
            pass

    src = Source()
    seen = []
    decoder = Decoder()
    decoder.sinks.append(lambda f, cal: seen.append(f.index))
    player = Player(src, decoder, Playback(PlaybackConfig(delay_s=0.0)), warn=lambda m: None)
    shown = []
    for tick in range(30):  # 10 display frames a second, 60 stream frames a second
        for i in range(tick * 6, tick * 6 + 6):
            src.add(i)
        shown.append(player.tick(tick / 10 + 0.1).index)
    assert seen == list(range(180))  # every stream frame applied, none skipped
    assert shown[-1] >= 170 and shown == sorted(shown)  # the display shows the newest


def test_an_output_that_raises_costs_it_the_frame_never_the_client(caplog):
    # an output's bug (e.g. a math domain error in an encoder) used to escape the decoder
    # and end the client with a traceback
    d = Decoder()
    got = []

    def broken(f, cal):
        raise ValueError("math domain error")

    d.sinks.append(broken)
    d.sinks.append(lambda f, cal: got.append(f.index))
    d.feed(protocol.encode(calibration()), 0.0)
    for seq in range(3):
        d.feed(frame_bytes(seq), 0.0)
    assert got == [0, 1, 2] and d.sink_errors == 3 and d.fatal is None
    assert "an output failed on frame 0" in caplog.text and caplog.text.count("output failed") == 1


def _play_with_forgeries(ahead_s: float, every: int = 15, seconds: float = 6.0):
    """Genuine frames at 30 fps (jaw 0.2) and, every ``every`` frames, one forged frame taking
    the next index with a capture time ``ahead_s`` ahead (jaw 0.9), as an attacker spoofing
    the daemon's address without a key can send. Returns the share of 60 Hz display ticks
    that play the stream and the share that show the forged face."""
    d = Decoder()
    pb = Playback()
    d.feed(protocol.encode(calibration()), 0.0)
    seq, t_us, now = 0, 1_000_000, 0.0
    ticks = playing = forged = 0
    n = int(seconds * 30)
    for k in range(n):
        now = k / 30
        frames = []
        if k % every == every - 1:
            fake = protocol.FramePacket.from_params(seq & 0xFFFF, t_us + int(ahead_s * 1e6), 0, jaw(0.9))
            frames += d.feed(protocol.encode(fake), now, datagram=True)
        real = protocol.FramePacket.from_params(seq & 0xFFFF, t_us, 0, jaw(0.2))
        frames += d.feed(protocol.encode(real), now + 0.001, datagram=True)
        for f in frames:
            pb.push(f.index, f.t_us, f.packet.params_array(), now + 0.001)
        seq += 1
        t_us += 33_333
        for tick in (now + 0.004, now + 0.021):
            if tick < 1.0:
                continue  # the buffer settles in the first second
            s = pb.sample(tick)
            ticks += 1
            playing += s.state == "playing"
            forged += s.params[13, 1] > 0.6 * jaw(0.9)[13, 1]
    return playing / ticks, forged / ticks, d, pb


@pytest.mark.parametrize("ahead_s", [0.3, 1.0, 1.9])
def test_a_forged_frame_timed_ahead_neither_hides_the_genuine_frames_nor_shows_itself(ahead_s):
    # Before: the forged frame was accepted, genuine frames after it looked older and were
    # dropped, playback held (13 % of ticks playing at 1.9 s ahead) and the forged face was
    # what the viewer saw (91 %). Now its capture time is held as implausible, never confirmed.
    playing, forged, d, pb = _play_with_forgeries(ahead_s)
    assert playing > 0.97 and forged == 0.0
    assert d.dropped.get("time_jump", 0) + pb.ahead >= 10  # the receiver's or the playback's


def test_a_sender_whose_clock_steps_ahead_is_followed_after_two_frames():
    pb = Playback()
    for i in range(30):
        pb.push(i, 1_000_000 + i * 33_333, jaw(0.2), i / 30 + 0.01)
    t0 = 1_000_000 + 30 * 33_333 + 5_000_000  # the sender's clock stepped 5 s ahead
    for j in range(5):
        pb.push(30 + j, t0 + j * 33_333, jaw(0.7), (30 + j) / 30 + 0.01)
    assert pb.ahead == 2 and pb.resyncs == 1
    assert pb.sample(36 / 30 + 0.2).params[13, 1] == pytest.approx(jaw(0.7)[13, 1])
    pb.push(35, t0 - 10_000_000, jaw(0.1), 35 / 30 + 0.02)  # one frame 10 s back: held, no restart
    assert pb.ahead == 3 and pb.resyncs == 1


def test_a_genuine_pause_in_capture_times_costs_two_frames():
    from protocol import FrameReceiver

    r = FrameReceiver()
    r.set_calibration(calibration())
    got = []
    t = 1_000_000
    for i in range(40):
        if i == 20:
            t += 3_000_000  # the daemon lost the face for 3 s: one index, 3 s later
        try:
            got.append(r.receive(protocol.encode(protocol.FramePacket.from_params(i, t, 0, jaw(0.2)))).index)
        except protocol.ImplausibleTime as e:
            assert e.reason == "time_jump"
        t += 33_333
    assert got == list(range(20)) + list(range(22, 40))


@pytest.mark.parametrize("first_seq", [30_000, 200, 40_000])
def test_a_corrupt_first_frame_of_a_stream_file_costs_that_frame_only(first_seq):
    # Before: with no WELCOME to anchor it, a first frame whose sequence number was
    # corrupt set the window: every frame up to it was "stale" (30,000 frames, 17 minutes
    # of a 30 fps file, at seq 30000). Now the frames after it, agreeing among themselves,
    # start the stream.
    from protocol import FrameReceiver

    r = FrameReceiver()
    r.set_calibration(calibration())
    got = []
    frames = [(first_seq, 1_000_000)] + [(i, 1_000_000 + i * 33_333) for i in range(1, 200)]
    for seq, t in frames:
        try:
            got.append(
                r.receive(protocol.encode(protocol.FramePacket.from_params(seq, t, 0, jaw(0.2)))).packet.seq
            )
        except protocol.ProtocolError:
            pass
    assert got[-1] == 199 and len(got) >= 196, (len(got), got[:6])
