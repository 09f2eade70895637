"""The import layers of src/twoview are one-way and no modules import each other in a cycle.

Every import statement counts: module level, inside functions, under ``TYPE_CHECKING`` or
``try``, relative or absolute, and a string constant naming a twoview module or object (a
Hydra ``_target_``, ``importlib.import_module``). A module may import its own layer and the
layers below it, never one above.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "twoview"

LAYERS = ("twoview", "errors", "ops", "geometry", "metrics", "data", "losses", "models",
          "estimators", "evaluation", "report", "lit", "runner", "demo")
"""Bottom to top. ``twoview`` is the package's own ``__init__`` (config resolvers, no
twoview import); ``errors`` holds :class:`~twoview.errors.UsageError`, which every layer may
raise; ``losses`` sits below ``models`` because the grad-RANSAC baseline's loss
subclasses :class:`twoview.losses.TwoViewLoss`; ``demo`` is an entry point, like train.py
and eval.py outside the package."""

@dataclass(frozen=True)
class Edge:
    """One import: ``source`` imports ``target`` at ``line`` (``where`` says how)."""

    source: str
    target: str
    line: int
    where: str

    def __str__(self) -> str:
        return f"{self.source} -> {self.target} ({self.where}, line {self.line})"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES: dict[str, Path] = {_module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def _resolve(name: str) -> str | None:
    """The module a dotted twoview name lives in: the longest prefix that is a module."""
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        candidate = ".".join(parts[:end])
        if candidate in MODULES:
            return candidate
    return None


class _Imports(ast.NodeVisitor):
    """Collects the twoview imports of one module, with where each one sits."""

    def __init__(self, module: str, is_package: bool) -> None:
        self.module, self.is_package = module, is_package
        self.context: list[str] = []
        self.found: list[tuple[str, int, str]] = []

    def _where(self) -> str:
        return self.context[-1] if self.context else "module level"

    def _add(self, name: str, line: int) -> None:
        if name == "twoview" or name.startswith("twoview."):
            self.found.append((name, line, self._where()))

    def _scoped(self, node: ast.AST, label: str) -> None:
        self.context.append(label)
        self.generic_visit(node)
        self.context.pop()

    def visit_FunctionDef(self, node: ast.FunctionDef) -> None:
        self._scoped(node, f"inside {node.name}()")

    visit_AsyncFunctionDef = visit_FunctionDef  # noqa: N815

    def visit_If(self, node: ast.If) -> None:
        test = ast.unparse(node.test)
        if "TYPE_CHECKING" in test:
            self._scoped(node, "under TYPE_CHECKING")
        else:
            self.generic_visit(node)

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self._add(alias.name, node.lineno)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.level:
            base = self.module.split(".")
            if not self.is_package:
                base = base[:-1]
            base = base[: len(base) - (node.level - 1)]
            origin = ".".join(base + ([node.module] if node.module else []))
        else:
            origin = node.module or ""
        for alias in node.names:
            # ``from pkg import sub`` imports the submodule pkg.sub when there is one
            full = f"{origin}.{alias.name}"
            self._add(full if full in MODULES else origin, node.lineno)

    def visit_Constant(self, node: ast.Constant) -> None:
        if isinstance(node.value, str) and node.value.startswith("twoview.") and all(
                part.isidentifier() for part in node.value.split(".")):
            self._add(node.value, node.lineno)


def _edges() -> Iterator[Edge]:
    for module, path in MODULES.items():
        visitor = _Imports(module, path.name == "__init__.py")
        visitor.visit(ast.parse(path.read_text(), filename=str(path)))
        for name, line, where in visitor.found:
            target = _resolve(name)
            if target is None:
                raise AssertionError(f"{module} imports {name} (line {line}), which is not "
                                     "a module of src/twoview")
            if target != module:
                yield Edge(module, target, line, where)


EDGES = list(dict.fromkeys(_edges()))  # one edge per statement, not per imported name


def _cycles(edges: list[Edge]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for e in edges:
        graph[e.source].add(e.target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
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
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_walk_sees_the_package() -> None:
    """The walk finds the modules and the kinds of import the layer rules are about."""
    assert {"twoview", "twoview.ops", "twoview.runner", "twoview.report"} <= MODULES.keys()
    assert len(EDGES) > 50
    assert any(e.source == "twoview.lit.end2end" and e.target.startswith("twoview.metrics")
               for e in EDGES)


def test_every_module_has_a_layer() -> None:
    unplaced = sorted(m for m in MODULES if _layer(m) not in LAYERS)
    assert not unplaced, f"modules outside the layer order {LAYERS}: {unplaced}"


def test_no_import_points_up_a_layer() -> None:
    rank = {name: i for i, name in enumerate(LAYERS)}  # unplaced modules: see the test above
    upward = [e for e in EDGES if rank.get(_layer(e.target), -1) > rank.get(_layer(e.source),
                                                                             len(LAYERS))]
    order = " <- ".join(LAYERS)
    assert not upward, f"imports against the layer order {order}:\n" + "\n".join(
        f"  {e}" for e in upward)


def test_no_import_cycles() -> None:
    cycles = list(_cycles(EDGES))
    detail = []
    for component in cycles:
        members = set(component)
        detail += [f"  {e}" for e in EDGES if e.source in members and e.target in members]
    assert not cycles, "import cycles:\n" + "\n".join(detail)


@pytest.mark.parametrize("code, expected", [
    ("from twoview.lit import loading", "twoview.geometry.x -> twoview.lit"),
    ("def f():\n    from twoview.lit.end2end import EndToEndModule",
     "inside f()"),
    ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from twoview.report import R",
     "under TYPE_CHECKING"),
    ("cfg = {'_target_': 'twoview.models.GeometryHead'}", "twoview.geometry.x -> twoview.models"),
])
def test_the_walk_catches_each_kind_of_upward_import(code: str, expected: str) -> None:
    """What the rules would print for a geometry module that imports upward."""
    visitor = _Imports("twoview.geometry.x", False)
    visitor.visit(ast.parse(code))
    edges = [Edge("twoview.geometry.x", _resolve(n) or n, line, where)
             for n, line, where in visitor.found]
    assert len(edges) == 1 and expected in str(edges[0]), edges
