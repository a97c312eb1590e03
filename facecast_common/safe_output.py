"""Output files that never destroy what was already good, and that no other local user can subvert.

A command writes each output under a temporary name beside it and moves it
into place only when it has something to keep, so a run that fails early
(a bad option, an unwritable second output, a video that will not decode)
leaves earlier results untouched; and no output may be one of the inputs or
another output. Special files (devices, FIFOs) are written in place, never
replaced.

In a folder other users can write to (``/tmp``, a shared project folder) the
temporary name must not be something they can prepare: a name they can guess,
opened without exclusive create, would let them plant a symbolic link (and
make the program overwrite one of its user's files: a stream, a video, the
config, the VTube Studio token) or a file of their own (and own the
recording). So the temporary file lives in a fresh directory made by
``mkdtemp`` beside the target (a random name, mode 0700, only its owner can
add to it), is created there with ``O_CREAT | O_EXCL | O_NOFOLLOW``, its mode
set with ``fchmod`` on the open file, and is renamed over the target. A target
(or a link to it, or a device written in place) that belongs to another user
is refused, never written or replaced: the rule of ``fs.protected_symlinks``
and ``protected_regular``, applied whatever the system's settings.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)


class OutputRefused(ValueError):
    """An output path that would write or replace a file of another user; one line for the user."""


def _foreign(st: os.stat_result) -> bool:
    """True when the file belongs to neither this user nor root (POSIX; never on Windows,
    where a user's folders are private to the user)."""
    if os.name != "posix":
        return False
    return st.st_uid not in (os.geteuid(), 0)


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
    """A file written in a private temporary directory beside its target; ``commit`` moves it into place.

    The file keeps its target's name inside that directory (OpenCV picks a video
    container by the extension), so ``temp`` may be handed to a library that
    opens it by path: nobody else can create or replace anything there.

    Only regular files (and new names) are written by rename. A character device
    (``/dev/null``), a FIFO someone is reading, a socket or a block device is
    written in place: renaming over it would replace the device or pipe with a
    regular file. A symbolic link is followed: its target is what gets written
    (by rename beside the target), and the link stays a link. A link, a target or
    a special file owned by another user (not this one, not root) is refused
    (:class:`OutputRefused`).

    ``private=True`` creates the file readable and writable by its owner only
    (recordings may hold signed frames and expressions of a person).
    """

    def __init__(self, path: str | os.PathLike, *, private: bool = False):
        self.path = Path(path)
        self.private = private
        try:
            link = os.lstat(self.path)
        except FileNotFoundError:
            link = None
        except OSError as e:
            raise ValueError(f"{self.path}: {e.strerror}") from None
        if link is not None and stat.S_ISLNK(link.st_mode) and _foreign(link):
            raise OutputRefused(
                f"{self.path} is a symbolic link of another user (uid {link.st_uid}); it is not "
                "followed: remove it or give another output file"
            )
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
            st = os.stat(target)
        except FileNotFoundError:
            st = None
        except OSError as e:
            raise ValueError(f"{self.path}: {e.strerror}") from None
        if st is not None and _foreign(st):
            raise OutputRefused(
                f"{self.path} belongs to another user (uid {st.st_uid}); it is not written or "
                "replaced: give a file of your own or a new name"
            )
        self.in_place = st is not None and not stat.S_ISREG(st.st_mode)
        self._dir: Path | None = None
        self._created = False
        self._finished: Path | None = None

    @property
    def temp(self) -> Path:
        """Where the output is written until :meth:`commit` (the special file itself in place).

        The private directory is made on first use, so checking options makes nothing."""
        if self.in_place:
            return self.target
        if self._dir is None and self._finished is not None:
            return self._finished  # committed or discarded: where it was
        if self._dir is None:
            self._dir = Path(
                tempfile.mkdtemp(prefix=f".{self.target.name}.", suffix=".partial", dir=self.target.parent)
            )
        return self._dir / self.target.name

    def open(self, mode: str = "wb", encoding: str | None = None):
        """Open the file to write (the temporary file, created now, or the special file itself)."""
        if self.in_place:
            return open(self.temp, mode, encoding=encoding)
        temp = self.temp
        flags = os.O_WRONLY | os.O_CREAT | _NOFOLLOW | _CLOEXEC
        flags |= os.O_TRUNC if self._created else os.O_EXCL  # ours, or nothing there yet
        fd = os.open(temp, flags | getattr(os, "O_BINARY", 0), 0o600 if self.private else 0o666)
        self._created = True
        try:
            if self.private and os.name == "posix":
                os.fchmod(fd, 0o600)  # on the open file, never by path
            return os.fdopen(fd, mode, encoding=encoding)
        except BaseException:
            os.close(fd)
            raise

    def commit(self) -> None:
        if self.in_place or self._dir is None:
            return
        temp = self._dir / self.target.name
        if temp.exists():
            os.replace(temp, self.target)
        self._remove_dir()

    def discard(self) -> None:
        if self.in_place:
            return  # never unlink a device or someone's pipe
        if self._dir is not None:
            try:
                (self._dir / self.target.name).unlink()
            except FileNotFoundError:
                pass
            self._remove_dir()

    def _remove_dir(self) -> None:
        d, self._dir = self._dir, None
        if d is not None:
            self._finished = d / self.target.name
            try:
                d.rmdir()
            except OSError:
                pass  # something else in it (a library's side file): left, private, for the user


def write_atomic(path: str | os.PathLike, data: bytes | str, *, private: bool = False) -> None:
    """Write a whole small file (a token, a points file, a FAP file) through :class:`PendingOutput`."""
    out = PendingOutput(path, private=private)
    try:
        if isinstance(data, str):
            with out.open("w", encoding="utf-8") as f:
                f.write(data)
        else:
            with out.open("wb") as f:
                f.write(data)
        out.commit()
    except BaseException:
        out.discard()
        raise


def open_in_place(path: str | os.PathLike, encoding: str = "utf-8"):
    """Open a live output (a dump read while it grows) for writing text where it is.

    Not renamed into place, so the rules of :class:`PendingOutput` that still apply
    are checked here: a link or a file of another user is refused
    (:class:`OutputRefused`), the link is followed only when it is this user's, and
    the file is opened with ``O_NOFOLLOW`` so it cannot be swapped for a link in between.
    """
    out = PendingOutput(path)
    flags = os.O_WRONLY | os.O_CREAT | _CLOEXEC | (0 if out.in_place else os.O_TRUNC | _NOFOLLOW)
    fd = os.open(out.target, flags, 0o666)
    if os.name == "posix" and _foreign(os.fstat(fd)):
        os.close(fd)
        raise OutputRefused(f"{path} belongs to another user; give a file of your own or a new name")
    return os.fdopen(fd, "w", encoding=encoding)
