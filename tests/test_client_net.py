"""Network input against a fake daemon on loopback: handshake, auth, ordering, epochs, reconnects."""

import time

from client_support import FakeDaemon, calibration, closed_port, jaw

import protocol
from animation_client.input.network import NetSource
from animation_client.playback.decoder import Decoder
from animation_client.playback.player import Player
from animation_client.playback.timeline import Playback


def frames(seqs, epoch=0, t0=1_000_000):
    return [protocol.FramePacket.from_params(s, t0 + s * 33_333, epoch, jaw(min(s, 60) / 60)) for s in seqs]


def run_until(player, cond, timeout=10.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        player.tick(time.monotonic() - t0)
        if player.fatal or cond():
            return
        time.sleep(0.005)


def make_player(port, psk=None, **kw):
    src = NetSource("127.0.0.1", port, psk=psk, backoff=(0.05, 0.2), **kw)
    dec = Decoder(psk)
    got = []
    dec.sinks.append(lambda f, cal: got.append(f.index))
    return Player(src, dec, Playback(), warn=lambda m: None), got


def test_frames_flow_in_order_and_bad_ones_are_dropped():
    order = [0, 1, 2, 2, 3, 5, 4, 6, 7, 1, 8]
    d = FakeDaemon(lambda session, sid: frames(order))
    player, got = make_player(d.port)
    try:
        run_until(player, lambda: got and got[-1] == 8)
        assert got == [0, 1, 2, 3, 5, 6, 7, 8]
        assert sum(player.decoder.dropped.values()) == 3
        assert player.decoder.receiver.lost == 1
        assert "connected" in player.stats.source_state
        # the stand-in daemon stamps capture times from 1 s after 1970, not the wall clock
        assert player.stats.latency_ms is None
    finally:
        player.close()
        d.close()
    assert any(isinstance(m, protocol.Subscribe) for m in d.received)


def test_authenticated_session_verifies_frame_tags():
    psk = b"correct horse"
    d = FakeDaemon(lambda session, sid: frames(range(10)), psk=psk)
    player, got = make_player(d.port, psk=psk)
    try:
        run_until(player, lambda: len(got) == 10)
        assert got == list(range(10))
    finally:
        player.close()
        d.close()


def test_forged_and_unsigned_frames_are_dropped_in_an_authenticated_session():
    psk = b"correct horse"

    def script(session, sid):
        good = frames(range(6))
        forged = protocol.sign_frame(protocol.derive_frame_key(b"attacker", sid), 3, frames([3])[0])
        unsigned = protocol.encode(frames([4])[0])
        return good[:3] + [forged, unsigned] + good[3:]

    d = FakeDaemon(script, psk=psk)
    player, got = make_player(d.port, psk=psk)
    try:
        run_until(player, lambda: got and got[-1] == 5)
        assert got == list(range(6))  # the forged 3 and unsigned 4 were not applied
        assert player.decoder.dropped == {"bad_tag": 1, "missing_tag": 1}
    finally:
        player.close()
        d.close()


def test_wrong_key_is_fatal_with_a_clear_message():
    d = FakeDaemon(lambda session, sid: frames(range(3)), psk=b"right")
    player, got = make_player(d.port, psk=b"wrong")
    try:
        run_until(player, lambda: False, timeout=5)
        assert player.fatal and "does not match" in player.fatal
    finally:
        player.close()
        d.close()


def test_key_required_but_missing():
    d = FakeDaemon(lambda session, sid: frames(range(3)), psk=b"right")
    player, _ = make_player(d.port)
    try:
        run_until(player, lambda: False, timeout=5)
        assert player.fatal and "--psk-file" in player.fatal
    finally:
        player.close()
        d.close()


def test_unreachable_daemon_is_fatal_unless_waiting():
    port = closed_port()
    player, _ = make_player(port)
    try:
        run_until(player, lambda: False, timeout=5)
        assert player.fatal and f"127.0.0.1:{port}" in player.fatal and "--wait" in player.fatal
    finally:
        player.close()
    player, _ = make_player(port, wait=True)
    try:
        run_until(player, lambda: "reconnecting" in player.stats.source_state, timeout=5)
        assert player.fatal is None and "reconnecting" in player.stats.source_state
    finally:
        player.close()


def test_new_epoch_frames_wait_for_the_calibration_push():
    def script(session, sid):
        return (
            frames(range(5))
            + frames(range(5, 10), epoch=1)
            + [calibration(1, sid)]
            + frames(range(10, 12), epoch=1)
        )

    d = FakeDaemon(script)
    player, got = make_player(d.port)
    cals = []
    player.decoder.sinks.append(lambda f, cal: cals.append(cal.epoch))
    try:
        run_until(player, lambda: len(got) == 12)
        assert got == list(range(12))
        assert cals == [0] * 5 + [1] * 7
    finally:
        player.close()
        d.close()


def test_reconnects_after_the_daemon_drops_the_connection():
    d = FakeDaemon(lambda session, sid: frames(range(5)), close_after_frames=True)
    player, got = make_player(d.port)
    try:
        run_until(player, lambda: len(got) >= 10, timeout=10)
        # Two sessions, each with its own sequence space, both played.
        assert got[:5] == list(range(5)) and got[5:10] == list(range(5))
        assert d.sessions >= 2
    finally:
        player.close()
        d.close()


def test_poll_never_blocks():
    d = FakeDaemon(lambda session, sid: frames(range(200)), interval=0.001)
    player, got = make_player(d.port)
    try:
        worst = 0.0
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2 and len(got) < 200:
            a = time.perf_counter()
            player.tick(time.monotonic() - t0)
            worst = max(worst, time.perf_counter() - a)
            time.sleep(0.002)
        assert len(got) == 200
        assert worst < 0.25  # a blocking read would stall for as long as the stream does
    finally:
        player.close()
        d.close()


def test_datagrams_from_another_port_are_ignored_and_one_far_ahead_does_not_freeze():
    """Unkeyed: a forged datagram from another local port is dropped unread; one that seems
    to come from the daemon's own port (spoofed) but jumps 30,000 ahead is held, not applied."""
    import socket

    def script(session, sid):
        good = frames(range(40))
        jump = protocol.encode(frames([30_010])[0])
        return good[:10] + [jump] + good[10:]

    d = FakeDaemon(script, interval=0.01)
    player, got = make_player(d.port)
    try:
        run_until(player, lambda: len(got) >= 5)
        port = next(m.udp_port for m in d.received if isinstance(m, protocol.Subscribe))
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(protocol.encode(frames([30_000])[0]), ("127.0.0.1", port))
        run_until(player, lambda: got and got[-1] == 39)
        assert got == list(range(40))
        assert player.decoder.dropped == {"jump": 1}
        assert player.source.foreign == 1
    finally:
        player.close()
        d.close()


def test_calibrations_come_only_over_tcp_and_only_of_the_session():
    """Calibrations carry no tag: one arriving as a datagram (spoofed from the daemon's
    port) or one of another session id is refused, and the session's frames go on."""

    def script(session, sid):
        good = frames(range(30))
        spoofed = protocol.encode(calibration(0, sid))  # right session, but over UDP
        return good[:10] + [spoofed] + good[10:]

    other = calibration(0, b"intruder")
    d = FakeDaemon(script, calibrations=lambda session, sid: [calibration(0, sid), other], interval=0.01)
    player, got = make_player(d.port)
    try:
        run_until(player, lambda: got and got[-1] == 29)
        assert got == list(range(30))
        assert player.decoder.dropped == {"calibration_over_udp": 1, "foreign_calibration": 1}
        assert player.decoder.calibration.session_id != b"intruder"
    finally:
        player.close()
        d.close()


def test_a_datagram_flood_beyond_what_the_display_takes_is_dropped_not_queued():
    import queue

    from animation_client.input import network as net_input

    class Owner:
        foreign = overflow = 0
        _q = queue.SimpleQueue()

    owner = Owner()
    udp = net_input._Udp(owner._q.put, "127.0.0.1", 4000, owner)
    for _ in range(net_input.MAX_QUEUED + 500):
        udp.datagram_received(b"\xfc\x02\x01" + bytes(29), ("127.0.0.1", 4000))
    assert owner._q.qsize() == net_input.MAX_QUEUED + 1 and owner.overflow == 499
    udp.datagram_received(b"x", ("127.0.0.1", 4001))
    assert owner.foreign == 1


def test_requests_before_the_handshake_is_done_wait_for_it():
    # The overlay asks for the daemon's state from the first display frame; a request sent
    # between HELLO and AUTH would be refused as unauthenticated and end the session.
    psk = b"correct horse"
    d = FakeDaemon(lambda session, sid: frames(range(6)), psk=psk)
    player, got = make_player(d.port, psk=psk)
    try:
        for _ in range(200):
            player.source.request_status()
            player.source.request_recalibration()
        run_until(player, lambda: got and got[-1] == 5)
        assert player.fatal is None and got == list(range(6))
    finally:
        player.close()
        d.close()
