"""``tracker-server recalibrate HOST:PORT`` against a real daemon on loopback (the stand-in tracker)."""

from __future__ import annotations

import asyncio
import socket

import pytest
from daemon_support import TestClient, make_daemon

import protocol
from tracker_server import cli


async def recalibrate(*args) -> int:
    # The command runs its own event loop: off this one, which serves the daemon.
    return await asyncio.to_thread(cli.main, ["recalibrate", *map(str, args)])


def one_line_error(capsys, *words) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for w in words:
        assert w in err, err
    return err


@pytest.mark.asyncio
async def test_recalibrate_gives_every_client_a_new_epoch_after_the_countdown(tmp_path, capsys):
    psk = b"a key of thirty-two bytes or so.."
    key = tmp_path / "key"
    key.write_bytes(psk + b"\n")
    d = make_daemon(psk=psk, recalibrate_countdown_s=0.3)
    await d.start()
    try:
        other = await TestClient(psk).connect(d.tcp_address)
        assert isinstance(await other.handshake(), protocol.Welcome)
        assert (await other.expect(protocol.CalibrationPacket)).epoch == 0
        await other.subscribe()
        await other.wait_frames(5)
        assert await recalibrate(d.tcp_address[0] + f":{d.port}", "--psk-file", key, "--timeout", 5) == 0
        out = capsys.readouterr().out
        assert out == "recalibrating: hold a relaxed face (0.3 s) ... recalibrated: epoch 1\n"
        # The other client got the new calibration too, and frames of it follow.
        assert (await other.expect(protocol.CalibrationPacket)).epoch == 1
        n = len(other.frames)
        await other.wait_frames(n + 5)
        assert other.frames[-1].packet.epoch == 1 and other.frames[-1].calibrated
        # Asked again at once: the daemon ignores it (one recalibration per 2 s) and says so.
        assert await recalibrate(f"127.0.0.1:{d.port}", "--psk-file", key, "--timeout", 5) == 2
        one_line_error(capsys, "busy", "try again in")
        assert d.counters["recalibrate_ignored"] == 1
        await other.close()
    finally:
        await d.close()


@pytest.mark.asyncio
async def test_a_wrong_key_is_one_line(tmp_path, capsys):
    key = tmp_path / "key"
    key.write_text("not the daemon's key\n")
    d = make_daemon(psk=b"the daemon's own key, quite long")
    await d.start()
    try:
        assert await recalibrate(f"127.0.0.1:{d.port}", "--psk-file", key, "--timeout", 3) == 2
        one_line_error(capsys, "key")
        assert d.source.recalibration_state == "idle" and d.source.calibration.epoch == 0
    finally:
        await d.close()


@pytest.mark.asyncio
async def test_nothing_listening_is_one_line(capsys):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens there now
    assert await recalibrate(f"127.0.0.1:{port}") == 2
    one_line_error(capsys, "connection refused", "tracker-server serve")


@pytest.mark.asyncio
async def test_a_silent_peer_times_out_in_one_line(capsys):
    async def silent(reader, writer):
        await reader.read()  # accepts, never answers
        writer.close()

    server = await asyncio.start_server(silent, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    try:
        assert await recalibrate(f"127.0.0.1:{port}", "--timeout", 0.4) == 2
        one_line_error(capsys, "0.4 s")
    finally:
        server.close()


@pytest.mark.asyncio
@pytest.mark.parametrize(
    "args, words",
    [
        (["7370"], "HOST:PORT"),
        (["127.0.0.1:99999"], "1..65535"),
        (["127.0.0.1:7370", "--timeout", "nan"], "--timeout"),
        (["127.0.0.1:7370", "--psk-file", "/nonexistent/key"], "/nonexistent/key"),
    ],
)
async def test_bad_arguments_are_one_line(args, words, capsys):
    assert await recalibrate(*args) == 2
    one_line_error(capsys, words)


def test_a_calibration_made_during_the_countdown_is_not_the_answer():
    from tracker_server.cli.recalibrate import Watch

    def status(epoch, state):
        return {"epoch": epoch, "recalibration": {"state": state, "countdown_s": 3.0, "retry_in_s": 2.0}}

    w = Watch()
    w.asked_at = 0.0  # an uncalibrated daemon: no calibration pushed on connecting
    w.on_status(status(-1, "counting down"), 0.01)
    assert w.countdown_s == 3.0 and w.new_epoch is None
    w.calibration(0)  # a face came into view during the countdown
    w.on_status(status(0, "counting down"), 1.0)
    assert w.new_epoch is None and not w.busy
    w.on_status(status(0, "calibrating"), 3.1)
    w.calibration(1)  # the one asked for
    assert w.new_epoch == 1


@pytest.mark.asyncio
async def test_a_stream_of_requests_joins_the_countdown_instead_of_restarting_it(
    tmp_path, capsys, monkeypatch
):
    """Requests allowed every 0.5 s against a 1.5 s countdown: before, each one honoured
    restarted the countdown, so a client asking every 0.3 s held calibration back for ever
    and the performer's own ``recalibrate`` timed out; now they join the running countdown,
    which ends on time, and the performer gets its epoch."""
    from tracker_server.daemon import source_loop

    monkeypatch.setattr(source_loop, "RECALIBRATE_INTERVAL_S", 0.5)
    psk = b"a key of thirty-two bytes or so.."
    key = tmp_path / "key"
    key.write_bytes(psk + b"\n")
    d = make_daemon(psk=psk, recalibrate_countdown_s=1.5)
    await d.start()
    pest = await TestClient(psk).connect(d.tcp_address)
    stop = asyncio.Event()

    async def pester():
        while not stop.is_set():
            pest.send(protocol.Recalibrate())
            await asyncio.sleep(0.3)

    try:
        assert isinstance(await pest.handshake(), protocol.Welcome)
        task = asyncio.create_task(pester())
        await asyncio.sleep(0.4)
        t0 = asyncio.get_running_loop().time()
        rc = await recalibrate(f"127.0.0.1:{d.port}", "--psk-file", key, "--timeout", 4)
        took = asyncio.get_running_loop().time() - t0
        stop.set()
        await task
        assert rc == 0, capsys.readouterr()
        assert took < 2.5  # one countdown, not one per request
        assert d.source.calibration.epoch == 1
    finally:
        stop.set()
        await pest.close()
        await d.close()
