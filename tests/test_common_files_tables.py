"""facecast_common: the bounded file reader and the TOML table checker every settings file uses."""

from __future__ import annotations

import os

import pytest

from facecast_common.errors import ConfigError, UserError
from facecast_common.files import UserFile
from facecast_common.tables import check_keys, check_table

SMALL = UserFile("key file", 16, "give a file of a few bytes")


def test_reader_names_the_file_the_problem_and_the_fix(tmp_path):
    good = tmp_path / "k"
    good.write_bytes(b"0123456789abcdef")
    assert SMALL.read_bytes(good) == b"0123456789abcdef" and SMALL.read_text(good) == "0123456789abcdef"
    cases = [
        (tmp_path / "none", "it does not exist; give a file"),
        (tmp_path, "it is a directory; give a file"),
        (tmp_path / "big", "larger than 16 bytes, too large for a key file; give"),
        (tmp_path / "bin", "not UTF-8"),
    ]
    (tmp_path / "big").write_bytes(b"x" * 17)
    (tmp_path / "bin").write_bytes(b"\xff\xfe")
    for path, why in cases:
        with pytest.raises(UserError) as e:
            SMALL.read_text(path)
        msg = str(e.value)
        assert msg.startswith(f"cannot read key file {path}: ") and why in msg and "\n" not in msg


def test_reader_is_bounded_on_endless_devices_and_raises_the_callers_error():
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero here")
    with pytest.raises(ConfigError, match="larger than 16 bytes"):
        UserFile("config file", 16, error=ConfigError).read_bytes("/dev/zero")


def test_unreadable_file_gives_the_system_reason(tmp_path):
    f = tmp_path / "locked"
    f.write_bytes(b"x")
    f.chmod(0)
    try:
        if os.access(f, os.R_OK):
            pytest.skip("running as a user who can read any file")
        with pytest.raises(UserError, match="Permission denied"):
            SMALL.read_bytes(f)
    finally:
        f.chmod(0o600)


def test_table_checker_names_file_and_dotted_key():
    schema = {"full": float, "enabled": bool, "name": str, "count": int}
    assert check_table({"full": 1, "enabled": True}, schema, "m.toml", "shapes.jawOpen") == {
        "full": 1.0,
        "enabled": True,
    }
    for table, msg in [
        ({"gain": 2}, "m.toml: unknown key shapes.jawOpen.gain; expected one of full, enabled, name, count"),
        ({"full": "big"}, "m.toml: shapes.jawOpen.full must be a number, got 'big'"),
        ({"full": float("nan")}, "shapes.jawOpen.full must be a number, got nan"),
        ({"full": 10**400}, "shapes.jawOpen.full must be a number"),
        ({"enabled": 1}, "shapes.jawOpen.enabled must be a bool (true or false), got 1"),
        ({"count": True}, "shapes.jawOpen.count must be an integer, got True"),
        (3, "m.toml: 'shapes.jawOpen' must be a table with keys full, enabled"),
    ]:
        with pytest.raises(ConfigError) as e:
            check_table(table, schema, "m.toml", "shapes.jawOpen")
        assert msg in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ConfigError, match=r"^unknown key vts.port; expected \[vts.parameters.ID\]"):
        check_keys({"port": 1}, ["parameters"], None, "vts", expected="expected [vts.parameters.ID] tables")
    with pytest.raises(ConfigError, match=r"unknown key x.'a b'"):
        check_keys({"a b": 1}, ["c"], "f.toml", "x")
