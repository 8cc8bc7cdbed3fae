"""Imports flow one way (the README's layout): twin <- controller <- tuning; validation
uses twin and controller; the CLI (twin_cosim.cli) imports every layer and nothing
imports it. Every layer is imported under the one name twin_cosim (twin_cosim.twin, ...),
never by its folder's bare name."""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("twin", "controller", "tuning", "validation")  # installed as twin_cosim.<folder>
LAYERS = (*FOLDERS, "twin_cosim")
# package -> the project packages it may import
ALLOWED = {
    "twin": {"twin"},
    "controller": {"twin", "controller"},
    "tuning": {"twin", "controller", "tuning"},
    "validation": {"twin", "controller", "validation"},
    "twin_cosim": set(LAYERS),
}


def layer_of(module: str) -> str | None:
    """The layer a dotted module name belongs to: "twin" for twin_cosim.twin.model,
    "twin_cosim" for the CLI and the package itself, "bare twin" for twin.model (the
    folder's name, which an installed twin-cosim does not have), None outside."""
    parts = module.split(".")
    if parts[0] in FOLDERS:
        return f"bare {parts[0]}"
    if parts[0] != "twin_cosim":
        return None
    return parts[1] if len(parts) > 1 and parts[1] in FOLDERS else "twin_cosim"


def imported_packages(path: Path) -> set[str]:
    """Layers imported anywhere in a module (function bodies too)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
            if node.module == "twin_cosim":  # from twin_cosim import tuning
                names += [f"twin_cosim.{a.name}" for a in node.names]
        else:
            continue
        found |= {layer for n in names if (layer := layer_of(n)) is not None}
    return found


def module_name(path: Path) -> str:
    """The dotted name a project file is imported by: twin/model.py is twin_cosim.twin.model."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts if parts[0] == "twin_cosim" else ["twin_cosim", *parts])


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
    module.write_text("def f():\n    from twin_cosim.tuning.study import Study\n")
    assert imported_packages(module) == {"tuning"}
    module.write_text("from twin_cosim import tuning\nimport twin.model\n")
    assert imported_packages(module) == {"tuning", "twin_cosim", "bare twin"}


def test_no_file_imports_a_layer_by_its_folders_name():
    """From a checkout `import twin` would find the folder and load a second copy of
    every module beside twin_cosim.twin's; installed, there is no `twin` at all."""
    files = [p for d in (*LAYERS, "tests", "bench") for p in sorted((ROOT / d).rglob("*.py"))]
    bare = {
        str(p.relative_to(ROOT)): sorted(x for x in imported_packages(p) if x.startswith("bare"))
        for p in files
    }
    assert {k: v for k, v in bare.items() if v} == {}
    # nor in the code the tests and benchmarks hand to another interpreter (strings)
    spoken = re.compile(rf"(?<!twin_cosim )\b(from|import) ({'|'.join(FOLDERS)})[. \n]")
    quoted = {
        str(p.relative_to(ROOT)): [
            n.value[:60]
            for n in ast.walk(ast.parse(p.read_text()))
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and spoken.search(n.value)
        ]
        for p in files
        if p.name != "test_layers.py"
    }
    assert {k: v for k, v in quoted.items() if v} == {}


def test_every_package_folder_is_installed_under_twin_cosim():
    from setuptools.config.pyprojecttoml import read_configuration

    st = read_configuration(ROOT / "pyproject.toml")["tool"]["setuptools"]
    folders = {module_name(p.parent) for d in LAYERS for p in (ROOT / d).rglob("__init__.py")}
    assert folders <= set(st["packages"])
    assert {f: st["package-dir"][f"twin_cosim.{f}"] for f in FOLDERS} == {f: f for f in FOLDERS}


def project_modules() -> dict[str, Path]:
    """Dotted name -> file, for every module of the project's packages."""
    return {module_name(p): p for d in LAYERS for p in sorted((ROOT / d).rglob("*.py"))}


def import_graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the project modules it imports anywhere (function bodies too); a
    module's own parent packages are left out (importing a submodule runs them)."""

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                targets = [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            deps |= {r for t in targets if (r := resolve(t)) is not None}
        graph[name] = {d for d in deps if d != name and not name.startswith(d + ".")}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while (w := stack.pop()) != v:
                component.append(w)
            if component:
                found.append(sorted([v, *component]))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_no_module_imports_itself_through_others():
    assert cycles(import_graph(project_modules())) == []


def test_the_cycle_finder_sees_one():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]


def test_no_command_module_imports_another():
    """Each command's module parses and calls the library; what two commands share is
    the library's, or the CLI's shared flags (``task_args``), never another command."""
    cli = ROOT / "twin_cosim" / "cli"
    commands = {p.stem for p in cli.glob("*.py")} - {"__init__", "task_args"}
    graph = import_graph(project_modules())
    bad = {
        c: sorted(
            d for d in graph[f"twin_cosim.cli.{c}"] if d.removeprefix("twin_cosim.cli.") in commands
        )
        for c in commands
    }
    assert {c: d for c, d in bad.items() if d} == {}
