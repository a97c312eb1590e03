"""Reading a pre-shared key file: the one loader of every command that takes ``--psk-file``.

The daemon, the client, the room publisher and viewer and ``web-link`` all read
key files here, so they accept and refuse the same files; what makes a file's
bytes a key is protocol.auth.key_from_file (the protocol reads no files).
"""

from __future__ import annotations

import os

from protocol.auth import KEYGEN_HINT, MAX_KEY_FILE, KeyFileError, key_from_file

__all__ = ["KeyFileError", "load_psk"]


def load_psk(path: str | os.PathLike[str]) -> bytes:
    """The pre-shared key in a key file: its bytes without a trailing newline.

    Reads at most :data:`protocol.auth.MAX_KEY_FILE` + 1 bytes: ``/dev/zero`` or a
    video given by mistake must not hang the program or fill its memory.

    Raises
    ------
    KeyFileError
        A one-line message naming the file and what to do: the file is missing or
        unreadable, larger than MAX_KEY_FILE bytes, empty or only whitespace.
    """
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_KEY_FILE + 1)
    except OSError as e:
        raise KeyFileError(
            f"PSK file {path}: cannot read it ({e.strerror or e}); create it with e.g. `{KEYGEN_HINT}`"
        ) from None
    return key_from_file(path, data)
