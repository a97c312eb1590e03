"""One pre-shared-key loader: the daemon and the client accept and refuse the same key files."""

from __future__ import annotations

import subprocess
import sys

import pytest
from client_support import ROOT, closed_port

from facecast_common.errors import UserError
from facecast_common.key_files import load_psk
from protocol.auth import MAX_KEY_FILE, KeyFileError


def bad_key_files(tmp_path):
    """(name, path, words the error must say) for every kind of unusable key file."""
    files = {"empty": b"", "newline": b"\n", "whitespace": b" \t \r\n", "large": b"k" * (MAX_KEY_FILE + 1)}
    out = []
    for name, data in files.items():
        p = tmp_path / f"{name}.key"
        p.write_bytes(data)
        out.append((name, p, "not a key file" if name == "large" else "is empty"))
    out.append(("missing", tmp_path / "missing.key", "cannot read it"))
    out.append(("directory", tmp_path, "cannot read it"))
    return out


def test_the_loader_keeps_the_key_and_drops_only_the_trailing_newline(tmp_path):
    p = tmp_path / "key"
    p.write_bytes(b" a shared secret \r\n")
    assert load_psk(p) == b" a shared secret "
    p.write_bytes(b"\x00\xffbinary key")
    assert load_psk(str(p)) == b"\x00\xffbinary key"


def test_the_loader_refuses_bad_key_files_naming_the_file(tmp_path):
    for name, path, words in bad_key_files(tmp_path):
        with pytest.raises(KeyFileError) as e:
            load_psk(path)
        msg = str(e.value)
        assert isinstance(e.value, UserError) and "\n" not in msg, name
        assert str(path) in msg and words in msg and "e.g." in msg, (name, msg)


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=120
    )


def test_daemon_and_client_refuse_the_same_bad_key_files_in_one_line(tmp_path):
    port = closed_port()
    for name, path, words in bad_key_files(tmp_path):
        daemon = run(
            "tracker_server",
            "serve",
            "--source",
            "synthetic:calm",
            "--listen",
            "127.0.0.1:0",
            "--psk-file",
            str(path),
        )
        client = run(
            "animation_client", "--connect", f"127.0.0.1:{port}", "--no-window", "--psk-file", str(path)
        )
        said = []
        for r in (daemon, client):
            lines = r.stderr.strip().splitlines()
            assert r.returncode == 2 and len(lines) == 1, (name, r.returncode, r.stderr)
            assert str(path) in lines[0] and words in lines[0], (name, lines)
            said.append(lines[0].split("error: ", 1)[1])
        assert said[0] == said[1], said  # the same words from both commands
