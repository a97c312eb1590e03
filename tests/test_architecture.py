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
# What only the tests, the scripts and the demo use: no runtime package imports these.
TOOLING = ("facecast_devtools", "facecast_demo")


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
    mods = _sources(*PACKAGES, *(t for t in TOOLING if (ROOT / t).is_dir()))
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


def test_the_clients_inputs_build_none_of_its_playback():
    """Data flows one way: inputs bring events, animation_client.composition builds players."""
    bad = [
        f"{name} imports {imported}"
        for name, path in _sources("animation_client").items()
        if name.startswith("animation_client.input")
        for imported in _imports(path, name)
        if imported.startswith(("animation_client.playback", "animation_client.composition"))
    ]
    assert bad == []


# The one module of a sans-I/O layer that runs it on an event loop (like aioquic's asyncio/).
LOOP_ADAPTERS = ("protocol.session_asyncio",)


@pytest.mark.parametrize(
    "layer, forbidden",
    [
        ("protocol", ("tracker_server", "animation_client", "interop", "pyglet", "cv2", "asyncio", "socket")),
        ("facecast_common", ("tracker_server", "animation_client", "interop", *TOOLING)),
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
        # a client-only install has no tracker (nor numba): the demo composes the two outside
        ("animation_client", ("tracker_server", *TOOLING)),
        ("tracker_server", TOOLING),
    ],
)
def test_lower_layers_do_not_import_higher_ones(layer, forbidden):
    top = layer.split(".")[0]
    bad = []
    for name, path in _sources(top).items():
        if name != layer and not name.startswith(layer + "."):
            continue
        for imported in _imports(path, name):
            if name in LOOP_ADAPTERS and imported == "asyncio":
                continue
            if any(imported == f or imported.startswith(f + ".") for f in forbidden):
                bad.append(f"{name} imports {imported}")
    assert bad == []


def test_only_the_clients_gl_layer_imports_pyglets_gl():
    bad = [
        f"{name} imports {m}"
        for name, path in _sources("animation_client").items()
        if name != "animation_client.gl" and not name.startswith("animation_client.gl.")
        for m in _imports(path, name)
        if m == "pyglet.gl" or m.startswith("pyglet.gl.")
    ]
    assert bad == []


def test_every_shared_module_is_used_at_run_time():
    """facecast_common holds what the applications run; the tools of tests and benchmarks live apart."""
    used = set()
    for top in ("protocol", "interop", "tracker_server", "animation_client"):
        for name, path in _sources(top).items():
            used |= _imports(path, name)
    shared = {name for name in _sources("facecast_common") if name != "facecast_common"}
    assert sorted(shared - used) == []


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


def test_tests_import_their_helpers_by_bare_name():
    # pytest puts tests/ (no __init__.py) on the path, from a fresh clone as from the suite's
    # command; ``tests.x`` would load a second copy of a helper module imported bare elsewhere.
    bad = [
        f"{path.name} imports {m}"
        for path in _python_files("tests")
        for m in _imports(path, "tests." + path.stem)
        if m == "tests" or m.startswith("tests.")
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


# ---------------------------------------------------------------------------- the command line
# argparse, flag declarations and reads of a parsed command line belong to the
# command-line layers; below them everything takes typed values (ServeOptions,
# ClientOptions, OutputSpec, NatsCredentials, ...), and nothing imports a cli module.

FLAG_CALLS = {"add_argument", "add_argument_group", "add_mutually_exclusive_group", "add_subparsers"}
NAMESPACE_NAMES = {"args", "ns", "namespace"}
# The demo composes both applications from above their command lines.
ABOVE_CLI = ("facecast_demo",)


def _is_cli_layer(name: str) -> bool:
    """A command-line module: in a ``cli`` package or named ``cli``, an ``options`` module
    (a parsed command line made into frozen options) or a ``__main__``."""
    parts = name.split(".")
    return "cli" in parts or parts[-1] in ("options", "__main__")


def _is_entry_point(tree: ast.Module) -> bool:
    """A ``python -m`` shim: nothing but a docstring, imports and the ``__main__`` guard."""
    for node in tree.body:
        if isinstance(node, ast.Import | ast.ImportFrom):
            continue
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            continue
        if isinstance(node, ast.Raise):  # raise SystemExit(main())
            continue
        if isinstance(node, ast.If) and "__name__" in ast.unparse(node.test):
            continue
        return False
    return True


def _command_line_uses(tree: ast.Module) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import) and any(a.name == "argparse" for a in node.names):
            found.append((node.lineno, "imports argparse"))
        elif isinstance(node, ast.ImportFrom) and node.module == "argparse":
            found.append((node.lineno, "imports argparse"))
        elif isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Attribute) and f.attr in FLAG_CALLS:
                found.append((node.lineno, f"declares a flag ({f.attr})"))
            elif (
                isinstance(f, ast.Name)
                and f.id == "getattr"
                and node.args
                and isinstance(node.args[0], ast.Name)
                and node.args[0].id in NAMESPACE_NAMES
            ):
                found.append((node.lineno, f"reads getattr({node.args[0].id}, ...)"))
        elif (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in NAMESPACE_NAMES
        ):
            found.append((node.lineno, f"reads {node.value.id}.{node.attr}"))
    return found


def test_the_command_line_is_parsed_only_in_the_cli_layers():
    bad = []
    for name, path in _sources(*PACKAGES).items():
        if _is_cli_layer(name) or name.startswith(ABOVE_CLI):
            continue
        tree = ast.parse(path.read_text(), str(path))
        bad += [f"{name}:{line} {what}" for line, what in _command_line_uses(tree)]
    assert bad == []


def test_the_command_line_finder_finds_flags_and_namespace_reads():
    tree = ast.parse(
        "import argparse\n"
        "def f(p, args):\n"
        "    p.add_argument('--x')\n"
        "    return getattr(args, 'x', None) or args.y\n"
    )
    assert sorted(w for _, w in _command_line_uses(tree)) == [
        "declares a flag (add_argument)",
        "imports argparse",
        "reads args.y",
        "reads getattr(args, ...)",
    ]


def test_no_layer_below_the_command_line_imports_a_cli_module():
    mods = _sources(*PACKAGES)
    cli_modules = {m for m in mods if "cli" in m.split(".")}
    bad = []
    for name, path in mods.items():
        if _is_cli_layer(name) or name.startswith(ABOVE_CLI):
            continue
        if _is_entry_point(ast.parse(path.read_text(), str(path))):
            continue
        bad += [f"{name} imports {m}" for m in sorted(_imports(path, name) & cli_modules)]
    assert bad == []


FILE_READS = {"open", "read_bytes", "read_text", "write_bytes", "write_text"}


def test_protocol_reads_no_files():
    # Key and credential files are the caller's to read (facecast_common.key_files,
    # facecast_common.cli): the protocol takes bytes, sans-I/O.
    bad = []
    for path in _python_files("protocol"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Call):
                f = node.func
                called = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
                if called in FILE_READS:
                    bad.append(f"{path.name}:{node.lineno} calls {called}")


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
