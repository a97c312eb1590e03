"""Where each face goes in the client's window: one performer's faces in a row, a room's in a grid.

Pure (no pyglet): the window's size and every face's square follow from the
number of places (performers), the faces shown for each, the face size asked
for and the room there is on the screen. A room of several performers is laid
out as a grid of performer blocks (each block: that performer's faces side by
side, left to right), with as many blocks to a row as gives the largest faces
that fit the screen, never larger than asked; the name of each performer is
drawn in the top left corner of its block. Coordinates are window pixels with
y down (row 0 at the top); the GL side turns them into viewports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["DEFAULT_SCREEN", "Layout", "plan_layout"]

# The room a window may take when the screen's size is not known (offscreen, or no
# screen reported): a common desktop, less its task bar and window borders.
DEFAULT_SCREEN = (1920, 1080)
SCREEN_MARGIN = (0.96, 0.90)  # of the screen's width and height: borders, bars and docks


@dataclass(frozen=True)
class Layout:
    """Face squares in a window.

    Attributes
    ----------
    size : int
        Pixels per face (each face is a ``size`` x ``size`` square).
    faces : int
        Faces per place (1 or 2: the cartoon and/or the morph).
    places : int
        Performer blocks (1 for a single stream).
    columns, rows : int
        The grid of blocks.
    """

    size: int
    faces: int
    places: int = 1
    columns: int = 1
    rows: int = 1

    @property
    def width(self) -> int:
        return self.columns * self.faces * self.size

    @property
    def height(self) -> int:
        return self.rows * self.size

    def block(self, place: int) -> tuple[int, int]:
        """Top left corner ``(x, y)`` of place ``place``'s block (y down)."""
        r, c = divmod(place, self.columns)
        return c * self.faces * self.size, r * self.size

    def cell(self, index: int) -> tuple[int, int]:
        """Top left corner ``(x, y)`` of face ``index`` (place-major: place p's faces are
        ``p * faces .. p * faces + faces - 1``), y down."""
        place, k = divmod(index, self.faces)
        x, y = self.block(place)
        return x + k * self.size, y

    def at(self, x: float, y: float) -> tuple[int, float, float] | None:
        """The face under window point (x, y) (y down) and the point within its square, or None."""
        if not (0 <= x < self.width and 0 <= y < self.height):
            return None
        c, r = int(x // self.size), int(y // self.size)
        place = r * self.columns + c // self.faces
        index = place * self.faces + c % self.faces
        if place >= self.places:
            return None
        return index, x - c * self.size, y - r * self.size


def plan_layout(
    places: int,
    faces: int,
    size: int,
    screen: tuple[int, int] | None = None,
    margin: tuple[float, float] = SCREEN_MARGIN,
) -> Layout:
    """The layout of ``places`` performer blocks of ``faces`` faces each, at most ``size`` px a face.

    Every grid of ``c`` blocks to a row (``ceil(places / c)`` rows) is tried; the one
    whose faces can be largest within ``margin`` of ``screen`` (``(w, h)`` pixels;
    None: :data:`DEFAULT_SCREEN`) wins, the fewer rows on a tie. Faces are never
    drawn smaller than 16 px.

    Raises
    ------
    ValueError
        For no places or no faces.
    """
    if places < 1 or faces < 1 or size < 1:
        raise ValueError(f"a layout needs places, faces and a size, got {places}, {faces}, {size}")
    sw, sh = screen if screen is not None else DEFAULT_SCREEN
    room_w, room_h = max(1, int(sw * margin[0])), max(1, int(sh * margin[1]))
    best: Layout | None = None
    for columns in range(1, places + 1):
        rows = math.ceil(places / columns)
        if (columns - 1) * rows >= places:  # a column fewer holds them all: not a new grid
            continue
        s = min(size, room_w // (columns * faces), room_h // rows)
        cand = Layout(max(16, s), faces, places, columns, rows)
        if best is None or cand.size > best.size or (cand.size == best.size and cand.rows < best.rows):
            best = cand
    assert best is not None
    return best
