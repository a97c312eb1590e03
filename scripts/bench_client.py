#!/usr/bin/env python3
"""Animation client benchmarks: morph update time per frame, and frames per second of both faces.

    scripts/bench_client.py [--frames 300] [--size 512] [--grid 80]

1. Morph update: Beier-Neely warp of the (grid+1)^2 nodes for the default
   lines (about 20), as the client does per frame (precomputed weights), with
   the head moving (turn, tilt, roll, shift, scale) and the fold guard, against
   a baseline measured in the same run: the same warp evaluated directly,
   recomputing u, v and the weights every frame. Aim: <= 2 ms.
2. Rendering: both faces side by side with the head moving, offscreen in the
   OpenGL the machine has (llvmpipe software rendering in CI), glFinish per
   frame, against a baseline of frames that only clear the window.
   Aim: >= 60 frames/s.
"""

from __future__ import annotations

import argparse
import inspect
import time

import numpy as np

from animation_client.faces import morph
from animation_client.faces.morph_face import MorphFace
from animation_client.faces.points import load_points
from tracker_server.synthetic.expressions import ExpressionScript


def direct_warp(X, src, dst, lines, scale, prm):
    """Baseline: the full Beier-Neely evaluation (vectorised over points) with nothing precomputed."""
    src, dst = morph.extend_points(src), morph.extend_points(src, dst)
    num = np.zeros_like(X)
    den = np.full(len(X), prm.w0)
    side = morph.side_factors(X, src, lines)
    for k, (i, j, radius) in enumerate(lines):
        P, Q, P2, Q2 = src[i], src[j], dst[i], dst[j]
        d, d2 = Q - P, Q2 - P2
        L, L2 = np.hypot(*d), np.hypot(*d2)
        rel = X - P
        u = rel @ d / (L * L)
        v = rel @ morph.perp(d) / L
        Xs = P2 + u[:, None] * d2 + v[:, None] * morph.perp(d2) / L2
        dist = np.where(
            u < 0, np.linalg.norm(rel, axis=1), np.where(u > 1, np.linalg.norm(X - Q, axis=1), np.abs(v))
        )
        w = morph.line_weights((dist / scale)[None], np.array([L / scale]), np.array([radius]), prm)[0]
        w = w * side[k]
        num += w[:, None] * (Xs - X)
        den += w
    return X + num / den[:, None]


def head_rows(t: float) -> np.ndarray:
    """A performer's head moving: playback's pose rows at time t seconds (turns up to 20
    degrees, tilts, rolls, shifts of a fifth of a face width, 6 % scale)."""
    return np.array(
        [
            [8 * np.sin(0.9 * t + 2), 0.06 * np.sin(0.5 * t)],
            [0.2 * np.sin(0.7 * t), 0.1 * np.sin(0.6 * t + 1)],
            [20 * np.sin(1.1 * t), 10 * np.sin(0.8 * t + 1)],
        ]
    )


def timeit(fn, n):
    fn(0)
    t = time.perf_counter()
    for i in range(n):
        fn(i)
    return (time.perf_counter() - t) / n


def bench_morph(grid: int, n: int):
    conf = load_points(None)
    face = MorphFace(conf, cells=grid)
    script = ExpressionScript(seed=1, neutral_hold=0.0, duration=60)
    params = [script.params(i / 30) for i in range(n)]
    if "pose" in inspect.signature(face.update).parameters:
        from animation_client.faces.head import HeadMotion

        motion = HeadMotion()
        poses = [motion.update(head_rows(i / 30), i / 30) for i in range(n)]
        ours = timeit(lambda i: face.update(params[i], poses[i]), n)
    else:  # a client without head motion on the grid
        ours = timeit(lambda i: face.update(params[i]), n)
    nodes, prm = face.nodes, morph.WarpParams()
    fw = face.metrics.face_width

    def base(i):
        dst = face.destination(params[i])
        direct_warp(nodes, conf.points, dst, morph.DEFAULT_LINES, fw, prm)

    baseline = timeit(base, max(20, n // 5))
    # Same result, different cost.
    dst = face.destination(params[7])
    err = np.abs(
        face.warp_grid.warp(dst) - direct_warp(nodes, conf.points, dst, morph.DEFAULT_LINES, fw, prm)
    ).max()
    return ours, baseline, len(morph.DEFAULT_LINES), len(nodes), err


def bench_render(size: int, grid: int, n: int):
    import pyglet

    pyglet.options["headless"] = True
    from pyglet import gl

    from animation_client.faces.cartoon import PRESETS, CartoonFace
    from animation_client.faces.morph_face import ensure_mouth_slit
    from animation_client.faces.texture import load_texture
    from animation_client.gl.view import CartoonView, FaceWindow, MorphView, open_window
    from animation_client.playback.timeline import PlaybackSample

    conf = load_points(None)
    win = open_window(2 * size, size, headless=True)
    views = [
        CartoonView(CartoonFace(PRESETS["standard"], rng=np.random.default_rng(0))),
        MorphView(MorphFace(conf, cells=grid), ensure_mouth_slit(load_texture(None), conf), 512),
    ]
    fw = FaceWindow(win, views, size, overlay=False)
    script = ExpressionScript(seed=2, neutral_hold=0.0, duration=60)
    params = [script.params(i / 60) for i in range(n)]

    def frame(i):
        fw.update(params[i], i / 60, head_rows(i / 60))
        fw.draw(PlaybackSample(params[i], "playing", i, 0.0, 1), None, [])
        gl.glFinish()
        win.flip()

    def clear_only(i):
        win.switch_to()
        gl.glClearColor(0.1, 0.1, 0.1, 1)
        gl.glClear(gl.GL_COLOR_BUFFER_BIT)
        gl.glFinish()
        win.flip()

    t_faces = timeit(frame, n)
    t_clear = timeit(clear_only, n)
    renderer = gl.gl_info.get_renderer()
    win.close()
    return t_faces, t_clear, renderer


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--size", type=int, default=512, help="pixels per face")
    ap.add_argument("--grid", type=int, default=80)
    a = ap.parse_args(argv)
    ours, base, n_lines, n_nodes, err = bench_morph(a.grid, a.frames)
    print(f"morph update, {a.grid}x{a.grid} grid ({n_nodes} nodes), {n_lines} lines:")
    print(f"  precomputed weights (client): {ours * 1e3:7.3f} ms/frame   (aim <= 2 ms)")
    print(
        f"  direct evaluation (baseline): {base * 1e3:7.3f} ms/frame   "
        f"ratio {base / ours:5.1f}x   max difference {err:.1e} px"
    )
    t_faces, t_clear, renderer = bench_render(a.size, a.grid, a.frames)
    print(f"rendering both faces, {2 * a.size}x{a.size} offscreen, {renderer}:")
    print(f"  cartoon + morph: {1 / t_faces:7.1f} frames/s ({t_faces * 1e3:.2f} ms)   (aim >= 60)")
    print(
        f"  clear only (baseline): {1 / t_clear:7.1f} frames/s ({t_clear * 1e3:.2f} ms)   "
        f"faces cost {t_faces / t_clear:.1f}x a bare frame"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
