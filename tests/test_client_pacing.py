"""Display timing: the display clock's phase follows the stream's frames, its cadence the display."""

from pathlib import Path

import numpy as np
import pytest
from client_support import jaw

from animation_client.playback.pacing import DisplayClock
from animation_client.playback.timeline import Playback, PlaybackConfig

GOLDEN = Path(__file__).parent / "golden"
P = 1 / 60


def play(ready, clock: DisplayClock | None, render=0.010, start=None):
    """Frame starts of a display loop over showable moments ``ready`` (sorted, seconds):
    with ``clock`` told about each frame it picked up, else on a fixed phase. Returns the
    starts and each frame's wait from showable to the start that picked it up."""
    t = clock.next if clock is not None else start
    k, starts, waits = 0, [], []
    while t < ready[-1]:
        starts.append(t)
        while k < len(ready) and ready[k] <= t:
            waits.append(t - ready[k])
            if clock is not None:
                clock.ready(ready[k])
            k += 1
        t = clock.advance(t + render) if clock is not None else t + P
    return np.array(starts), np.array(waits)


def test_recorded_60fps_stream_is_picked_up_soon_after_it_arrives():
    # Arrivals of a 60 fps camera over loopback on this (loaded, 2-core) machine, recorded
    # by scripts/bench_e2e.py --record-arrivals: on a fixed phase a frame waits for the
    # display tick anything up to a period; following the stream it waits a fraction.
    rows = np.loadtxt(GOLDEN / "arrivals_loopback_60fps.csv", delimiter=",", skiprows=1)
    arrival = rows[:, 1]
    assert np.ptp(np.diff(arrival)) > 0.002  # a real, jittery pattern
    fixed_starts, fixed = play(arrival, None, start=arrival[0] - 0.3)
    starts, follow = play(arrival, DisplayClock(P, start=arrival[0] - 0.3))
    assert follow[30:].mean() < 0.5 * fixed[30:].mean()
    # the display's cadence stays: every interval within 10 % of the period
    steps = np.diff(starts)
    assert steps.min() >= 0.9 * P - 1e-9 and steps.max() <= 1.1 * P + 1e-9


@pytest.mark.parametrize("fps", [30.0, 60.0])
def test_phase_locks_just_after_a_steady_stream(fps):
    # A camera at the display rate or half of it, frames arriving 3 ms (+- 0.2 ms) after
    # capture, the first display frame at an unlucky phase: within a few frames every frame
    # is picked up within the slack of its arrival.
    rng = np.random.default_rng(0)
    arrival = 1.0 + np.arange(300) / fps + 0.003 + rng.uniform(-0.0002, 0.0002, 300)
    clock = DisplayClock(P, start=arrival[0] - 0.001)
    _, waits = play(arrival, clock)
    assert waits[:3].max() > 0.010  # it starts badly
    assert waits[20:].max() <= clock.slack_s + 0.0004 + 1e-9


def test_frames_at_every_phase_leave_the_cadence_alone():
    # No phase to lock to (a 157 fps source, or heavy jitter with no buffer): the clock
    # neither drifts nor races, it keeps starting frames a period apart.
    arrival = 1.0 + np.arange(800) / 157.0
    starts, _ = play(arrival, DisplayClock(P, start=1.0))
    steps = np.diff(starts)
    assert steps.min() >= 0.9 * P - 1e-9 and steps.max() <= 1.1 * P + 1e-9
    assert len(starts) == pytest.approx((arrival[-1] - 1.0) / P, abs=3)


def test_an_overrun_starts_the_next_frame_at_once_without_a_burst():
    clock = DisplayClock(P, start=0.0)
    assert clock.advance(0.005) == pytest.approx(P)  # drawn in time: a period later
    assert clock.advance(P + 0.040) == pytest.approx(P + 0.040)  # overran: at once
    assert clock.advance(P + 0.045) == pytest.approx(2 * P + 0.040)  # then the period again


def test_held_frames_are_ready_when_the_buffer_releases_them_not_on_arrival():
    # Player.ready: a frame straight off the socket is ready when it arrives on loopback
    # (no buffer), but behind a fixed 50 ms buffer only when the play clock reaches it,
    # less the time a display frame takes to draw.
    from client_support import calibration

    import protocol
    from animation_client.input.events import Packet
    from animation_client.input.source import QuietSource
    from animation_client.playback.decoder import Decoder
    from animation_client.playback.player import Player

    def ready_times(delay_s, stamped):
        mono = 20_000_000_000

        class Source(QuietSource):
            live = True
            events = [Packet(protocol.encode(calibration(t0=0)))]

            def poll(self, now):
                ev, self.events = self.events, []
                return ev

            def close(self):
                pass

        src = Source()
        player = Player(src, Decoder(), Playback(PlaybackConfig(delay_s=delay_s)), warn=lambda m: None)
        player.mono_ns = lambda: mono
        out = []
        for seq in range(3):
            f = protocol.FramePacket.from_params(seq, seq * 33_333, 0, jaw(0.2))
            # captured at seq/30 s, off the socket 3 ms later, polled 1 ms after that
            src.events.append(Packet(protocol.encode(f), mono - 1_000_000 if stamped else None))
            player.tick(seq * 0.033333 + 0.004, seq * 0.033333 + 0.004 + 0.010)
            out += player.ready
        return out

    arrived = [seq * 0.033333 + 0.003 for seq in range(3)]
    assert ready_times(None, True) == pytest.approx(arrived, abs=1e-6)
    # shown from capture + transit + 50 ms on, drawn from 10 ms before that
    held = ready_times(0.050, True)
    assert held == pytest.approx([a + 0.050 - 0.010 for a in arrived], abs=1e-6)
    assert ready_times(None, False) == []  # a paced reader's frames come on the loop's ticks
