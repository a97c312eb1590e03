"""Does the morph grid fold? The sweep of the parameter range and a counter of bad triangles.

The sweep (:func:`sweep`): every one of the 20 expression parameters (h and v
of the 10 expression markers) at -1 and +1, every pair of them at (+-1, +-1),
all at +1, all at -1, and random combinations of -1, 0, +1 for all 20; each
with head poses: none, turned, tilted, rolled, shifted and scaled to beyond the
limits a face follows, and combinations. :class:`Counter` counts, over the
cases, the triangles of a morph face's mesh (all of them) that are *flipped*
(signed area negative) or *collapsed* (below ``min_area`` of their rest area).
``scripts/fold_check.py`` prints the figures.
"""

from __future__ import annotations

import inspect
import itertools
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from protocol.layout import EXPRESSION

__all__ = ["AXES", "POSES", "Counter", "expressions", "params_of", "sweep"]

AXES = [(m, ax) for m in EXPRESSION for ax in (0, 1)]  # the 20 expression parameters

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


def params_of(values: dict[tuple[int, int], float]) -> np.ndarray:
    """Expression parameters (14, 2): ``values`` at (marker, axis), the rest 0 (NaN off the layout)."""
    p = np.zeros((14, 2))
    p[[0, 1, 8, 9]] = np.nan
    for (m, ax), v in values.items():
        p[m, ax] = v
    return p


def expressions(n_random: int = 300, seed: int = 0) -> list[tuple[str, np.ndarray]]:
    """(name, params (14, 2)) over the range: singles, pairs, extremes, random corners."""
    out = [("neutral", params_of({}))]
    for k, s in itertools.product(AXES, (-1.0, 1.0)):
        out.append((f"m{k[0]}{'hv'[k[1]]}={s:+.0f}", params_of({k: s})))
    for a, b in itertools.combinations(AXES, 2):
        for sa, sb in itertools.product((-1.0, 1.0), repeat=2):
            out.append(
                (f"m{a[0]}{'hv'[a[1]]}={sa:+.0f} m{b[0]}{'hv'[b[1]]}={sb:+.0f}", params_of({a: sa, b: sb}))
            )
    out.append(("all +1", params_of({k: 1.0 for k in AXES})))
    out.append(("all -1", params_of({k: -1.0 for k in AXES})))
    rng = np.random.default_rng(seed)
    for i in range(n_random):
        vals = rng.integers(-1, 2, len(AXES)).astype(float)
        out.append((f"random {i}", params_of(dict(zip(AXES, vals)))))
    return out


def sweep(
    n_random: int = 300,
    seed: int = 0,
    poses: dict[str, Any] = POSES,
    pairs_poses: tuple[str, ...] | None = ("none", "mixed"),
) -> Iterator[tuple[str, np.ndarray, str, Any]]:
    """(expression name, params, pose name, pose rows) cases: the single parameters and the
    extremes with every pose; each pair with ``pairs_poses`` (None: one pose each, in
    turn through all of them); the random combinations each with one pose in turn."""
    names = list(poses)
    for i, (en, p) in enumerate(expressions(n_random, seed)):
        if en.startswith("random") or (" " in en and not en.startswith("all") and pairs_poses is None):
            chosen = [names[i % len(names)]]
        elif " " in en and not en.startswith("all") and pairs_poses is not None:
            chosen = list(pairs_poses)  # pairs: 760 of them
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
        mesh = getattr(self.face, "mesh", None)  # a client before the face mesh had a grid
        self.tris = (
            mesh.triangles.astype(np.int64)
            if mesh is not None
            else morph.grid_triangles(grid).astype(np.int64)
        )
        self.area = lambda pos: signed_areas(pos, self.tris)
        self.rest = self.area(self.face.nodes)
        self.min_area = min_area
        self.takes_pose = "pose" in inspect.signature(self.face.update).parameters
        if self.takes_pose:
            from animation_client.faces.head import HeadMotion

            self.motion = HeadMotion()
        self.flipped = self.collapsed = self.cases = self.bad_cases = 0
        self.min_ratio = np.inf
        self.worst: str | None = None
        self.seconds = 0.0

    def positions(self, params: np.ndarray, rows: Any) -> np.ndarray:
        """The grid's node positions for ``params`` and pose ``rows``, in texture pixels."""
        if self.takes_pose:
            self.motion._angles = None  # no smoothing between unrelated cases
            pose = self.motion.update(None if rows is None else np.asarray(rows, float), 0.0)
            return self._texture(self.face.update(params, pose))
        return self._texture(self.face.update(params))

    def _texture(self, positions: np.ndarray) -> np.ndarray:
        back = getattr(self.face, "from_canvas", None)
        return back(positions) if back is not None else positions / self.face.scale

    def add(self, name: str, params: np.ndarray, rows: Any) -> None:
        """Count the flipped and collapsed triangles of one case."""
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
