"""Output files that never destroy what was already good.

A command writes each output under a temporary name beside it and moves it
into place only when it has something to keep, so a run that fails early
(a bad option, an unwritable second output, a video that will not decode)
leaves earlier results untouched; and no output may be one of the inputs or
another output. A target that exists but is not a regular file (``/dev/null``,
a FIFO, a terminal) is written in place: renaming over it would replace the
device node with a plain file.
"""

from __future__ import annotations

import os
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
                raise ValueError(f"{name} {path} is the {iname} itself: writing it would destroy "
                                 "the input; choose another output file")
        if resolved in seen:
            raise ValueError(f"{name} and {seen[resolved]} are the same file {path}; give each "
                             "output its own file")
        seen[resolved] = name


class PendingOutput:
    """A file written as ``.NAME.partial-PID.EXT`` beside ``path``; ``commit`` moves it into place.

    The extension is kept last because OpenCV picks a video container by it.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if self.path.is_dir():
            raise ValueError(f"{self.path} is a directory; give a file name")
        if not self.path.parent.is_dir():
            raise ValueError(f"{self.path}: directory {self.path.parent} does not exist")
        # A device or pipe cannot be "kept or not": writes go straight to it.
        self.direct = self.path.exists() and not self.path.is_file()
        if self.direct:
            self.temp = self.path
        else:
            self.temp = self.path.with_name(
                f".{self.path.stem}.partial-{os.getpid()}{self.path.suffix}")

    def commit(self) -> None:
        if not self.direct and self.temp.exists():
            os.replace(self.temp, self.path)

    def discard(self) -> None:
        if self.direct:
            return
        try:
            self.temp.unlink()
        except FileNotFoundError:
            pass
