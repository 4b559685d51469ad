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
