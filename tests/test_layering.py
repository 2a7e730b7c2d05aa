"""The packages form layers, train.py -> agents -> crazyflow_envs -> sim, read from the source (nothing is imported).

Every import counts for the layers, including those inside functions (a lazy import is still a
dependency: `crazyflow_envs` importing `agents` lazily made `record --policy RUN` need the train
extra). For cycles, the imports that run when a module is imported count (module level, outside
`if TYPE_CHECKING:`).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LAYERS = ("sim", "crazyflow_envs", "agents")  # each may import only the ones before it


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def imports(path: Path) -> tuple[set[str], set[str]]:
    """(every module `path` imports, the ones it imports at import time), as absolute dotted names."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    every: set[str] = set()
    eager: set[str] = set()

    def visit(node: ast.AST, at_import: bool) -> None:
        for child in ast.iter_child_nodes(node):
            targets: list[str] = []
            if isinstance(child, ast.Import):
                targets = [a.name for a in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    base = ".".join(package.split(".")[: len(package.split(".")) - child.level + 1] + [base]).strip(".")
                # `from pkg import mod` imports the module pkg.mod; `from pkg import name` the package
                subs = [f"{base}.{a.name}" for a in child.names if f"{base}.{a.name}" in MODULES]
                targets = subs if len(subs) == len(child.names) else [base, *subs]
            every.update(targets)
            if at_import:
                eager.update(targets)
            inner = at_import and not isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            if isinstance(child, ast.If) and is_type_checking(child):
                inner = False
            visit(child, inner)

    visit(ast.parse(path.read_text(), str(path)), True)
    return every, eager


SOURCES = {module_name(p): p for layer in LAYERS for p in sorted((ROOT / layer).rglob("*.py"))}
MODULES = set(SOURCES)
IMPORTS = {name: imports(path) for name, path in SOURCES.items()}


def test_the_walk_sees_imports():
    every, eager = IMPORTS["crazyflow_envs.record"]
    assert "crazyflow_envs.recorder" in eager and "jax" in eager
    assert "crazyflow_envs" in every  # main() imports it lazily
    assert "crazyflow_envs" not in eager
    assert "crazyflow_envs.base" not in eager  # under TYPE_CHECKING


@pytest.mark.parametrize("layer", LAYERS[:-1])
def test_no_import_points_up(layer):
    above = LAYERS[LAYERS.index(layer) + 1 :]
    bad = sorted(
        (name, target)
        for name, (every, _) in IMPORTS.items()
        if name.split(".")[0] == layer
        for target in every
        if target.split(".")[0] in above
    )
    assert not bad, f"{layer} must not import {above}: {bad}"


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Cycles of a directed graph found by a depth-first walk, each as its path back to its start."""
    cycles, state = [], {}

    def walk(node: str, stack: list[str]) -> None:
        state[node] = "open"
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                cycles.append(stack[stack.index(nxt) :] + [nxt])
            elif nxt not in state:
                walk(nxt, stack + [nxt])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            walk(node, [node])
    return cycles


def test_find_cycles():
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]


def test_no_import_cycles():
    # A submodule importing its own package (`from sim import X` inside sim/) runs that package's
    # __init__, which imports the submodules: Python's usual shape, not counted as a cycle.
    graph = {
        name: {t for t in eager if t in SOURCES and t != name and not name.startswith(t + ".")}
        for name, (_, eager) in IMPORTS.items()
    }
    cycles = find_cycles(graph)
    assert not cycles, f"import cycles: {cycles}"
