#!/usr/bin/env python3
"""Does the morph grid fold? Flipped and collapsed grid triangles over a sweep of the parameter range.

    scripts/fold_check.py [--grid 80] [--random 300] [--min-area 0.1]

The sweep (``sweep()``, also used by the tests): every one of the 20
expression parameters (h and v of the 10 expression markers) at -1 and +1,
every pair of them at (+-1, +-1), all at +1, all at -1, and random
combinations of -1, 0, +1 for all 20; each with head poses: none, turned,
tilted, rolled, shifted and scaled to beyond the limits a face follows, and
combinations. A triangle is *flipped* when its signed area is negative and
*collapsed* when it is below ``--min-area`` of its rest area; the grid is
all ``2 * grid**2`` triangles of the morph face (80x80 by default).

It prints the counts, the smallest area ratio seen and the morph update time
over the sweep. On a version of the client without head motion on the grid
it sweeps the expression alone (its head pose moved the whole picture, which
cannot fold).
"""

from __future__ import annotations

import argparse
import inspect
import itertools
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from protocol.layout import EXPRESSION  # noqa: E402

AXES = [(m, ax) for m in EXPRESSION for ax in (0, 1)]     # the 20 expression parameters

# Head poses as playback rows: (roll, scale - 1), (x, y) face widths, (yaw, pitch) degrees.
POSES = {
    "none": None,
    "yaw +40": [[0, 0], [0, 0], [40, 0]],
    "yaw -40": [[0, 0], [0, 0], [-40, 0]],
    "pitch +30": [[0, 0], [0, 0], [0, 30]],
    "pitch -30": [[0, 0], [0, 0], [0, -30]],
    "roll +40": [[40, 0], [0, 0], [0, 0]],
    "roll -40": [[-40, 0], [0, 0], [0, 0]],
    "shift": [[0, 0], [0.6, 0.4], [0, 0]],
    "shift back": [[0, 0], [-0.6, -0.4], [0, 0]],
    "scale up": [[0, 0.3], [0, 0], [0, 0]],
    "scale down": [[0, -0.3], [0, 0], [0, 0]],
    "all +": [[30, 0.2], [0.5, 0.3], [35, 25]],
    "all -": [[-30, -0.2], [-0.5, -0.3], [-35, -25]],
    "mixed": [[25, 0.15], [-0.5, 0.3], [35, -25]],
}


def params_of(values: dict) -> np.ndarray:
    p = np.zeros((14, 2))
    p[[0, 1, 8, 9]] = np.nan
    for (m, ax), v in values.items():
        p[m, ax] = v
    return p


def expressions(n_random: int = 300, seed: int = 0):
    """(name, params (14, 2)) over the range: singles, pairs, extremes, random corners."""
    out = [("neutral", params_of({}))]
    for k, s in itertools.product(AXES, (-1.0, 1.0)):
        out.append((f"m{k[0]}{'hv'[k[1]]}={s:+.0f}", params_of({k: s})))
    for (a, b) in itertools.combinations(AXES, 2):
        for sa, sb in itertools.product((-1.0, 1.0), repeat=2):
            out.append((f"m{a[0]}{'hv'[a[1]]}={sa:+.0f} m{b[0]}{'hv'[b[1]]}={sb:+.0f}",
                        params_of({a: sa, b: sb})))
    out.append(("all +1", params_of({k: 1.0 for k in AXES})))
    out.append(("all -1", params_of({k: -1.0 for k in AXES})))
    rng = np.random.default_rng(seed)
    for i in range(n_random):
        vals = rng.integers(-1, 2, len(AXES)).astype(float)
        out.append((f"random {i}", params_of(dict(zip(AXES, vals)))))
    return out


def sweep(n_random: int = 300, seed: int = 0, poses=POSES, pairs_poses=("none", "mixed")):
    """(expression name, params, pose name, pose rows) cases: the single parameters and the
    extremes with every pose; each pair with ``pairs_poses`` (None: one pose each, in
    turn through all of them); the random combinations each with one pose in turn."""
    names = list(poses)
    for i, (en, p) in enumerate(expressions(n_random, seed)):
        if en.startswith("random") or (" " in en and not en.startswith("all")
                                       and pairs_poses is None):
            chosen = [names[i % len(names)]]
        elif " " in en and not en.startswith("all"):
            chosen = list(pairs_poses)           # pairs: 760 of them
        else:
            chosen = names
        for pn in chosen:
            yield en, p, pn, poses[pn]


class Counter:
    """Flips and collapses of a morph face's full grid over cases."""

    def __init__(self, grid: int, min_area: float):
        from animation_client.faces import morph
        from animation_client.faces.fold import signed_areas
        from animation_client.faces.morph_face import MorphFace
        from animation_client.faces.points import load_points
        self.face = MorphFace(load_points(None), cells=grid)
        self.tris = morph.grid_triangles(grid).astype(np.int64)
        self.area = lambda pos: signed_areas(pos, self.tris)
        self.rest = self.area(self.face.nodes)
        self.min_area = min_area
        self.takes_pose = "pose" in inspect.signature(self.face.update).parameters
        if self.takes_pose:
            from animation_client.faces.head import HeadMotion
            self.motion = HeadMotion()
        self.flipped = self.collapsed = self.cases = self.bad_cases = 0
        self.min_ratio = np.inf
        self.worst = None
        self.seconds = 0.0

    def positions(self, params, rows):
        if self.takes_pose:
            self.motion._angles = None              # no smoothing between unrelated cases
            pose = self.motion.update(None if rows is None else np.asarray(rows, float), 0.0)
            return self.face.update(params, pose) / self.face.scale
        return self.face.update(params) / self.face.scale

    def add(self, name, params, rows) -> None:
        t = time.perf_counter()
        pos = self.positions(params, rows)
        self.seconds += time.perf_counter() - t
        ratio = self.area(pos) / self.rest
        f = int((ratio < 0).sum())
        c = int(((ratio >= 0) & (ratio < self.min_area)).sum())
        self.flipped += f
        self.collapsed += c
        self.cases += 1
        self.bad_cases += bool(f or c)
        if ratio.min() < self.min_ratio:
            self.min_ratio = float(ratio.min())
            self.worst = name


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", type=int, default=80)
    ap.add_argument("--random", type=int, default=300, help="random -1/0/+1 combinations")
    ap.add_argument("--min-area", type=float, default=0.1)
    ap.add_argument("--expression-only", action="store_true",
                    help="no head poses (the sweep a client without head motion gets)")
    a = ap.parse_args(argv)
    c = Counter(a.grid, a.min_area)
    with_pose = c.takes_pose and not a.expression_only
    poses = POSES if with_pose else {"none": None}
    for en, p, pn, rows in sweep(a.random, poses=poses,
                                 pairs_poses=("none", "mixed") if with_pose else ("none",)):
        c.add(f"{en} / {pn}", p, rows)
    print(f"fold check, {a.grid}x{a.grid} grid ({len(c.tris)} triangles), "
          f"{'with' if with_pose else 'without'} head motion on the grid:")
    print(f"  cases: {c.cases}   cases with a bad triangle: {c.bad_cases}")
    print(f"  flipped triangles: {c.flipped}   collapsed (< {a.min_area:g} of rest area): "
          f"{c.collapsed}")
    print(f"  smallest area ratio: {c.min_ratio:.3f} ({c.worst})")
    print(f"  morph update: {c.seconds / c.cases * 1e3:.3f} ms per case (mean over the sweep)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
