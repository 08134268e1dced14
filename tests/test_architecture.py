"""Dependencies point one way: fmus -> plant, controllers; orchestrator -> fmpy, numpy."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from conftest import ROOT


def imported_roots(folder: Path) -> set[str]:
    roots = set()
    for path in folder.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                roots |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                roots.add(node.module.split(".")[0])
    return roots


@pytest.mark.parametrize("package,forbidden", [
    ("plant", {"fmpy", "pythonfmu", "orchestrator", "controllers", "fmisupport", "reference", "scipy"}),
    ("controllers", {"fmpy", "pythonfmu", "orchestrator", "fmisupport", "reference", "scipy"}),
    ("orchestrator", {"plant", "controllers", "pythonfmu", "fmisupport", "reference", "scipy"}),
    ("fmus", {"fmpy", "orchestrator", "reference", "scipy"}),
])
def test_package_does_not_import(package, forbidden):
    found = imported_roots(ROOT / package) & forbidden
    assert not found, f"{package}/ imports {sorted(found)}"


def test_the_checker_sees_imports():
    # guard against a vacuous pass: the scan must find what these packages do import
    assert {"numpy", "fmpy"} <= imported_roots(ROOT / "orchestrator")
    assert {"plant", "controllers", "pythonfmu"} <= imported_roots(ROOT / "fmus")
