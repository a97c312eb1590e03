"""Output files: regular files by rename, special files in place, links followed, owner-only
recordings, and a full disk as a one-line error."""

from __future__ import annotations

import os
import stat
import threading

import pytest

from tests.client_support import jaw, neutral_params, run_client, write_stream
from tracker_server.safe_output import PendingOutput, check_distinct


def _write(p: PendingOutput, data: bytes) -> None:
    with p.open("wb") as f:
        f.write(data)
    p.commit()


def test_a_regular_file_is_replaced_only_on_commit(tmp_path):
    out = tmp_path / "out.jsonl"
    out.write_bytes(b"earlier")
    p = PendingOutput(out)
    with p.open("wb") as f:
        f.write(b"new")
    assert out.read_bytes() == b"earlier"
    p.commit()
    assert out.read_bytes() == b"new" and not p.temp.exists()


def test_a_character_device_is_written_in_place_not_replaced(tmp_path):
    dev = tmp_path / "null"
    try:
        os.mknod(dev, stat.S_IFCHR | 0o666, os.makedev(1, 3))  # a private /dev/null
    except (PermissionError, OSError) as e:
        pytest.skip(f"cannot make a device node here: {e}")
    p = PendingOutput(dev)
    assert p.in_place and p.temp == dev
    _write(p, b"x" * 1000)
    p.discard()
    assert stat.S_ISCHR(os.stat(dev).st_mode)
    assert os.listdir(tmp_path) == ["null"]  # no temporary file left beside it


def test_a_fifo_with_a_reader_is_written_in_place(tmp_path):
    fifo = tmp_path / "live.stream"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(open(fifo, "rb").read()), daemon=True)
    reader.start()
    p = PendingOutput(fifo, private=True)
    _write(p, b"FCSTREAM records")
    reader.join(5)
    if reader.is_alive():  # nothing was written into the pipe: release the reader
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
    assert got == [b"FCSTREAM records"]
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)


def test_a_symlink_stays_a_link_and_its_target_gets_the_output(tmp_path):
    real = tmp_path / "real.jsonl"
    real.write_text("old")
    link = tmp_path / "link.jsonl"
    link.symlink_to(real)
    p = PendingOutput(link)
    assert "symbolic link" in p.note and str(real) in p.note
    _write(p, b"new")
    assert link.is_symlink() and real.read_bytes() == b"new"
    dangling = tmp_path / "dangling.jsonl"
    dangling.symlink_to(tmp_path / "made.jsonl")
    _write(PendingOutput(dangling), b"made")
    assert dangling.is_symlink() and (tmp_path / "made.jsonl").read_bytes() == b"made"


def test_private_outputs_are_owner_only_even_over_a_readable_file(tmp_path):
    out = tmp_path / "run.stream"
    out.write_bytes(b"old")
    os.chmod(out, 0o644)
    p = PendingOutput(out, private=True)
    p.temp.write_bytes(b"stale temp")
    os.chmod(p.temp, 0o644)
    _write(p, b"new")
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o600


def test_several_outputs_may_share_a_device_but_not_a_file(tmp_path):
    check_distinct({}, {"--jsonl": os.devnull, "--fap": os.devnull})
    with pytest.raises(ValueError, match="same file"):
        check_distinct({}, {"--jsonl": tmp_path / "a", "--fap": tmp_path / "a"})


def full_device(tmp_path):
    """A private /dev/full (writes fail with ENOSPC): tests never write to the machine's."""
    dev = tmp_path / "full"
    try:
        os.mknod(dev, stat.S_IFCHR | 0o666, os.makedev(1, 7))
    except OSError as e:
        pytest.skip(f"cannot make a device node here: {e}")
    return dev


def test_dump_onto_a_full_disk_is_a_one_line_error(tmp_path):
    full = full_device(tmp_path)
    s = tmp_path / "s.fcs"
    write_stream(s, [(0.3, neutral_params()), (0.3, jaw(0.5))])
    r = run_client("--stream", s, "--no-window", "--fast", "--dump-jsonl", full)
    assert r.returncode == 2, r.stderr
    errors = [x for x in r.stderr.splitlines() if "error" in x]
    assert "Traceback" not in r.stderr and len(errors) == 1, r.stderr
    assert errors[0].startswith("animation-client: error:")
    assert str(full) in errors[0] and "No space left" in errors[0]
    assert stat.S_ISCHR(os.stat(full).st_mode)


def test_a_key_file_that_never_ends_is_refused_not_read_forever(tmp_path):
    from tracker_server.cli import UserError
    from tracker_server.cli import serve as serve_command

    big = tmp_path / "video.avi"
    big.write_bytes(b"\0" * 100_000)
    with pytest.raises(UserError, match="not a key file"):
        serve_command.read_psk(big)
    if os.path.exists("/dev/zero"):
        with pytest.raises(UserError, match="not a key file"):
            serve_command.read_psk(__import__("pathlib").Path("/dev/zero"))
    r = run_client("--connect", "127.0.0.1:9", "--psk-file", "/dev/zero", "--no-window", timeout=60)
    assert r.returncode == 2 and "not a key file" in r.stderr and "Traceback" not in r.stderr
