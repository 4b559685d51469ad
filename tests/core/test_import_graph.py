"""The import graph of the product's packages (tests aside) has no circle.

Every ``import`` / ``from ... import`` in a module counts, at the top, inside a function or
under ``TYPE_CHECKING`` alike (a loop hidden in a function is still a loop), as in
/work/shared/tools/import-circles. A circle is a strongly connected component of more than one
module (Tarjan's algorithm over the graph that ``ast`` reads from the sources)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("runtime", "drivers", "calibration", "sim_backends")


def import_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    """Module name -> the modules of ``packages`` it imports (a package's own ``__init__``
    imported by its submodules is not an edge: importing a submodule runs it anyway)."""
    mods: dict[str, Path] = {}
    for top in packages:
        for f in sorted((root / top).rglob("*.py")):
            name = ".".join(f.relative_to(root).with_suffix("").parts)
            if name.endswith(".__init__"):
                name = name[: -len(".__init__")]
            mods[name] = f
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, f in mods.items():
        tree = ast.parse(f.read_text(), filename=str(f))
        pkg = m if f.name == "__init__.py" else m.rpartition(".")[0]
        for node in ast.walk(tree):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = pkg.split(".")
                    parts = parts[: len(parts) - node.level + 1]
                    base = ".".join(parts + ([base] if base else []))
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            for n in names:
                while n and n not in mods:
                    n = n.rpartition(".")[0]
                if not n or n == m:
                    continue
                if mods[n].name == "__init__.py" and m.startswith(n + "."):
                    continue
                graph[m].add(n)
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module, each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:  # recursion depth is bounded by the module count (a few hundred)
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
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


def test_the_checker_finds_a_planted_circle(tmp_path: Path) -> None:
    """A loop through a function-level import and a relative import is found; a module that
    imports its own package's ``__init__`` is not a loop."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.b import thing\n")
    (pkg / "b.py").write_text("def f():\n    from .c import other\n")
    (pkg / "c.py").write_text("import pkg.a\n")
    (pkg / "sub" / "__init__.py").write_text("from pkg.sub.d import x\n")
    (pkg / "sub" / "d.py").write_text("from pkg.sub import y\n")
    found = circles(import_graph(tmp_path, ("pkg",)))
    assert found == [["pkg.a", "pkg.b", "pkg.c"]]


def test_no_import_circle_in_the_product() -> None:
    graph = import_graph(ROOT, PACKAGES)
    assert len(graph) > 100  # the packages were found
    found = circles(graph)
    assert not found, "import circles:\n" + "\n".join(" <-> ".join(c) for c in found)


#: the layers from the top: a module may import its own layer and those below it, never one
#: above (the command line drives the experiments, which drive the library; the packages
#: below runtime know nothing of it). First match wins.
LAYERS: tuple[tuple[str, int], ...] = (
    ("runtime.cli", 5), ("calibration.cli", 5), ("sim_backends.ur_emulator.cli", 5),
    ("drivers.realsense.cli", 5),
    ("runtime.experiments", 4),
    ("runtime", 3),
    ("sim_backends", 2),
    ("calibration", 1),
    ("drivers", 0),
)


def layer_of(module: str) -> int:
    if module.endswith(".__main__"):  # `python -m PACKAGE`: an entry point, like the CLI
        return 5
    for prefix, level in LAYERS:
        if module == prefix or module.startswith(prefix + "."):
            return level
    raise AssertionError(f"{module} is in no layer")


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    return sorted(f"{m} (layer {layer_of(m)}) imports {d} (layer {layer_of(d)})"
                  for m, deps in graph.items() for d in deps if layer_of(d) > layer_of(m))


def test_the_layer_check_finds_a_library_module_importing_the_command_line() -> None:
    graph = {"runtime.dataset": {"runtime.cli.commands"},
             "runtime.cli.commands": {"runtime.dataset"},
             "runtime.experiments.suite": {"runtime.jobs"}, "runtime.jobs": set()}
    assert layer_violations(graph) == [
        "runtime.dataset (layer 3) imports runtime.cli.commands (layer 5)"]


def test_the_layers_hold_in_the_product() -> None:
    """No library module imports the command line or the experiments; no experiment imports
    the command line; drivers, calibration and sim_backends import nothing of runtime."""
    graph = import_graph(ROOT, PACKAGES)
    assert any(m.startswith("runtime.cli.") for m in graph)
    assert any(m.startswith("runtime.experiments.") for m in graph)
    bad = layer_violations(graph)
    assert not bad, "imports against the layers:\n" + "\n".join(bad)
