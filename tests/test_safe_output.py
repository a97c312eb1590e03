"""Output files: regular files by rename, special files in place, links followed, owner-only
recordings, and a full disk as a one-line error."""

from __future__ import annotations

import os
import stat
import threading

import pytest
from client_support import jaw, neutral_params, run_client, write_stream

from facecast_common.safe_output import PendingOutput, check_distinct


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
    stale = tmp_path / ".run.partial.stream"  # a left-over of the old fixed temporary name
    stale.write_bytes(b"stale temp")
    p = PendingOutput(out, private=True)
    assert p.temp.parent.parent == tmp_path and p.temp.parent.name.startswith(".run.stream.")
    _write(p, b"new")
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o600 and out.read_bytes() == b"new"
    assert stale.read_bytes() == b"stale temp"  # neither used nor removed
    assert sorted(os.listdir(tmp_path)) == [".run.partial.stream", "run.stream"]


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


# ---------------------------------------------------------------- another local user in a shared folder

ATTACKER = 4242  # a uid that is neither this user nor root


def _as_attacker(path) -> None:
    os.lchown(path, ATTACKER, ATTACKER)


def _writers(tmp_path):
    """(name, the output path, the temporary names the code used before, write it)."""
    import numpy as np

    from animation_client.faces.points import Conformation, save_points
    from animation_client.faces.texture import POINTS, SIZE
    from interop.vtube_studio import save_token
    from tracker_server.capture.recorder import VideoRecorder
    from tracker_server.config import TrackerConfig, save_config

    def video(path):
        rec = VideoRecorder(path, 30)
        for _ in range(3):
            rec.put(np.zeros((48, 64, 3), np.uint8))
        rec.close()

    return [
        (
            "stream",
            "take.stream",
            [".take.partial.stream"],
            lambda p: _write(PendingOutput(p, private=True), b"FC"),
        ),
        ("video", "take.avi", [".take.partial.avi"], video),
        ("config", "tracker.toml", [".tracker.partial.toml"], lambda p: save_config(p, TrackerConfig())),
        (
            "token",
            "vts-token.json",
            [f".vts-token.json.{os.getpid()}.tmp"],
            lambda p: save_token(p, "h:1", "tok"),
        ),
        (
            "points",
            "face_points.json",
            ["face_points.json.tmp"],
            lambda p: save_points(p, Conformation(POINTS.copy(), (SIZE, SIZE))),
        ),
    ]


def _shared_folder(tmp_path):
    """A world-writable sticky folder (like /tmp), and a file of this user's outside it."""
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o1777)
    victim = tmp_path / "victim.txt"
    victim.write_text("the user's own file")
    return shared, victim


needs_root = pytest.mark.skipif(
    os.name != "posix" or os.geteuid() != 0, reason="needs root to act as another user"
)


@needs_root
@pytest.mark.parametrize("kind", ["stream", "video", "config", "token", "points"])
def test_names_planted_by_another_user_in_a_shared_folder_are_never_written_or_reused(tmp_path, kind):
    # Before: every temporary name was fixed (.NAME.partial.EXT, NAME.tmp, .NAME.PID.tmp) and
    # opened without O_EXCL or O_NOFOLLOW: a link planted there made the program overwrite
    # the victim's file, and a file planted there became the output, still the attacker's.
    shared, victim = _shared_folder(tmp_path)
    name, out_name, old_temps, write = next(w for w in _writers(tmp_path) if w[0] == kind)
    out = shared / out_name
    for t in old_temps:
        (shared / t).symlink_to(victim)
        _as_attacker(shared / t)
    write(out)
    assert victim.read_text() == "the user's own file"
    st = os.stat(out)
    assert st.st_uid == os.geteuid() and not stat.S_ISLNK(os.lstat(out).st_mode)
    # a planted regular file instead of a link: not taken over either
    for t in old_temps:
        (shared / t).unlink()
        (shared / t).write_bytes(b"attacker")
        os.chmod(shared / t, 0o666)
        _as_attacker(shared / t)
    write(out)
    st = os.stat(out)
    assert st.st_uid == os.geteuid(), f"{kind}: the output is the attacker's file"
    if kind in ("stream", "video", "token"):
        assert stat.S_IMODE(st.st_mode) == 0o600
    assert all((shared / t).read_bytes() == b"attacker" for t in old_temps)
    leftovers = [n for n in os.listdir(shared) if n.endswith(".partial")]
    assert leftovers == []


@needs_root
@pytest.mark.parametrize("kind", ["stream", "video", "config", "token", "points"])
def test_an_output_name_that_is_another_users_link_or_file_is_refused(tmp_path, kind):
    shared, victim = _shared_folder(tmp_path)
    name, out_name, _, write = next(w for w in _writers(tmp_path) if w[0] == kind)
    out = shared / out_name
    out.symlink_to(victim)
    _as_attacker(out)
    with pytest.raises((ValueError, OSError), match="another user"):
        write(out)
    assert victim.read_text() == "the user's own file" and out.is_symlink()
    out.unlink()
    out.write_text("the attacker's")
    _as_attacker(out)
    with pytest.raises((ValueError, OSError), match="another user"):
        write(out)
    assert out.read_text() == "the attacker's" and os.stat(out).st_uid == ATTACKER


def test_write_atomic_and_a_live_dump_follow_only_this_users_links(tmp_path):
    from facecast_common.safe_output import open_in_place, write_atomic

    real = tmp_path / "real.fap"
    link = tmp_path / "out.fap"
    link.symlink_to(real)
    write_atomic(link, "FAP\n")
    assert link.is_symlink() and real.read_text() == "FAP\n"
    with open_in_place(tmp_path / "dump.jsonl") as f:
        f.write("{}\n")
    assert (tmp_path / "dump.jsonl").read_text() == "{}\n"
    if os.name == "posix" and os.geteuid() == 0:
        _as_attacker(link)
        with pytest.raises(ValueError, match="another user"):
            open_in_place(link)
