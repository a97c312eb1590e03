"""Mutated input files through the real commands: a result (exit 0) or one error line
(exit 2), within a time bound, never a traceback or a hang. The in-process fuzz tests
(test_file_inputs.py) cover many more inputs per format; these prove the commands' edges."""

from __future__ import annotations

import random
import subprocess
import time

import cv2
import numpy as np
import pytest
from client_support import PY, ROOT, jaw, neutral_params, run_client, write_stream

N_PER_FORMAT = 3
TIME_BOUND = 60.0


def mutate(data: bytes, rng: random.Random) -> bytes:
    b = bytearray(data)
    kind = rng.choice(["flip", "cut", "splice", "digits"])
    if kind == "flip":
        for _ in range(rng.randint(1, 12)):
            b[rng.randrange(len(b))] = rng.randrange(256)
    elif kind == "cut":
        b = b[: rng.randrange(len(b))]
    elif kind == "splice":
        i = rng.randrange(len(b))
        b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 64)))
    else:  # an absurd number where a number was
        i = rng.randrange(len(b))
        b[i:i] = rng.choice([b"1" * 400, b"1e-300", b"1e309", b"-0", b"[[[[[[[["])
    return bytes(b)


def check(r, tool):
    assert r.returncode in (0, 2), (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    errors = [x for x in r.stderr.splitlines() if x.startswith(f"{tool}") and "error:" in x]
    if r.returncode == 2:
        assert len(errors) == 1, r.stderr[-2000:]
        assert len(errors[0]) < 600


def timed(fn, *args, **kwargs):
    """fn(*args, **kwargs), asserting it returned within TIME_BOUND."""
    t0 = time.monotonic()
    r = fn(*args, **kwargs)
    assert time.monotonic() - t0 < TIME_BOUND
    return r


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    d = tmp_path_factory.mktemp("good")
    write_stream(d / "s.stream", [(0.3, neutral_params()), (0.3, jaw(0.6))])
    fap = d / "s.fap"
    r = subprocess.run(
        [PY, "-m", "tracker_server", "to-fap", str(d / "s.stream"), str(fap)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    (d / "c.toml").write_text(
        "[markers]\nhsv_low = [50, 120, 70]\nhsv_high = [74, 255, 255]\n"
        '[tracker]\nsmoothing = "one_euro"\nmax_dropped = 4\n'
    )
    video = d / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (64, 48))
    for _ in range(2):
        w.write(np.zeros((48, 64, 3), np.uint8))
    w.release()
    import shutil

    shutil.copy(ROOT / "animation_client" / "assets" / "default_face.json", d / "p.json")
    return d


def _cases(good, name, n=N_PER_FORMAT):
    rng = random.Random(f"cli-{name}")
    data = (good / name).read_bytes()
    return [mutate(data, rng) for _ in range(n)]


def test_mutated_stream_files_through_the_client_and_to_fap(good, tmp_path):
    for i, data in enumerate(_cases(good, "s.stream")):
        f = tmp_path / f"m{i}.stream"
        f.write_bytes(data)
        check(
            timed(run_client, "--stream", f, "--no-window", "--fast", timeout=TIME_BOUND),
            "animation-client",
        )
        check(
            timed(
                subprocess.run,
                [PY, "-m", "tracker_server", "to-fap", str(f), str(tmp_path / f"m{i}.fap")],
                cwd=ROOT,
                capture_output=True,
                text=True,
                timeout=TIME_BOUND,
            ),
            "tracker-server",
        )


def test_mutated_fap_files_through_the_client(good, tmp_path):
    for i, data in enumerate(_cases(good, "s.fap")):
        f = tmp_path / f"m{i}.fap"
        f.write_bytes(data)
        check(
            timed(run_client, "--fap", f, "--no-window", "--fast", timeout=TIME_BOUND),
            "animation-client",
        )


def test_mutated_points_files_through_the_client(good, tmp_path):
    for i, data in enumerate(_cases(good, "p.json")):
        f = tmp_path / f"m{i}.json"
        f.write_bytes(data)
        check(
            timed(
                run_client,
                "--stream",
                good / "s.stream",
                "--headless",
                "--fast",
                "--frames",
                2,
                "--face",
                "morph",
                "--points",
                f,
                "--size",
                64,
                timeout=TIME_BOUND,
            ),
            "animation-client",
        )


def test_mutated_configs_through_track(good, tmp_path):
    for i, data in enumerate(_cases(good, "c.toml")):
        f = tmp_path / f"m{i}.toml"
        f.write_bytes(data)
        check(
            timed(
                subprocess.run,
                [
                    PY,
                    "-m",
                    "tracker_server",
                    "track",
                    str(good / "v.avi"),
                    "--config",
                    str(f),
                    "--jsonl",
                    str(tmp_path / "o.jsonl"),
                ],
                cwd=ROOT,
                capture_output=True,
                text=True,
                timeout=TIME_BOUND,
            ),
            "tracker-server",
        )
