"""The package's layout, kept by tests (STYLE.md, "Layout tests"): no import cycle between the
modules of ``src/`` (imports inside functions count; those under ``TYPE_CHECKING`` do not),
no function past :data:`MAX_LINES` lines, no private name imported from another package, and
the kernels free of configuration and I/O; and every module and package of ``epmflow`` in the
API reference."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "epmflow"
MAX_LINES = 120
"""The longest function allowed (lines, decorators excluded, docstring included)."""
LONGER = {("cli.py", "calibrate"): 130}
"""Functions allowed past :data:`MAX_LINES`, each with its own bound: a command's options."""
KERNELS = ("dynamics.py", "drive.py", "ledger.py", "threaded.py", "propagators", "steppers")
"""Modules that must not import the configuration, xarray, or the I/O modules (the GPU
stepper takes ``ConfigError`` for its one-line refusals; a material file is read in
:mod:`epmflow.material`, outside the kernels)."""


def _modules() -> dict[str, Path]:
    out = {}
    for f in PACKAGE.rglob("*.py"):
        parts = list(f.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


MODULES = _modules()


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(name: str) -> list[tuple[str, int, list[str]]]:
    """``(module, line, names)`` of every import in module ``name`` (resolved; the names
    imported from it), outside ``if TYPE_CHECKING:`` blocks."""
    path = MODULES[name]
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = []

    class Visitor(ast.NodeVisitor):
        def visit_If(self, node):
            if _is_type_checking(node.test):
                for child in node.orelse:
                    self.visit(child)
                return
            self.generic_visit(node)

        def visit_Import(self, node):
            for alias in node.names:
                found.append((alias.name, node.lineno, []))

        def visit_ImportFrom(self, node):
            base = package[:len(package) - node.level + 1] if node.level else []
            target = ".".join(base + ([node.module] if node.module else []))
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                found.append((sub if sub in MODULES else target, node.lineno, [alias.name]))

    Visitor().visit(ast.parse(path.read_text()))
    return found


def _graph() -> dict[str, set[str]]:
    return {m: {t for t, _, _ in _imports(m) if t in MODULES and t != m} for m in MODULES}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_cycle_finder_finds_a_cycle():
    """(What would make the next test pass vacuously: a finder that finds nothing.)"""
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_between_modules():
    graph = _graph()
    assert sum(map(len, graph.values())) > 100  # the graph was read (not an empty walk)
    cycles = _cycles(graph)
    assert not cycles, "import cycles (imports inside functions count): " + "; ".join(
        " <-> ".join(c) for c in cycles)


def test_no_function_is_too_long():
    long = []
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                bound = LONGER.get((str(path.relative_to(PACKAGE)), node.name), MAX_LINES)
                if n > bound:
                    long.append(f"{path.relative_to(SRC)}:{node.lineno} {node.name} ({n})")
    assert not long, f"functions over {MAX_LINES} lines: {long}"


def test_no_private_name_crosses_a_package():
    """A name another package imports is public (no leading underscore)."""
    crossing = []
    for name in MODULES:
        own = name.rsplit(".", 1)[0] if MODULES[name].name != "__init__.py" else name
        for target, line, names in _imports(name):
            if not target.startswith("epmflow") or target not in MODULES:
                continue
            home = target.rsplit(".", 1)[0] if MODULES[target].name != "__init__.py" \
                else target
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            if private and home != own:
                crossing.append(f"{name}:{line} imports {private} from {target}")
    assert not crossing, crossing


@pytest.mark.parametrize("kernel", KERNELS)
def test_kernels_import_no_configuration_and_no_io(kernel):
    forbidden = {"epmflow.config", "epmflow.io", "epmflow.checkpoints", "xarray",
                 "epmflow.cli", "epmflow.api"}
    names = [m for m in MODULES if m == f"epmflow.{kernel.removesuffix('.py')}"
             or m.startswith(f"epmflow.{kernel}.")]
    assert names
    bad = [(m, t) for m in names for t, _, _ in _imports(m)
           if t in forbidden and not (kernel == "steppers" and t == "epmflow.config"
                                      and m == "epmflow.steppers.gpu")]
    assert not bad, bad


def test_every_top_level_module_and_package_is_in_the_api_reference():
    """docs/api.md names the top-level modules and packages one by one (a package's page
    lists its own modules): a new module left out of it has no page at all."""
    text = (SRC.parent / "docs" / "api.md").read_text()
    listed = {line.strip() for line in text.splitlines() if line.strip().startswith("epmflow.")}
    top = {m for m in MODULES if m.count(".") == 1 and not m.endswith("__main__")}
    assert top - listed == set(), f"not in docs/api.md: {sorted(top - listed)}"
