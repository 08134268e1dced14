"""Dependencies point one way, and no module imports itself back through others.

fmus -> plant, controllers, network; orchestrator -> fmpy, numpy, network; studies and
reference may use everything; the pure packages use the standard library only (the FMUs bundle
them and must run where only the Python standard library is).
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from orchestrator.checks import strongly_connected

from conftest import ROOT

PROJECT = ("plant", "controllers", "network", "orchestrator", "studies", "reference", "fmus", "benchmarks", "tools")


def imported_roots(folder: Path) -> set[str]:
    roots = set()
    for path in folder.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                roots |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                roots.add(node.module.split(".")[0])
    return roots


PURE = {"fmpy", "pythonfmu", "pythonfmu3", "orchestrator", "studies", "reference", "scipy", "numpy", "matplotlib"}


@pytest.mark.parametrize("package,forbidden", [
    ("plant", PURE | {"controllers", "network", "fmisupport"}),
    ("network", PURE | {"plant", "controllers", "fmisupport"}),
    ("controllers", PURE | {"network", "fmisupport"}),
    ("orchestrator", {"plant", "controllers", "studies", "reference", "pythonfmu", "pythonfmu3", "fmisupport",
                      "scipy"}),
    ("fmus", {"fmpy", "orchestrator", "studies", "reference", "scipy", "numpy", "matplotlib"}),
])
def test_package_does_not_import(package, forbidden):
    found = imported_roots(ROOT / package) & forbidden
    assert not found, f"{package}/ imports {sorted(found)}"


def test_the_checker_sees_imports():
    # guard against a vacuous pass: the scan must find what these packages do import
    assert {"numpy", "fmpy", "network"} <= imported_roots(ROOT / "orchestrator")
    assert {"plant", "controllers", "pythonfmu", "pythonfmu3"} <= imported_roots(ROOT / "fmus")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[0] == "fmus" and len(parts) > 1 and parts[1] == "fmisupport":
        parts = parts[1:]      # bundled as the top-level package fmisupport
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports, anywhere in its code (function-local too)."""
    files = {module_name(p): p for root in PROJECT + ("fmus/fmisupport",) for p in (ROOT / root).rglob("*.py")}
    graph = {}
    for name, path in files.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            found |= {t for t in targets if t in files and t != name}
        graph[name] = found
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (the validator's Tarjan)."""
    return [sorted(group) for group in strongly_connected(graph)]


def test_no_import_cycle():
    graph = import_graph()
    assert "orchestrator.system" in graph and graph["orchestrator.system"] == set()   # the leaf
    assert cycles(graph) == []


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


@pytest.mark.parametrize("package", ["plant", "controllers"])
def test_the_models_reach_math_through_the_module_name_the_reference_loop_swaps(package):
    """reference.loop.array_math points a model module's `math` at numpy's ufuncs: `from math
    import sin` or `import math as m` would escape it (the loop would silently take its scalar
    path, or mix floats into arrays)."""
    escaped = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module == "math":
                escaped.append(f"{path.relative_to(ROOT)}:{node.lineno}: from math import ...")
            elif isinstance(node, ast.Import):
                escaped += [f"{path.relative_to(ROOT)}:{node.lineno}: import math as {a.asname}"
                            for a in node.names if a.name == "math" and a.asname]
    assert escaped == []
