#!/usr/bin/env python3
#!/usr/bin/env python3
"""Animation client benchmarks: morph update time, and the render budget of both faces on this machine's GL.

    scripts/bench_client.py [--frames 300] [--size 512] [--grid 80] [--baseline REF]

1. Morph update: the Beier-Neely warp of the face mesh's nodes for the default
   lines (about 20), as the client does per frame (precomputed weights), with
   the head moving (turn, tilt, roll, shift, scale) and the fold guard, against
   a baseline measured in the same run: the same warp evaluated directly,
   recomputing u, v and the weights every frame. Aim: <= 2 ms.
2. Render budget: both faces side by side (2 x SIZE by SIZE, 1024x512 by
   default) with the head moving and an expression script, offscreen in the
   OpenGL the machine has (Mesa llvmpipe in CI) with one rasteriser thread
   (LP_NUM_THREADS=1 unless set), each frame updated, drawn and finished
   (glFinish) back to back: per frame the wall time and the CPU time (all the
   process's threads: what it costs the machine, less sensitive to other loads
   than wall time), split into updating the faces and drawing them, and the
   display rate those frames allow. Aim: <= 8 ms a frame, >= 60 frames/s.
   ``--baseline REF`` measures the same frames, in the same run and in turns
   with this tree, on the client of git revision REF (e.g. ``main``), exported
   to a temporary folder; a bare cleared frame is the floor.
3. ``--layers``: where a frame's drawing goes, face by face: each view drawn
   and finished on its own, the CPU of the calling thread (making the layers,
   the GL calls, llvmpipe's vertex work and binning) apart from that of all
   threads (with the rasteriser's fill), and the same views drawn into a
   viewport of 8x8 pixels (everything but the fill).

When the display cannot keep up the client drops display frames, never stream
frames: every frame that arrives is applied to the playback and its sinks on
the next display tick, and the faces show the newest state (docs/client.md).
"""

from __future__ import annotations

import argparse
import inspect
import io
import time
from pathlib import Path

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


def bench_render(size: int, grid: int, n: int) -> dict:
    """Per-frame wall and CPU milliseconds of updating and drawing both faces (see the docstring)."""
    import os

    os.environ.setdefault("LP_NUM_THREADS", "1")
    import pyglet

    pyglet.options["headless"] = True
    from pyglet import gl

    from animation_client.faces import morph_face
    from animation_client.faces.cartoon import PRESETS, CartoonFace
    from animation_client.faces.texture import load_texture
    from animation_client.gl.view import CartoonView, FaceWindow, MorphView, open_window
    from animation_client.playback.timeline import PlaybackSample

    conf = load_points(None)
    win = open_window(2 * size, size, headless=True)
    texture = load_texture(None)
    slit = getattr(morph_face, "ensure_mouth_slit", None)  # a client that cut the picture's mouth
    if slit is not None:
        texture = slit(texture, conf)
    views = [
        CartoonView(CartoonFace(PRESETS["standard"], rng=np.random.default_rng(0))),
        MorphView(MorphFace(conf, cells=grid), texture, 512),
    ]
    fw = FaceWindow(win, views, size, overlay=False)
    script = ExpressionScript(seed=2, neutral_hold=0.0, duration=60)
    params = [script.params(i / 60) for i in range(n)]
    rows = [head_rows(i / 60) for i in range(n)]
    wall: dict[str, list[float]] = {"update": [], "draw": [], "frame": []}
    cpu: dict[str, list[float]] = {"update": [], "draw": [], "frame": []}

    def frame(i, record=True):
        w0, c0 = time.perf_counter(), time.process_time()
        fw.update(params[i], i / 60, rows[i])
        w1, c1 = time.perf_counter(), time.process_time()
        fw.draw(PlaybackSample(params[i], "playing", i, 0.0, 1), None, [])
        gl.glFinish()
        win.flip()
        w2, c2 = time.perf_counter(), time.process_time()
        if record:
            for d, a, b, c in ((wall, w0, w1, w2), (cpu, c0, c1, c2)):
                d["update"].append((b - a) * 1e3)
                d["draw"].append((c - b) * 1e3)
                d["frame"].append((c - a) * 1e3)

    def clear_only():
        win.switch_to()
        gl.glClearColor(0.1, 0.1, 0.1, 1)
        gl.glClear(gl.GL_COLOR_BUFFER_BIT)
        gl.glFinish()
        win.flip()

    for i in range(10):
        frame(i, record=False)
    t0 = time.perf_counter()
    for i in range(n):
        frame(i)
    elapsed = time.perf_counter() - t0
    c0 = time.perf_counter()
    for _ in range(n):
        clear_only()
    clear = (time.perf_counter() - c0) / n * 1e3
    renderer = gl.gl_info.get_renderer()
    win.close()
    return {
        "wall": wall,
        "cpu": cpu,
        "fps": n / elapsed,
        "clear_ms": clear,
        "renderer": renderer,
        "threads": os.environ.get("LP_NUM_THREADS"),
    }


def bench_layers(size: int, grid: int, n: int) -> list[tuple[str, float, float, float]]:
    """Per view: median ms of CPU drawing it, of the calling thread and of all threads, and of
    all threads into an 8x8 viewport (see the docstring, 3)."""
    import os

    os.environ.setdefault("LP_NUM_THREADS", "1")
    import pyglet

    pyglet.options["headless"] = True
    from pyglet import gl

    from animation_client.faces.cartoon import PRESETS, CartoonFace
    from animation_client.faces.eyes import EyeDriver
    from animation_client.faces.texture import load_texture
    from animation_client.gl.render import begin_frame
    from animation_client.gl.view import CartoonView, MorphView, Renderer, open_window

    win = open_window(2 * size, size, headless=True)
    views = [
        CartoonView(CartoonFace(PRESETS["standard"], rng=np.random.default_rng(0))),
        MorphView(
            MorphFace(load_points(None), cells=grid),
            load_texture(None),
            512,
            eyes=EyeDriver(np.random.default_rng(0)),
        ),
    ]
    renderer = Renderer()
    script = ExpressionScript(seed=2, neutral_hold=0.0, duration=60)
    times: dict[tuple[str, str], list[float]] = {}
    for i in range(n + 10):
        t = i / 60
        for v in views:
            v.update(script.params(t), t, head_rows(t))
        win.switch_to()
        begin_frame(clear=False)
        for side, vp in (("full", size), ("tiny", 8)):
            for k, v in enumerate(views):
                gl.glViewport(k * size, 0, vp, vp)
                gl.glFinish()
                c0, t0 = time.process_time(), time.thread_time()
                v.draw(renderer)
                gl.glFinish()
                c1, t1 = time.process_time(), time.thread_time()
                if i >= 10:
                    times.setdefault((v.name, side), []).append((c1 - c0) * 1e3)
                    if side == "full":
                        times.setdefault((v.name, "thread"), []).append((t1 - t0) * 1e3)
        win.flip()
    win.close()
    med = {k: float(np.median(x)) for k, x in times.items()}
    return [(v.name, med[(v.name, "thread")], med[(v.name, "full")], med[(v.name, "tiny")]) for v in views]


def export_revision(ref: str, into: Path) -> Path:
    """The tree of git revision ``ref`` of this repository, exported into ``into``."""
    import subprocess
    import tarfile

    root = Path(__file__).resolve().parents[1]
    data = subprocess.run(["git", "-C", str(root), "archive", ref], capture_output=True, check=True).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(into, filter="data")
    return into


def render_in(tree: Path | None, size: int, grid: int, n: int) -> dict:
    """:func:`bench_render` in a child process on ``tree``'s client (None: this tree's)."""
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ)
    env.setdefault("LP_NUM_THREADS", "1")
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    here = str(Path(__file__).parent)
    code = (
        f"import json, sys; sys.path.insert(0, {here!r}); import bench_client as b; "
        f"print(json.dumps(b.bench_render({size}, {grid}, {n})))"
    )
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def _pct(values) -> str:
    p50, p99 = np.percentile(values, [50, 99])
    return f"{p50:6.2f} / {p99:6.2f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--size", type=int, default=512, help="pixels per face")
    ap.add_argument("--grid", type=int, default=80)
    ap.add_argument("--rounds", type=int, default=3, help="turns of the render measurement (default 3)")
    ap.add_argument("--baseline", metavar="REF", help="also measure the client of this git revision")
    ap.add_argument("--layers", action="store_true", help="only: where each face's drawing goes (3.)")
    a = ap.parse_args(argv)
    if a.layers:
        import os

        rows = bench_layers(a.size, a.grid, a.frames)
        print(
            f"drawing each face, {a.size}x{a.size}, LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS')}, "
            f"load average {os.getloadavg()[0]:.1f}, {a.frames} frames, CPU ms p50:"
        )
        print("  face      calling thread   all threads   all threads, 8x8 viewport (no fill)")
        for name, thread, full, tiny in rows:
            print(f"  {name:8s}  {thread:8.2f}         {full:8.2f}      {tiny:8.2f}")
        return 0
    ours, base, n_lines, n_nodes, err = bench_morph(a.grid, a.frames)
    print(f"morph update, detail {a.grid} ({n_nodes} nodes), {n_lines} lines:")
    print(f"  precomputed weights (client): {ours * 1e3:7.3f} ms/frame   (aim <= 2 ms)")
    print(
        f"  direct evaluation (baseline): {base * 1e3:7.3f} ms/frame   "
        f"ratio {base / ours:5.1f}x   max difference {err:.1e} px"
    )
    import os
    import tempfile

    trees: dict[str, Path | None] = {"this tree": None}
    tmp = None
    if a.baseline:
        tmp = tempfile.TemporaryDirectory(prefix="facecast-baseline-")
        trees[f"baseline {a.baseline}"] = export_revision(a.baseline, Path(tmp.name))
    results: dict[str, list[dict]] = {k: [] for k in trees}
    # In turns, so that a busy spell of the shared machine falls on both alike.
    for _ in range(a.rounds):
        for name, tree in trees.items():
            results[name].append(render_in(tree, a.size, a.grid, a.frames // a.rounds))
    first = results["this tree"][0]
    print(
        f"render budget, both faces {2 * a.size}x{a.size} offscreen, {first['renderer']}, "
        f"LP_NUM_THREADS={first['threads']}, load average {os.getloadavg()[0]:.1f} "
        f"({os.cpu_count()} CPUs), {a.frames} frames each in {a.rounds} turns:"
    )
    print(
        "  tree                  frame wall p50 / p99   frame CPU p50 / p99   update CPU p50   "
        "draw CPU p50   display rate   (a bare cleared frame: wall ms)"
    )
    for name, runs in results.items():

        def cat(kind, part, runs=runs):
            return np.concatenate([r[kind][part] for r in runs])

        fps = np.mean([r["fps"] for r in runs])
        print(
            f"  {name:20s}  {_pct(cat('wall', 'frame'))} ms    {_pct(cat('cpu', 'frame'))} ms    "
            f"{np.median(cat('cpu', 'update')):6.2f} ms       {np.median(cat('cpu', 'draw')):6.2f} ms     "
            f"{fps:6.1f} /s       ({np.mean([r['clear_ms'] for r in runs]):.2f})"
        )
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
