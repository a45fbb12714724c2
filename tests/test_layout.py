"""The package's shape: imports run one way, every subpackage ships, nothing built is tracked.

The import graph is read from the source (``ast``), so imports inside functions count: a lazy
import that closes a circle is still a circle.
"""

from __future__ import annotations

import ast
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "needle_ompl"


def package_dirs(root: Path) -> dict[str, Path]:
    """Package name -> folder, from pyproject's package list and package-dir mapping."""
    conf = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    mapped = conf.get("package-dir", {})
    out: dict[str, Path] = {}
    for name in conf["packages"]:
        parent = next((p for p in sorted(mapped, key=len, reverse=True)
                       if name == p or name.startswith(p + ".")), None)
        if parent is not None:
            rest = name[len(parent):].lstrip(".")
            out[name] = root / mapped[parent] / Path(*rest.split(".")) if rest else root / mapped[parent]
        else:
            out[name] = root / Path(*name.split("."))
    return out


def modules(packages: dict[str, Path]) -> dict[str, Path]:
    """Module name -> file for every .py file directly in each listed package."""
    out: dict[str, Path] = {}
    for name, folder in packages.items():
        for f in sorted(folder.glob("*.py")):
            out[name if f.stem == "__init__" else f"{name}.{f.stem}"] = f
    return out


def import_graph(mods: dict[str, Path], top: str) -> dict[str, set[str]]:
    """Module -> the package modules it imports anywhere in its source (functions too).

    ``from X import y`` points at module ``X.y`` when that is a module, else at ``X``.
    """
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    parts = package.split(".")
                    base = ".".join(parts[:len(parts) - node.level + 1])
                    source = f"{base}.{node.module}" if node.module else base
                else:
                    source = node.module or ""
                targets = [f"{source}.{a.name}" if f"{source}.{a.name}" in mods else source
                           for a in node.names]
            for t in targets:
                while t and t not in mods:  # ``import a.b.c`` of a package module: its module
                    t = t.rpartition(".")[0]
                if t.startswith(top) and t != name:
                    graph[name].add(t)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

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


def test_the_walker_sees_a_lazy_import_that_closes_a_circle(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .sub import b\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from ..a import x\n")
    (pkg / "c.py").write_text("import pkg.a\n")
    mods = modules({"pkg": pkg, "pkg.sub": pkg / "sub"})
    graph = import_graph(mods, "pkg")
    assert graph["pkg.a"] == {"pkg.sub.b"} and graph["pkg.sub.b"] == {"pkg.a"}
    assert graph["pkg.c"] == {"pkg.a"}
    assert cycles(graph) == [["pkg.a", "pkg.sub.b"]]


def test_no_module_imports_a_module_that_imports_it_back():
    mods = modules(package_dirs(ROOT))
    assert {f"{PACKAGE}.planners.rgrrt", f"{PACKAGE}.costs.force", f"{PACKAGE}.viz.static"} <= set(mods)
    assert cycles(import_graph(mods, PACKAGE)) == []


def test_every_subpackage_on_disk_is_in_the_package_list():
    """A folder missing from pyproject's list works in an editable install and is absent from a
    wheel: every folder with Python files must be listed (data-only folders may be too)."""
    listed = {d.resolve() for d in package_dirs(ROOT).values()}
    with_code = {f.parent.resolve() for d in listed for f in d.rglob("*.py") if "__pycache__" not in f.parts}
    assert with_code - listed == set()


def test_the_top_of_the_package_holds_the_model_and_the_ompl_problem():
    """Everything else lives in a sub-system's subpackage; a new top-level module is a choice
    made here, not a file that lands there."""
    top = {f.stem for f in (ROOT / PACKAGE).glob("*.py")} - {"__init__"}
    assert top == {"force", "params", "path", "geometry", "space", "errors", "validate",
                   "scene", "tissue_field", "plugins", "problem", "objective", "cli", "jit"}


LAYERS: dict[str, int] = {
    # the model: needle, force, arcs, the control space; numba's start for every kernel
    **dict.fromkeys(("", "errors", "validate", "params", "force", "geometry", "path", "space", "jit"), 0),
    # the world, the scene in it and the OMPL problem on both
    **dict.fromkeys(("anatomy", "world", "regions", "scenes", "scene", "tissue_field", "plugins",
                     "objective", "problem"), 1),
    **dict.fromkeys(("planners", "costs", "driver"), 2),  # planning
    "simulation": 3,  # execution
    **dict.fromkeys(("studies", "fitting"), 4),
    **dict.fromkeys(("viz", "live", "export", "commands", "cli"), 5),  # viewers, links, files, the CLI
}
"""DESIGN.md's arrows, model <- world <- planning <- execution <- studies, with viz, export and
the commands on top: a module may import its own layer and the ones below, never one above.
Keyed by subpackage of ``needle_ompl`` (every module in it) or top-level module."""

UPWARD_KNOWN = {("needle_ompl.simulation.risk", "needle_ompl.studies.jobs")}
"""Arrows up that exist (each to be removed, and then from here): risk's forked workers start
with the job runner's ``quiet_worker``."""


def layer_of(module: str) -> int:
    return LAYERS[module.split(".")[1] if "." in module else ""]


def test_every_subpackage_and_top_module_has_a_layer():
    mods = modules(package_dirs(ROOT))
    assert {m.split(".")[1] if "." in m else "" for m in mods} == set(LAYERS)


def test_no_module_imports_one_of_a_higher_layer():
    graph = import_graph(modules(package_dirs(ROOT)), PACKAGE)
    upward = {(a, b) for a, targets in graph.items() for b in targets if layer_of(b) > layer_of(a)}
    assert upward == UPWARD_KNOWN


def test_the_layer_check_sees_an_arrow_up(tmp_path):
    pkg = tmp_path / PACKAGE
    for sub in ("world", "driver"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "world" / "collision.py").write_text("def f():\n    from ..driver.planning import plan\n")
    (pkg / "driver" / "planning.py").write_text("from ..world.collision import f\n")
    graph = import_graph(modules({PACKAGE: pkg, f"{PACKAGE}.world": pkg / "world",
                                  f"{PACKAGE}.driver": pkg / "driver"}), PACKAGE)
    upward = {(a, b) for a, targets in graph.items() for b in targets if layer_of(b) > layer_of(a)}
    assert upward == {(f"{PACKAGE}.world.collision", f"{PACKAGE}.driver.planning")}


def test_nothing_a_build_makes_is_under_version_control():
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                             check=True).stdout.split()
    built = [f for f in tracked
             if f.endswith((".whl", ".egg", ".pyc", ".so", ".tar.gz"))
             or any(part in ("__pycache__", "build", "dist") or part.endswith(".egg-info")
                    for part in Path(f).parts)]
    assert built == []
