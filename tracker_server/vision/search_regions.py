"""Search regions: one per eyebrow, the mouth and each reference marker.

A region is the bounding box of its markers' expected positions grown by the
bead's half extent and a margin (so slightly larger than the previous bounding
box), placed where the predicted head motion moves them. Regions never overlap:
an overlap is split down its middle, along the axis where it is thinner, so a
bead is searched for in one region only. (The regions are planned each frame by
:meth:`tracker_server.vision.tracking.MarkerTracker._plan`.)
"""

from __future__ import annotations

# (name, markers) in the order they are searched: the reference markers first.
FEATURES: tuple[tuple[str, tuple[int, ...]], ...] = (
    ("forehead_l", (0,)),
    ("forehead_r", (1,)),
    ("cheek_l", (8,)),
    ("cheek_r", (9,)),
    ("brow_l", (2, 3, 4)),
    ("brow_r", (5, 6, 7)),
    ("mouth", (10, 11, 12, 13)),
)


def separate(rects, fixed=()) -> list[list[int]]:
    """Remove overlaps between rectangles by cutting each overlap down its middle.

    Rectangles whose index is in ``fixed`` are not cut (already searched); the
    other one of the pair gives up the whole overlap.
    """
    r = [list(x) for x in rects]
    n = len(r)
    for i in range(n):
        for j in range(i + 1, n):
            a, b = r[i], r[j]
            ox = min(a[2], b[2]) - max(a[0], b[0])
            oy = min(a[3], b[3]) - max(a[1], b[1])
            if ox <= 0 or oy <= 0:
                continue
            axis = 0 if ox <= oy else 1
            lo, hi = axis, axis + 2
            first, second = (a, b) if (a[lo] + a[hi]) <= (b[lo] + b[hi]) else (b, a)
            cut = (max(a[lo], b[lo]) + min(a[hi], b[hi])) // 2
            fi, si = (i, j) if first is a else (j, i)
            if fi in fixed and si in fixed:
                continue
            if fi in fixed:
                second[lo] = first[hi]
            elif si in fixed:
                first[hi] = second[lo]
            else:
                first[hi] = cut
                second[lo] = cut
    return r
