#!/usr/bin/env python3
"""Does the morph grid fold? Flipped and collapsed grid triangles over a sweep of the parameter range.

    scripts/fold_check.py [--grid 80] [--random 300] [--min-area 0.1]

The sweep (animation_client.faces.fold_sweep, also used by the tests): every one of the 20
expression parameters (h and v of the 10 expression markers) at -1 and +1,
every pair of them at (+-1, +-1), all at +1, all at -1, and random
combinations of -1, 0, +1 for all 20; each with head poses: none, turned,
tilted, rolled, shifted and scaled to beyond the limits a face follows, and
combinations. A triangle is *flipped* when its signed area is negative and
*collapsed* when it is below ``--min-area`` of its rest area; every triangle of
the morph face's mesh is counted (``--grid``: its detail, 80 by default).

It prints the counts, the smallest area ratio seen and the morph update time
over the sweep. On a version of the client without head motion on the grid
it sweeps the expression alone (its head pose moved the whole picture, which
cannot fold).
"""

from __future__ import annotations

import argparse

from animation_client.faces.fold_sweep import POSES, Counter, sweep


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", type=int, default=80)
    ap.add_argument("--random", type=int, default=300, help="random -1/0/+1 combinations")
    ap.add_argument("--min-area", type=float, default=0.1)
    ap.add_argument(
        "--expression-only",
        action="store_true",
        help="no head poses (the sweep a client without head motion gets)",
    )
    a = ap.parse_args(argv)
    c = Counter(a.grid, a.min_area)
    with_pose = c.takes_pose and not a.expression_only
    poses = POSES if with_pose else {"none": None}
    for en, p, pn, rows in sweep(
        a.random, poses=poses, pairs_poses=("none", "mixed") if with_pose else ("none",)
    ):
        c.add(f"{en} / {pn}", p, rows)
    print(
        f"fold check, detail {a.grid} ({len(c.tris)} triangles), "
        f"{'with' if with_pose else 'without'} head motion on the mesh:"
    )
    print(f"  cases: {c.cases}   cases with a bad triangle: {c.bad_cases}")
    print(f"  flipped triangles: {c.flipped}   collapsed (< {a.min_area:g} of rest area): {c.collapsed}")
    print(f"  smallest area ratio: {c.min_ratio:.3f} ({c.worst})")
    print(f"  morph update: {c.seconds / c.cases * 1e3:.3f} ms per case (mean over the sweep)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
