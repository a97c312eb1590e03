"""docs/architecture.md names only modules, packages and paths that exist.

Every code span of the page is read: a path (``tracker_server/cli/``) must exist,
a dotted name that starts with one of the project's packages
(``tracker_server.pipeline.Pipeline``) must resolve to a module and a name defined
in it, ``python -m X`` must name a module, and in the tree table a bare name
(``kernels``) or a short dotted one (``service.Daemon``) must be a module of that
row's package or a name defined in it. A module renamed or moved without its
page fails here.
"""

from __future__ import annotations

import ast
import re
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "architecture.md"
PACKAGES = {p.name for p in ROOT.iterdir() if (p / "__init__.py").is_file()}
# Folders of the repository that are not Python packages but that the page names by path.
FOLDERS = PACKAGES | {"tests", "scripts", "docs"}
SPAN = re.compile(r"`([^`]+)`")
IDENT = re.compile(r"[a-z_][a-z0-9_]*")
DOTTED = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)+")
PATH = re.compile(r"[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]*)+")


@cache
def _defined(path: Path) -> frozenset[str]:
    """Every name a module defines or imports, at any depth (classes, functions, methods, assignments)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            out.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            out.add(node.id)
        elif isinstance(node, ast.ImportFrom | ast.Import):
            out.update((a.asname or a.name).split(".")[0] for a in node.names)
    return frozenset(out)


def _module_file(parts: list[str], base: Path = ROOT) -> Path | None:
    where = base.joinpath(*parts)
    for candidate in (where.with_suffix(".py"), where / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _resolve(dotted: str, base: Path = ROOT) -> str | None:
    """None if ``dotted`` is a module, or a module and a name defined in it; else what is wrong."""
    parts = dotted.split(".")
    for n in range(len(parts), 0, -1):
        module = _module_file(parts[:n], base)
        if module is None:
            continue
        rest = parts[n:]
        if rest and rest[0] not in _defined(module):
            return f"{'.'.join(parts[:n])} defines no {rest[0]}"
        return None
    return f"no module {parts[0]}"


def _spans() -> list[tuple[int, str]]:
    return [(i, s) for i, line in enumerate(DOC.read_text().splitlines(), 1) for s in SPAN.findall(line)]


def _stale_paths_and_names() -> list[str]:
    bad = []
    for lineno, span in _spans():
        if span.startswith("python -m "):
            module = span.split()[2]
            if _module_file(module.split(".")) is None:
                bad.append(f"line {lineno}: `{span}`: no module {module}")
        elif PATH.fullmatch(span):
            first = span.split("/")[0]
            checked = span.rstrip("/") if first in FOLDERS else first
            if not (ROOT / checked).exists():
                bad.append(f"line {lineno}: `{span}`: no {checked}")
        elif DOTTED.fullmatch(span) and span.split(".")[0] in PACKAGES:
            if (why := _resolve(span)) is not None:
                bad.append(f"line {lineno}: `{span}`: {why}")
    return bad


def _stale_table_names() -> list[str]:
    """Bare and short dotted names in each tree-table row, against that row's package."""
    bad = []
    for lineno, line in enumerate(DOC.read_text().splitlines(), 1):
        cells = line.split("|")
        if not line.startswith("| `") or len(cells) < 4:
            continue
        [where] = SPAN.findall(cells[1])
        home = ROOT / where.rstrip("/")
        if home.suffix == ".py":
            files, modules = [home], set()
        elif (home / "__init__.py").is_file():
            files = sorted(p for p in home.rglob("*.py") if "__pycache__" not in p.parts)
            modules = {p.stem for p in home.glob("*.py")} | {p.name for p in home.iterdir() if p.is_dir()}
        else:
            continue  # not a Python package (web/): its paths are checked above
        defined = set().union(*(_defined(f) for f in files))
        for span in SPAN.findall("|".join(cells[2:])):
            first = span.split(".")[0]
            if IDENT.fullmatch(span):
                if span not in modules and span not in defined and span not in PACKAGES:
                    bad.append(f"line {lineno}: `{span}` is no module of {where} nor a name in it")
            elif DOTTED.fullmatch(span) and first in modules and home.is_dir():
                if (why := _resolve(span, home)) is not None:
                    bad.append(f"line {lineno}: `{span}` in {where}: {why}")
    return bad


def test_every_module_path_and_package_the_page_names_exists():
    assert _stale_paths_and_names() == []


def test_every_name_in_the_tree_table_is_in_its_package():
    assert _stale_table_names() == []


@pytest.mark.parametrize(
    "dotted, wrong",
    [
        ("tracker_server.pipeline.Pipeline", False),
        ("tracker_server.pipeline", False),
        ("tracker_server.pipeline.NoSuchThing", True),
        ("tracker_server.no_such_module", True),
    ],
)
def test_the_resolver_tells_a_stale_name_from_a_real_one(dotted, wrong):
    assert (_resolve(dotted) is not None) == wrong
