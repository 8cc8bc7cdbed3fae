"""Imports flow one way (the README's layout): twin <- controller <- tuning; validation
uses twin and controller; the CLI (twin_cosim) imports every layer and nothing imports it."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("twin", "controller", "tuning", "validation", "twin_cosim")
# package -> the project packages it may import
ALLOWED = {
    "twin": {"twin"},
    "controller": {"twin", "controller"},
    "tuning": {"twin", "controller", "tuning"},
    "validation": {"twin", "controller", "validation"},
    "twin_cosim": set(LAYERS),
}


def imported_packages(path: Path) -> set[str]:
    """Top-level project packages imported anywhere in a module (function bodies too)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found |= {n.split(".")[0] for n in names} & set(LAYERS)
    return found


@pytest.mark.parametrize("package", LAYERS)
def test_imports_flow_one_way(package):
    bad = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        extra = imported_packages(path) - ALLOWED[package]
        if extra:
            bad[str(path.relative_to(ROOT))] = sorted(extra)
    assert bad == {}, f"{package} imports layers above it: {bad}"


def test_the_checker_sees_a_violation(tmp_path):
    module = tmp_path / "m.py"
    module.write_text("def f():\n    from tuning.study import Study\n")
    assert imported_packages(module) == {"tuning"}
