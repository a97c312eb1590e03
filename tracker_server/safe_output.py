"""Output files that never destroy what was already good.

A command writes each output under a temporary name beside it and moves it
into place only when it has something to keep, so a run that fails early
(a bad option, an unwritable second output, a video that will not decode)
leaves earlier results untouched; and no output may be one of the inputs or
another output. Special files (devices, FIFOs) are written in place, never
replaced.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path


def same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def check_distinct(inputs: dict[str, Path], outputs: dict[str, Path]) -> None:
    """Raise ValueError naming the options when an output is an input or another output."""
    seen: dict[Path, str] = {}
    for name, path in outputs.items():
        resolved = Path(os.path.abspath(path))
        for iname, ipath in inputs.items():
            if resolved == Path(os.path.abspath(ipath)) or same_file(resolved, Path(ipath)):
                raise ValueError(
                    f"{name} {path} is the {iname} itself: writing it would destroy "
                    "the input; choose another output file"
                )
        if resolved.exists() and not resolved.is_file():
            continue  # /dev/null and the like may take several outputs
        if resolved in seen:
            raise ValueError(
                f"{name} and {seen[resolved]} are the same file {path}; give each output its own file"
            )
        seen[resolved] = name


class PendingOutput:
    """A file written as ``.NAME.partial.EXT`` beside its target; ``commit`` moves it into place.

    The extension is kept last because OpenCV picks a video container by it.

    Only regular files (and new names) are written by rename. A character device
    (``/dev/null``), a FIFO someone is reading, a socket or a block device is
    written in place: renaming over it would replace the device or pipe with a
    regular file. A symbolic link is followed: its target is what gets written
    (by rename beside the target), and the link stays a link.

    ``private=True`` creates the file readable and writable by its owner only
    (recordings may hold signed frames and expressions of a person).
    """

    def __init__(self, path: str | os.PathLike, *, private: bool = False):
        self.path = Path(path)
        self.private = private
        target = Path(os.path.realpath(self.path)) if self.path.is_symlink() else self.path
        self.target = target
        # Said, not silent: the user may not know the name is a link.
        self.note = (
            f"{self.path} is a symbolic link; writing its target {target}" if target != self.path else None
        )
        if target.is_dir():
            raise ValueError(f"{self.path} is a directory; give a file name")
        if not target.parent.is_dir():
            raise ValueError(f"{self.path}: directory {target.parent} does not exist")
        try:
            mode = os.stat(target).st_mode
        except FileNotFoundError:
            mode = None
        except OSError as e:
            raise ValueError(f"{self.path}: {e.strerror}") from None
        self.in_place = mode is not None and not stat.S_ISREG(mode)
        self.temp = target if self.in_place else target.with_name(f".{target.stem}.partial{target.suffix}")

    def open(self, mode: str = "wb", encoding: str | None = None):
        """Open the file to write (the temporary name, or the special file itself)."""
        if self.in_place:
            return open(self.temp, mode, encoding=encoding)
        fd = os.open(
            self.temp,
            os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_CLOEXEC", 0),
            0o600 if self.private else 0o666,
        )
        try:
            if self.private:
                os.fchmod(fd, 0o600)  # a left-over temporary file keeps its old mode otherwise
            return os.fdopen(fd, mode, encoding=encoding)
        except BaseException:
            os.close(fd)
            raise

    def commit(self) -> None:
        if not self.in_place and self.temp.exists():
            os.replace(self.temp, self.target)

    def discard(self) -> None:
        if self.in_place:
            return  # never unlink a device or someone's pipe
        try:
            self.temp.unlink()
        except FileNotFoundError:
            pass
