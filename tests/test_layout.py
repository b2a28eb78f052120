"""Rules of the source layout (docs/architecture.md), read statically from the files.

Every import statement of ``core/`` and ``primas_addon/`` is read, also those inside
functions, and resolved to the module it loads; the tests then check that no import
cycle exists, that dependencies point one way (stages never import the synthetic-data
generators, only the commands that drive Blender import the add-on), that package
``__init__.py`` files hold no logic, that no source file outgrows ~600 lines and that
operators stay thin.
"""

import ast
from pathlib import Path

import pytest

from conftest import ROOT

PACKAGES = ("core", "primas_addon")

#: the stages of the pipeline: none may import the test-data generators, the demo or the CLI
STAGES = ("detect", "calibration", "reconstruct", "track", "rig", "formats", "live",
          "session", "rotor")

#: the shared vocabulary at the top of ``core`` (modules and the camera model)
SHARED = ("core.errors", "core.jit", "core.take", "core.camera")

#: the only modules of core that may import the add-on: the commands that drive Blender
BLENDER_COMMANDS = ("core.cli.render", "core.cli.demo")

#: the add-on's headless entry point, the one module those commands import
HEADLESS = "primas_blender.primas_addon.headless"

MAX_LINES = 600
MAX_EXECUTE_LINES = 15


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def source_files():
    for package in PACKAGES:
        yield from sorted((ROOT / package).rglob("*.py"))


def _absolute(module: str, is_package: bool, level: int, target: str | None) -> str:
    if level == 0:
        return target or ""
    base = module.split(".")
    if not is_package:
        base.pop()
    if level > 1:
        base = base[: len(base) - (level - 1)]
    return ".".join(base + ([target] if target else []))


def import_targets(path: Path, known: set[str]):
    """``(line, module)`` of every import in the file, top level or not; ``from X import y``
    counts as an import of ``X.y`` where that is a module. Relative imports that climb
    above ``core``/``primas_addon`` (the add-on's ``from .. import core``) are resolved
    as the extension package lays them out: the add-on beside ``core``."""
    module = module_name(path)
    is_package = path.name == "__init__.py"
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            target = _absolute(module, is_package, node.level, node.module)
            for alias in node.names:
                candidate = f"{target}.{alias.name}" if target else alias.name
                yield node.lineno, candidate if candidate in known else target


def import_graph() -> dict[str, dict[str, int]]:
    """module → {imported module of this checkout: line of the first such import}."""
    files = {module_name(p): p for p in source_files()}
    known = set(files)
    graph = {}
    for module, path in files.items():
        edges = {}
        for line, target in import_targets(path, known):
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != module:
                edges.setdefault(target, line)
        graph[module] = edges
    return graph


def find_cycles(graph) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each as one
    cycle through its modules."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(_cycle_in(graph, set(component)))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _cycle_in(graph, members) -> list[str]:
    """One cycle through the first of ``members`` (a breadth-first search back to it)."""
    start = min(members)
    paths = {start: [start]}
    queue = [start]
    while queue:
        v = queue.pop(0)
        for w in sorted(graph[v]):
            if w == start:
                return paths[v] + [start]
            if w in members and w not in paths:
                paths[w] = paths[v] + [w]
                queue.append(w)
    return sorted(members)


def _describe(graph, cycle) -> str:
    steps = [f"{a} (line {graph[a][b]}) -> {b}" for a, b in zip(cycle[:-1], cycle[1:], strict=True)]
    return "; ".join(steps)


@pytest.fixture(scope="module")
def graph():
    return import_graph()


def test_graph_sees_imports_inside_functions(graph):
    """The reader is not fooled by deferred imports (a check on the checker)."""
    assert any(
        isinstance(node, (ast.Import, ast.ImportFrom)) and node.col_offset > 0
        for p in source_files() for node in ast.walk(ast.parse(p.read_text()))
    )
    cycle = find_cycles({"a": {"b": 1}, "b": {"c": 2}, "c": {"a": 3}, "d": {"a": 4}})
    assert cycle == [["a", "b", "c", "a"]]


def test_no_import_cycle(graph):
    cycles = find_cycles(graph)
    assert not cycles, "import cycles: " + " | ".join(_describe(graph, c) for c in cycles)


def _closure(graph, start) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for w in graph.get(todo.pop(), ()):
            if w not in seen:
                seen.add(w)
                todo.append(w)
    return seen


def _in(module, prefixes) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


@pytest.mark.parametrize("stage", STAGES)
def test_stages_never_reach_generators_demo_or_cli(graph, stage):
    """No module of a stage imports ``synth``, ``demo`` or ``cli``, directly or through
    another module."""
    forbidden = ("core.synth", "core.demo", "core.cli", "primas_addon")
    modules = [m for m in graph if _in(m, [f"core.{stage}"])]
    assert modules, f"core/{stage}/ is missing"
    bad = {m: sorted(w for w in _closure(graph, m) if _in(w, forbidden)) for m in modules}
    bad = {m: w for m, w in bad.items() if w}
    assert not bad, f"stage modules that reach test-data generators, demo or CLI: {bad}"


def test_shared_modules_import_only_shared(graph):
    for module in (m for m in graph if _in(m, SHARED)):
        outside = [w for w in graph[module] if not _in(w, SHARED)]
        assert not outside, f"{module} (shared by every stage) imports {outside}"


def _imported_names(path: Path) -> set[str]:
    """Every ``module`` of ``import module`` and ``module.name`` of ``from module import
    name`` in the file (absolute names as written)."""
    tree = ast.parse(path.read_text())
    names = {f"{n.module}.{a.name}" for n in ast.walk(tree)
             if isinstance(n, ast.ImportFrom) and n.module for a in n.names}
    return names | {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}


def test_only_blender_commands_import_the_addon(graph):
    for module in (m for m in graph if _in(m, ["core"])):
        addon = [w for w in graph[module] if _in(w, ["primas_addon"])]
        assert not addon, f"{module} imports the add-on {addon}"
    for path in (ROOT / "core").rglob("*.py"):
        assert "spec_from_file_location" not in path.read_text(), f"{path} loads code by path"
        extension = [n for n in _imported_names(path) if _in(n, ["primas_blender"])]
        if module_name(path) not in BLENDER_COMMANDS:
            assert not extension, f"{path} imports the extension package: {extension}"
        else:
            other = [n for n in extension if not _in(n, [HEADLESS])]
            assert not other, f"{path} imports {other}: only {HEADLESS} is the entry point"


def test_blender_commands_use_the_headless_entry_point():
    """``primas render`` imports the entry point; ``primas demo`` through it."""
    render = ROOT / "core" / "cli" / "render.py"
    assert HEADLESS in _imported_names(render)
    assert "core.cli.render" in import_graph()["core.cli.demo"]
    assert (ROOT / (HEADLESS.replace("primas_blender.", "").replace(".", "/") + ".py")).is_file()


def test_addon_never_uses_the_command_line(graph):
    for module in (m for m in graph if _in(m, ["primas_addon"])):
        cli = [w for w in graph[module] if _in(w, ["core.cli"])]
        assert not cli, f"{module} imports the command line {cli}: call the core's API"


def test_package_inits_hold_no_logic():
    """Package ``__init__.py`` files: a docstring, imports and ``__all__`` (and
    ``core.__version__``) only."""
    for path in source_files():
        if path.name != "__init__.py":
            continue
        tree = ast.parse(path.read_text())
        for i, node in enumerate(tree.body):
            if i == 0 and isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
                continue
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            if isinstance(node, ast.Assign) and all(
                    isinstance(t, ast.Name) and t.id in ("__all__", "__version__")
                    for t in node.targets):
                continue
            pytest.fail(f"{path.relative_to(ROOT)}:{node.lineno} holds logic "
                        f"({type(node).__name__}); move it into a module of the package")


def test_no_source_file_outgrows_the_limit():
    files = [*source_files(), *sorted((ROOT / "tests").glob("*.py")),
             *sorted((ROOT / "benchmarks").glob("*.py"))]
    long = {str(p.relative_to(ROOT)): n for p in files
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"files over {MAX_LINES} lines: {long}"


def test_loose_modules_at_the_top_of_core_are_the_shared_ones():
    loose = sorted(p.stem for p in (ROOT / "core").glob("*.py") if p.stem != "__init__")
    assert loose == sorted(m.rpartition(".")[2] for m in SHARED
                           if (ROOT / "core" / (m.rpartition(".")[2] + ".py")).is_file())


def _operator_executes():
    for path in sorted((ROOT / "primas_addon").rglob("*.py")):
        tree = ast.parse(path.read_text())
        for cls in (n for n in ast.walk(tree) if isinstance(n, ast.ClassDef)):
            bases = [ast.unparse(b) for b in cls.bases]
            if not any(b.endswith("Operator") for b in bases):
                continue
            for fn in cls.body:
                if isinstance(fn, ast.FunctionDef) and fn.name == "execute":
                    yield f"{path.relative_to(ROOT)}:{cls.name}", fn


def _body_lines(fn) -> int:
    body = fn.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]
    return body[-1].end_lineno - body[0].lineno + 1 if body else 0


def test_operators_are_thin():
    """An operator's ``execute()`` gathers settings, calls the core and reports."""
    executes = list(_operator_executes())
    assert len(executes) > 10
    fat = {name: n for name, fn in executes if (n := _body_lines(fn)) > MAX_EXECUTE_LINES}
    assert not fat, f"execute() over {MAX_EXECUTE_LINES} lines: {fat}"


def test_names_say_what_a_thing_is():
    """Image runs (``detect/segments``) and body segments do not share a word."""
    stems = {p.stem for p in (ROOT / "core").rglob("*.py")}
    assert "segments" in stems
    assert not {s for s in stems if "segment" in s and s != "segments"}


def test_the_map_names_every_folder_and_module():
    """docs/architecture.md stays true: every package of core and every module of the
    stages' folders is named in it."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    for folder in sorted(p for p in (ROOT / "core").rglob("*") if p.is_dir()
                         and (p / "__init__.py").is_file()):
        rel = folder.relative_to(ROOT).as_posix()
        assert f"`{rel}/`" in text or f"{folder.name}/" in text, f"{rel}/ is not in the map"
    for stage in ("detect", "calibration", "reconstruct", "track", "rig"):
        for module in sorted((ROOT / "core" / stage).rglob("*.py")):
            if module.stem != "__init__":
                assert f"`{module.stem}`" in text or f"`{module.stem}.py`" in text or (
                    f"{module.stem}," in text), f"core/{stage}: {module.stem} is not in the map"
