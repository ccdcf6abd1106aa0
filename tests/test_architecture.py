"""The package's import graph: the sub-packages follow the data flow, imports only go down, nothing cycles.

The layering is stated once, here (:data:`LAYERS`); the README's table of the package is checked
against it. Every import is read from the source (module level and inside functions alike), so
that a lazy import cannot hide a dependency the layering forbids.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pincal

PACKAGE = Path(pincal.__file__).resolve().parent
README = Path(__file__).resolve().parents[1] / "README.md"

#: The layers of the data flow, lowest first, and the packages (or modules) in each. A module may
#: import from its own layer and the layers below.
LAYERS: dict[str, tuple[str, ...]] = {
    "foundation": ("pincal.exceptions", "pincal.io", "pincal.geometry", "pincal.robot_data"),
    "model": ("pincal.model",),
    "estimation": ("pincal.estimation",),
    "kinds": ("pincal.kinds",),
    "measurement": ("pincal.measurement",),
    "calibration": ("pincal.calibration",),
    "tasks": ("pincal.design", "pincal.compensation", "pincal.simulation"),
    "outputs": ("pincal.outputs",),
    "applications": ("pincal.cli", "pincal.demo", "pincal._command"),
}
ORDER = list(LAYERS)


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in PACKAGE.rglob("*.py")}


def _layer(module: str) -> str:
    for layer, members in LAYERS.items():
        if any(module == m or module.startswith(m + ".") for m in members):
            return layer
    raise AssertionError(f"module {module} is in no layer: add it to LAYERS in {__file__}")


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """Modules of pincal imported anywhere in ``path`` (the package's __init__ excluded)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            if name in modules and name != "pincal" and name.startswith("pincal"):
                out.add(name)
    return out


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    graph = {}
    for name, path in modules.items():
        if name == "pincal":
            continue
        deps = _imports(path, modules)
        # a package imports its own submodules (re-exports): not a dependency of the layering
        graph[name] = {d for d in deps if d != name and not d.startswith(name + ".")}
    return graph


def test_every_module_has_a_layer():
    """Each module of the package belongs to exactly one layer of the data flow."""
    for name in _graph():
        _layer(name)


def test_the_readme_table_is_the_layering():
    """The README's table of the package names every package of a layer under that layer, in order."""
    text = README.read_text()
    table = text[text.index("| layer |") :].split("\n\n")[0]
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in table.splitlines()[2:]]
    layer, seen = "", []
    for cells in rows:
        layer = cells[0] or layer
        for path in re.findall(r"`pincal/([\w/]+?)(?:\.py)?/?`", cells[2]):
            module = "pincal." + path.strip("/").replace("/", ".")
            seen.append((layer, module))
    assert seen, "the README has no table of the package"
    for layer, module in seen:
        assert _layer(module) == layer, f"README puts {module} under {layer}, the layering under {_layer(module)}"
    named = {m for _, m in seen}
    for members in LAYERS.values():
        for m in members:
            if m != "pincal.robot_data":
                assert m in named, f"the README's table does not name {m}"


def test_no_module_imports_from_a_higher_layer():
    """Each layer imports only from itself and the layers below (:data:`LAYERS`)."""
    bad = []
    for name, deps in _graph().items():
        for d in deps:
            if ORDER.index(_layer(d)) > ORDER.index(_layer(name)):
                bad.append(f"{name} ({_layer(name)}) -> {d} ({_layer(d)})")
    assert not bad, "; ".join(bad)


def test_import_graph_has_no_cycle():
    """No chain of imports leads a module back to itself (Tarjan's strongly connected components)."""
    graph = _graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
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
            if len(component) > 1 or v in graph.get(v, ()):
                cycles.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_the_graph_sees_lazy_imports(tmp_path):
    """The walker finds imports inside functions (a lazy import cannot hide a dependency)."""
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from pincal.calibration.identify import calibrate\n    return calibrate\n")
    assert _imports(f, _modules()) >= {"pincal.calibration.identify"}


#: Longest function of the package [lines]: a longer one is several steps that want names.
MAX_FUNCTION_LINES = 80


def test_no_function_is_longer_than_the_limit():
    """No function or method of the package is longer than MAX_FUNCTION_LINES lines."""
    long = []
    for name, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{name}.{node.name} ({n} lines)")
    assert not long, ", ".join(long)
