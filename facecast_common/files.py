"""Reading a file a user named, with a size bound and a one-line error for every way it fails.

A settings file, a points file or a key file is a few hundred bytes; the user may still
give ``/dev/zero``, a video, a folder or a misspelt path by mistake. :class:`UserFile`
describes one kind of such file (its name in messages, the most bytes it may have, what
to do instead) and reads it without ever holding more than that bound in memory::

    CONFIG = UserFile("config file", 1 << 20, "give the path of a TOML file")
    text = CONFIG.read_text("tracker.toml")   # ConfigError, UserError or the error given

Every message has the form ``cannot read NOUN PATH: WHY[; FIX]``, so the user sees which
file, what was wrong with it and what to do.
"""

from __future__ import annotations

import errno
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from facecast_common.errors import UserError


def _why(e: OSError) -> str:
    # strerror is the readable part ("Permission denied"); some OSErrors have none.
    return (e.strerror or str(e) or type(e).__name__)[:120]


@dataclass(frozen=True)
class UserFile:
    """One kind of small file a user gives by path, and how its problems are reported.

    Attributes
    ----------
    noun : str
        What the file is called in messages ("points file", "mapping file").
    limit : int
        The most bytes a file of this kind may have; a larger one is refused after
        reading ``limit + 1`` bytes (so a device or a pipe that never ends is bounded too).
    fix : str
        What the user should do instead, appended to the missing, directory, too-large
        and not-text messages ("" for none).
    error : callable
        The exception class raised, called with the one-line message (a subclass of
        :class:`~facecast_common.errors.UserError` or the caller's own error).
    """

    noun: str
    limit: int
    fix: str = ""
    error: Callable[[str], Exception] = UserError

    def fail(self, path: str | Path, why: str, fix: bool = True) -> Exception:
        """The error for ``path`` with reason ``why`` (and the fix unless ``fix`` is False)."""
        tail = f"; {self.fix}" if fix and self.fix else ""
        return self.error(f"cannot read {self.noun} {path}: {why}{tail}")

    def read_bytes(self, path: str | Path) -> bytes:
        """The file's bytes, at most :attr:`limit` of them.

        Raises
        ------
        Exception
            ``self.error`` (one line naming the file) when it does not exist, is a
            directory, is larger than :attr:`limit` or cannot be read.
        """
        p = Path(path)
        try:
            if p.is_dir():
                raise self.fail(p, "it is a directory")
            with open(p, "rb") as f:
                data = f.read(self.limit + 1)
        except FileNotFoundError:
            raise self.fail(p, "it does not exist") from None
        except IsADirectoryError:
            raise self.fail(p, "it is a directory") from None
        except OSError as e:
            if e.errno == errno.ENOENT:
                raise self.fail(p, "it does not exist") from None
            raise self.fail(p, _why(e), fix=False) from None
        if len(data) > self.limit:
            raise self.fail(p, f"it is larger than {self.limit} bytes, too large for a {self.noun}")
        return data

    def read_text(self, path: str | Path) -> str:
        """The file as UTF-8 text, bounded as :meth:`read_bytes`; ``self.error`` also when
        it is not UTF-8."""
        data = self.read_bytes(path)
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError:
            raise self.fail(path, "it is not UTF-8 text (save it as UTF-8)") from None
