"""Adaptive jitter buffer: RFC 3550 jitter, playout delay from arrival patterns, bounded
and decaying extrapolation of late frames, correction without a jump."""

from pathlib import Path

import numpy as np
import pytest
from client_support import jaw

from animation_client.playback.jitter import InterarrivalJitter, PlayoutDelay
from animation_client.playback.timeline import Playback, PlaybackConfig, guess_reach

GOLDEN = Path(__file__).parent / "golden"


def arrivals(n, fps=30.0, base=0.004, jitter=lambda rng, i: 0.0, seed=0):
    """(capture s, arrival s) of n frames; transit = base + jitter(rng, i)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps + 10.0
    a = t + base + np.array([jitter(rng, i) for i in range(n)])
    return t, a


def recorded(name):
    """(capture s, arrival s) recorded by scripts/bench_e2e.py --record-arrivals."""
    rows = np.loadtxt(GOLDEN / name, delimiter=",", skiprows=1)
    return rows[:, 0] / 1e6, rows[:, 1]


def run_estimator(t, a, **kw):
    est = PlayoutDelay(**kw)
    delays = []
    for tc, ta in zip(t, a):
        est.update(ta - tc, ta)
        delays.append(est.delay)
    return est, np.array(delays)


def test_rfc3550_jitter_known_answer():
    # J(i) = J(i-1) + (|D(i-1, i)| - J(i-1)) / 16, D the change in transit.
    j = InterarrivalJitter()
    for transit in (0.010, 0.026, 0.010, 0.010):
        j.update(transit)
    j1 = 0.016 / 16
    j2 = j1 + (0.016 - j1) / 16
    j3 = j2 + (0.0 - j2) / 16
    assert j.value == pytest.approx(j3)


def test_rfc3550_jitter_of_uniform_delay_is_its_mean_difference():
    # Transits uniform over 0..50 ms: |D| is triangular with mean 50/3 ms.
    t, a = arrivals(3000, jitter=lambda rng, i: rng.uniform(0, 0.050))
    est, _ = run_estimator(t, a)
    assert est.jitter.value == pytest.approx(0.050 / 3, rel=0.2)


def test_loopback_needs_almost_no_buffer():
    t, a = arrivals(300, jitter=lambda rng, i: abs(rng.normal(0, 0.0004)))
    est, d = run_estimator(t, a)
    assert d.max() < 0.003
    assert est.base == pytest.approx(0.004, abs=1e-4)


def test_delay_grows_under_jitter_and_shrinks_back():
    # 3 s quiet, 4 s of 0-50 ms jitter, 4 s quiet again.
    def jit(rng, i):
        return rng.uniform(0, 0.050) if 90 <= i < 210 else 0.0

    t, a = arrivals(330, jitter=jit)
    est, d = run_estimator(t, a, window_s=2.0, quantile=0.95)
    assert d[80] < 0.002
    assert d[100] > 0.020, "grows within a third of a second of the jitter starting"
    assert 0.040 < d[200] < 0.052, "covers most of 0..50 ms, no more"
    assert d[-1] < 0.002, "back to nothing two seconds after the jitter stopped"


def test_slower_path_moves_the_base_not_the_delay():
    # The path gets 30 ms slower at frame 100 (a route change): after a window the base
    # follows and the buffer is small again.
    t, a = arrivals(250, jitter=lambda rng, i: 0.030 if i >= 100 else 0.0)
    est, d = run_estimator(t, a, window_s=2.0)
    assert est.base == pytest.approx(0.034)
    assert d[-1] < 0.002


def test_fixed_delay_overrides():
    t, a = arrivals(100, jitter=lambda rng, i: rng.uniform(0, 0.050))
    _, d = run_estimator(t, a, fixed_s=0.033)
    assert (d == 0.033).all()


@pytest.mark.parametrize(
    "name, least, most", [("arrivals_loopback.csv", 0.0, 0.010), ("arrivals_impaired.csv", 0.030, 0.060)]
)
def test_recorded_arrival_patterns(name, least, most):
    # Arrivals recorded at the client of a real daemon on this (loaded) machine by
    # scripts/bench_e2e.py --record-arrivals: over loopback, the buffer stays well under a
    # frame; through the impairment relay (20 % loss, 0-50 ms jitter) it grows to cover it.
    t, a = recorded(name)
    transit = a - t
    assert np.ptp(transit) > 0.001  # a real pattern, not a constant
    est, d = run_estimator(t, a)
    assert least <= d[30:].min() and d[30:].max() < most
    # the delay in force at each arrival covers about the share of frames asked for
    covered = np.mean(
        [
            transit[i] - est_base <= d[i] + 1e-9
            for i, est_base in ((i, transit[max(0, i - 60) : i + 1].min()) for i in range(30, len(t)))
        ]
    )
    assert covered >= 0.85


def relay_arrivals(fps, seconds, seed):
    """(capture s, arrival s) through the impairment relay's model: 20 % loss, 0-50 ms
    uniform extra delay, and the frames that were overtaken dropped (as the receiver does)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * fps)
    t = 1.0 + np.arange(n) / fps
    keep = rng.random(n) >= 0.2
    a = t + 0.003 + rng.uniform(0.0, 0.050, n)
    t, a = t[keep], a[keep]
    order = np.argsort(a)
    t, a = t[order], a[order]
    first = t >= np.maximum.accumulate(t)
    return t[first], a[first]


def test_under_relay_jitter_the_hold_waits_for_most_frames_and_guesses_the_rest():
    # 0-50 ms uniform jitter: waiting for 90 % of the frames holds ~43 ms. The default
    # waits for fewer, about as long as a fixed 33 ms buffer, and the frames it no longer
    # waits for are bridged by the bounded guess and its fading correction, so the face
    # moves about as smoothly (the jaw opening and closing twice a second).
    t, a = relay_arrivals(30.0, 20.0, seed=0)

    def play(cfg, lead=0.010):
        pb, k, shown, holds = Playback(cfg), 0, [], []
        for tick in np.arange(a[0], a[-1], 1 / 60):
            while k < len(a) and a[k] <= tick:
                ph = (t[k] - 1.0) % 0.5
                pb.push(
                    k, round(t[k] * 1e6), jaw(0.8 * min(1.0, ph / 0.12, max(0.0, (0.4 - ph) / 0.12))), a[k]
                )
                k += 1
            shown.append(pb.sample(tick + lead).params[13, 1])
            holds.append(pb.delay)
        return np.mean(holds[120:]), np.percentile(np.abs(np.diff(shown[120:])), 99)

    hold, step = play(PlaybackConfig())
    hold90, step90 = play(PlaybackConfig(quantile=0.9))
    assert hold < hold90 - 0.005
    assert hold == pytest.approx(0.033, abs=0.005)
    assert step < 1.2 * step90


def ramp_playback(cfg, n=20, fps=30.0, slope=0.5, t0=1.0, transit=0.005):
    """Frames of a ramp (bottom lip, ``slope`` per second) pushed as they arrive."""
    pb = Playback(cfg)
    for i in range(n):
        t = t0 + i / fps
        pb.push(i, round(t * 1e6), jaw(slope * (t - t0)), t + transit)
    return pb, t0 + (n - 1) / fps + transit


def test_extrapolation_is_bounded_and_decaying():
    cfg = PlaybackConfig(delay_s=0.0)
    pb, last = ramp_playback(cfg)
    ts = last + np.arange(0, 0.3, 1 / 240)
    v = np.array([pb.sample(t).params[13, 1] for t in ts])
    newest = 0.5 * 19 / 30
    guess = v - newest
    rise = np.diff(guess)
    k_span = int(cfg.extrapolate_s * 240)
    # moves on while the frame is late, less every tick ...
    assert guess[1] > 0 and (rise[: k_span - 1] >= 0).all()
    assert (np.diff(rise[: k_span - 1]) <= 1e-12).all() and rise[0] > 1.2 * rise[5] > 0
    # ... never more than tau seconds of the last velocity, nor the last frame's own step ...
    assert guess.max() <= 0.5 * min(cfg.extrapolate_tau_s, 1 / 30) + 1e-9
    assert guess.max() == pytest.approx(0.5 * min(guess_reach(cfg.extrapolate_s, cfg), 1 / 30), rel=0.05)
    # ... and is withdrawn to the newest frame after the extrapolation span (a loss, held)
    assert guess[int(2 * cfg.extrapolate_s * 240) + 1 :] == pytest.approx(0.0, abs=1e-12)


def test_a_late_frame_is_corrected_without_a_jump():
    # The ramp reverses while its frame is late: the guess overshoots; when the frame
    # arrives the face turns back smoothly instead of jumping to it.
    def steps(correct_tau):
        cfg = PlaybackConfig(delay_s=0.0, correct_tau_s=correct_tau)
        pb, last = ramp_playback(cfg, slope=1.2)
        out = []
        t = last
        for _ in range(12):  # 50 ms of 240 Hz ticks with the frame late
            out.append(pb.sample(t).params[13, 1])
            t += 1 / 240
        back = 1.2 * 19 / 30 - 0.1  # where the performer really went
        pb.push(20, round((1.0 + 20 / 30) * 1e6), jaw(back), t)
        for _ in range(48):
            out.append(pb.sample(t).params[13, 1])
            t += 1 / 240
        return np.abs(np.diff(out)), out[-1], back

    smooth, end, back = steps(0.05)
    jumpy, _, _ = steps(0.0)
    assert jumpy.max() > 0.1  # showing the frame at once jumps
    assert smooth.max() < 0.35 * jumpy.max()
    assert end == pytest.approx(back, abs=0.02)  # and the correction has faded out


def test_adaptive_buffer_on_loopback_shows_the_newest_frame():
    # 30 Hz frames arriving 4 ms (+/- 0.4 ms) after capture, 60 Hz display: every tick
    # shows the newest frame that has arrived, never an older one.
    rng = np.random.default_rng(1)
    pb = Playback()
    frames = [(10 + i / 30, 10 + i / 30 + 0.004 + abs(rng.normal(0, 0.0004))) for i in range(120)]
    k, newest, behind = 0, -1, []
    for tick in np.arange(10.0, 14.0, 1 / 60):
        while k < len(frames) and frames[k][1] <= tick:
            pb.push(k, round(frames[k][0] * 1e6), jaw(0.3), frames[k][1])
            newest = k
            k += 1
        s = pb.sample(tick)
        if newest >= 30:
            behind.append(newest - s.index)
    assert pb.delay < 0.003
    assert max(behind) == 0


def test_player_places_frames_at_their_socket_arrival_not_the_poll():
    # Two frames polled together at a display tick: their arrival stamps, not the tick,
    # are what the playback measures (else the tick rate would look like network jitter).
    from client_support import calibration

    import protocol
    from animation_client.input.events import Packet
    from animation_client.input.source import QuietSource
    from animation_client.playback.decoder import Decoder
    from animation_client.playback.player import Player

    mono = [10_000_000_000]

    class Source(QuietSource):
        live = True
        events = [Packet(protocol.encode(calibration(t0=0)))]
        for seq, ns in ((0, 9_970_000_000), (1, 9_995_000_000)):
            f = protocol.FramePacket.from_params(seq, seq * 25_000, 0, jaw(0.2))
            events.append(Packet(protocol.encode(f), ns))

        def poll(self, now):
            ev, self.events = self.events, []
            return ev

        def close(self):
            pass

    got = []
    player = Player(Source(), Decoder(), Playback(), warn=lambda m: None, mono_ns=lambda: mono[0])
    player.decoder.sinks.append(lambda f, cal: got.append(f.arrival))
    player.tick(50.0)
    assert got == pytest.approx([49.970, 49.995])
    # same transit for both: no jitter, no buffer beyond the margin
    assert player.playback.jitter == pytest.approx(0.0, abs=1e-9)
