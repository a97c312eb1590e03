"""What would be published works: build the wheel and sdist, install the wheel in a fresh venv, run it.

The fresh venv gets facecast only from the wheel (installed with --no-deps,
from a folder outside the source tree, no PYTHONPATH); its third-party
dependencies are borrowed from this environment's site-packages through a
path line, so the test needs no network and no second copy of OpenCV. A
path line does not run that folder's .pth files, so this environment's
editable install of facecast stays invisible to the fresh one (checked).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from packaging.requirements import Requirement
from tracker_support import draw, face_points, posed

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = (
    "protocol",
    "facecast_common",
    "interop",
    "tracker_server",
    "animation_client",
    "facecast_devtools",
    "facecast_demo",
)
# What a client-only install must run: the client and what it stands on.
CLIENT = ("animation_client", "protocol", "interop", "facecast_common")

pytestmark = pytest.mark.slow


def run(cmd, env_extra=None, **kw):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env.update(env_extra or {})
    p = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=300, env=env, **kw)
    assert p.returncode == 0, f"{cmd} failed ({p.returncode}):\n{p.stdout[-2000:]}\n{p.stderr[-3000:]}"
    return p


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(wheel, sdist) built from a copy of the source tree (the tree itself stays clean)."""
    src = tmp_path_factory.mktemp("src")
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in PACKAGES:
        shutil.copytree(ROOT / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    dist = tmp_path_factory.mktemp("dist")
    run([sys.executable, "-m", "build", "--no-isolation", "--sdist", "--wheel", "--outdir", dist, src])
    [wheel] = dist.glob("facecast-*.whl")
    [sdist] = dist.glob("facecast-*.tar.gz")
    return wheel, sdist


def test_the_wheel_and_sdist_hold_every_package_the_assets_and_the_commands(built):
    wheel, sdist = built
    names = zipfile.ZipFile(wheel).namelist()
    for pkg in PACKAGES:
        assert f"{pkg}/__init__.py" in names
    assert "interop/vtube_studio.py" in names and "tracker_server/capture/backend.py" in names
    assert "animation_client/assets/default_face.png" in names
    [ep] = [n for n in names if n.endswith("entry_points.txt")]
    entry = zipfile.ZipFile(wheel).read(ep).decode()
    assert "tracker-server = tracker_server.cli:main" in entry
    assert "animation-client = animation_client.cli:main" in entry
    [meta] = [n for n in names if n.endswith("METADATA")]
    requires = zipfile.ZipFile(wheel).read(meta).decode()
    for dep in ("websockets", "python-osc", "cv2-enumerate-cameras", "opencv-contrib-python-headless"):
        assert f"Requires-Dist: {dep}" in requires
    members = tarfile.open(sdist).getnames()
    assert any(m.endswith("/interop/ifacialmocap.py") for m in members)


def test_the_installed_wheel_runs_its_commands_and_tracks_a_video(built, tmp_path):
    wheel, _ = built
    venv = tmp_path / "fresh"
    run([sys.executable, "-m", "venv", "--without-pip", venv])
    py = venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    fresh_site = Path(
        run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip()
    )
    # Dependencies only: this environment's site-packages as a plain path.
    (fresh_site / "borrowed_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            py,
            "install",
            "--no-deps",
            "--no-index",
            "--disable-pip-version-check",
            "-q",
            wheel,
        ]
    )
    work = tmp_path / "elsewhere"
    work.mkdir()
    where = run(
        [
            py,
            "-c",
            "import json, interop, tracker_server, animation_client, protocol; "
            "print(json.dumps([m.__file__ for m in (interop, tracker_server, animation_client, "
            "protocol)]))",
        ],
        cwd=work,
    )
    for f in json.loads(where.stdout):
        assert Path(f).is_relative_to(venv), f  # from the wheel, not the source tree
    bindir = py.parent
    for cmd in ("tracker-server", "animation-client"):
        exe = bindir / (cmd + (".exe" if os.name == "nt" else ""))
        out = run([exe, "--help"], cwd=work).stdout
        assert "usage:" in out
    assert "--vmc-out" in run([bindir / "tracker-server", "serve", "--help"], cwd=work).stdout
    # A short track from the installed command.
    size = (320, 240)
    video = work / "face.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, size)
    n0 = face_points(size)
    for i in range(8):
        w.write(draw(posed(n0, shift=(i * 0.7, 0)), size, visible=np.ones(14, bool), noise=1.0, seed=i))
    w.release()
    run([bindir / "tracker-server", "track", video, "--jsonl", work / "out.jsonl"], cwd=work)
    rows = [json.loads(line) for line in (work / "out.jsonl").read_text().splitlines()]
    assert [r["frame"] for r in rows] == list(range(8))
    assert rows[0]["status"] == "calibrated" and all(r["status"] == "tracked" for r in rows[1:])


def _needed_distributions(requires: list[str]) -> set[str]:
    """Every distribution a wheel's base requirements pull in, walked through this environment
    (markers evaluated here, extras followed only where a requirement names them)."""
    from importlib import metadata

    seen: set[str] = set()
    todo = [(Requirement(r), "") for r in requires]
    while todo:
        req, extra = todo.pop()
        if req.marker is not None and not req.marker.evaluate({"extra": extra}):
            continue
        name = req.name.lower().replace("_", "-")
        key = name + "[" + ",".join(sorted(req.extras)) + "]"
        if key in seen:
            continue
        seen.add(key)
        for sub in metadata.requires(req.name) or []:
            for e in sorted(req.extras) or [""]:
                todo.append((Requirement(sub), e))
    return {k.split("[")[0] for k in seen}


def _link_distributions(names: set[str], site: Path) -> None:
    """Symlink each installed distribution's top-level files into ``site`` (no copies)."""
    from importlib import metadata

    for name in sorted(names):
        dist = metadata.distribution(name)
        tops = {Path(f).parts[0] for f in dist.files or [] if not str(f).startswith("..")}
        for top in sorted(tops):
            target = site / top
            if not target.exists() and top != "__pycache__":
                target.symlink_to(Path(str(dist.locate_file(top))))


@pytest.mark.skipif(os.name == "nt", reason="links the dependencies with symlinks")
def test_the_client_installs_and_runs_without_the_tracker_dependencies(built, tmp_path):
    """The wheel's base requirements alone run the client: no numba, no camera libraries."""
    wheel, _ = built
    [meta] = [n for n in zipfile.ZipFile(wheel).namelist() if n.endswith("METADATA")]
    lines = zipfile.ZipFile(wheel).read(meta).decode().splitlines()
    requires = [ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("Requires-Dist:")]
    needed = _needed_distributions(requires)
    assert "numba" not in needed and "simplejpeg" not in needed and "pyglet" in needed
    venv = tmp_path / "client"
    run([sys.executable, "-m", "venv", "--without-pip", venv])
    py = venv / "bin/python"
    site = Path(run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    _link_distributions(needed, site)
    run([sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--no-index", "-q", wheel])
    work = tmp_path / "elsewhere"
    work.mkdir()
    modules = sorted(
        ".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        for p in (ROOT / "animation_client").rglob("*.py")
        if "__pycache__" not in p.parts and p.name != "__main__.py"
    )
    probe = (
        "import importlib, json, sys\n"
        "for m in json.loads(sys.argv[1]):\n"
        "    importlib.import_module(m)\n"
        "for m in ('numba', 'simplejpeg'):\n"
        "    try:\n"
        "        importlib.import_module(m)\n"
        "    except ImportError:\n"
        "        pass\n"
        "    else:\n"
        "        raise SystemExit(m + ' is importable in a client-only install')\n"
        "import animation_client\n"
        "print(animation_client.__file__)\n"
    )
    env = {"PYGLET_HEADLESS": "1"}
    out = run([py, "-c", probe, json.dumps(modules)], cwd=work, env_extra=env).stdout
    assert Path(out.strip()).is_relative_to(venv)  # from the wheel, not the source tree
    assert "usage:" in run([venv / "bin/animation-client", "--help"], cwd=work).stdout
