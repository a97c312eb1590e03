"""The layering of docs/architecture.md, checked on the source: imports point one way.

Every module's imports are read with ``ast`` (at module level and inside
functions, since a lazy import is still a dependency), so the checks need no
display, camera or network and see the code exactly as it is committed.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("protocol", "facecast_common", "interop", "tracker_server", "animation_client")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _sources(*tops: str) -> dict[str, Path]:
    found = {}
    for top in tops:
        for path in sorted((ROOT / top).rglob("*.py")):
            if "__pycache__" not in path.parts:
                found[_module_name(path)] = path
    return found


def _imports(path: Path, name: str) -> set[str]:
    """Absolute names of everything ``path`` imports (relative imports resolved)."""
    is_package = path.name == "__init__.py"
    base = name.split(".") if is_package else name.split(".")[:-1]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                stem = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                mod = ".".join(stem + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            # ``from pkg import module`` depends on the module, not only on pkg
            out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def _graph() -> dict[str, set[str]]:
    mods = _sources(*PACKAGES)
    graph = {}
    for name, path in mods.items():
        graph[name] = {m for m in _imports(path, name) if m in mods and m != name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _is_package_init_edge(a: str, b: str) -> bool:
    # A package's __init__ re-exporting from its own modules, and those modules
    # importing a sibling through the package, is how Python packages work.
    return b.startswith(a + ".") or a.startswith(b + ".")


def test_no_import_cycles_between_modules():
    graph = _graph()
    pruned = {a: {b for b in deps if not _is_package_init_edge(a, b)} for a, deps in graph.items()}
    assert _cycles(pruned) == []


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


@pytest.mark.parametrize(
    "layer, forbidden",
    [
        ("protocol", ("tracker_server", "animation_client", "interop", "pyglet", "cv2", "asyncio", "socket")),
        ("facecast_common", ("tracker_server", "animation_client", "interop")),
        ("interop", ("tracker_server", "animation_client", "pyglet", "cv2")),
        (
            "tracker_server.vision",
            (
                "tracker_server.daemon",
                "tracker_server.capture",
                "tracker_server.cli",
                "tracker_server.synthetic",
                "asyncio",
                "socket",
                "pyglet",
            ),
        ),
        ("tracker_server.synthetic", ("tracker_server.daemon", "tracker_server.cli", "asyncio", "socket")),
        (
            "animation_client.faces",
            ("pyglet", "asyncio", "socket", "animation_client.gl", "animation_client.input"),
        ),
        ("animation_client.playback", ("pyglet", "asyncio", "socket", "animation_client.gl")),
    ],
)
def test_lower_layers_do_not_import_higher_ones(layer, forbidden):
    top = layer.split(".")[0]
    bad = []
    for name, path in _sources(top).items():
        if name != layer and not name.startswith(layer + "."):
            continue
        for imported in _imports(path, name):
            if any(imported == f or imported.startswith(f + ".") for f in forbidden):
                bad.append(f"{name} imports {imported}")
    assert bad == []


def _python_files(*tops: str) -> list[Path]:
    return [p for top in tops for p in sorted((ROOT / top).rglob("*.py")) if "__pycache__" not in p.parts]


def test_scripts_and_tests_do_not_import_each_other():
    bad = []
    for path in _python_files("scripts"):
        bad += [
            f"{path.name} imports {m}"
            for m in _imports(path, "scripts." + path.stem)
            if m == "tests" or m.startswith("tests.") or m.endswith("_support")
        ]
    test_modules = {p.stem for p in _python_files("tests")}
    script_modules = {p.stem for p in _python_files("scripts")} - test_modules
    for path in _python_files("tests"):
        bad += [
            f"{path.name} imports {m}"
            for m in _imports(path, "tests." + path.stem)
            if m == "scripts" or m.startswith("scripts.") or m.split(".")[0] in script_modules
        ]
    assert bad == []


def test_no_code_edits_sys_path():
    bad = []
    for path in _python_files(*PACKAGES, "scripts", "tests"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if (
                isinstance(node, ast.Attribute)
                and node.attr == "path"
                and isinstance(node.value, ast.Name)
                and node.value.id == "sys"
            ):
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert bad == []


def _documented_methods(tree: ast.Module) -> set[str]:
    """Names of the methods with a docstring in any class of the module (the base's counts)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef):
            for m in node.body:
                if isinstance(m, ast.FunctionDef | ast.AsyncFunctionDef) and ast.get_docstring(m):
                    out.add(m.name)
    return out


def test_every_public_name_of_protocol_has_a_docstring():
    missing = []
    for path in _python_files("protocol"):
        tree = ast.parse(path.read_text(), str(path))
        if not ast.get_docstring(tree):
            missing.append(f"{path.name} (module)")
        inherited = _documented_methods(tree)
        for node in tree.body:
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                continue
            if node.name.startswith("_"):
                continue
            if not ast.get_docstring(node):
                missing.append(f"{path.name}: {node.name}")
            if isinstance(node, ast.ClassDef):
                for m in node.body:
                    if (
                        isinstance(m, ast.FunctionDef | ast.AsyncFunctionDef)
                        and not m.name.startswith("_")
                        and not ast.get_docstring(m)
                        and m.name not in inherited
                    ):
                        missing.append(f"{path.name}: {node.name}.{m.name}")
    assert missing == []


# The tracking state belongs to vision: capture decodes what the tracker asks for and reads
# none of its attributes; the daemon is handed the bead colour (Pipeline.bead_colour()),
# it does not read the pipeline's colour bounds.
_TRACKING_STATE = {"searched", "prev_ref", "last", "window", "step", "compiled", "decoded", "read_outside"}


def _attribute_reads(path: Path) -> list[tuple[int, str]]:
    """(line, name) of every attribute read in ``path``: ``x.name`` and ``getattr(x, "name")``."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Attribute):
            out.append((node.lineno, node.attr))
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in ("getattr", "hasattr", "setattr")
            and len(node.args) >= 2
            and isinstance(node.args[1], ast.Constant)
            and isinstance(node.args[1].value, str)
        ):
            out.append((node.lineno, node.args[1].value))
    return out


def test_capture_reads_none_of_the_trackers_state():
    bad = [
        f"{path.relative_to(ROOT)}:{line} reads .{name}"
        for path in _python_files("tracker_server/capture")
        for line, name in _attribute_reads(path)
        if name in _TRACKING_STATE
    ]
    assert bad == []


def test_no_module_of_the_tracker_reaches_into_an_objects_dict():
    bad = [
        f"{path.relative_to(ROOT)}:{line}"
        for path in _python_files("tracker_server")
        for line, name in _attribute_reads(path)
        if name == "__dict__"
    ]
    assert bad == []


def test_the_daemon_is_handed_the_bead_colour_not_fishing_for_it():
    bad = [
        f"{path.relative_to(ROOT)}:{line} reads .{name}"
        for path in _python_files("tracker_server/daemon")
        for line, name in _attribute_reads(path)
        if name in ("bounds", "learned_bounds")
    ]
    assert bad == []
