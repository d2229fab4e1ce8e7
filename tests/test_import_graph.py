"""The import graph of fem/: no cycle, and function-local imports of the package only where they are listed.

The graph is built from the modules' source (every ``import`` and ``from ... import``, at module level and
inside functions; ``if TYPE_CHECKING:`` blocks left out, as they never run), so that a cycle hidden behind a
function-local import counts as one.
"""

from __future__ import annotations

import ast
from pathlib import Path

import fem

ROOT = Path(fem.__file__).parent

LOCAL_ALLOWED = {
    ("fem", "fem.model"): "import fem stays light (numpy only); the FE stack (scikit-fem, gmsh) loads on the first run",
    ("fem.cli", "fem.model"): "the CLI starts without the FE stack (scikit-fem, gmsh): --help and errors answer at once",
    ("fem.cli", "fem.figures"): "matplotlib loads only for a command that draws",
    ("fem.cli", "fem.export"): "meshio loads only for --vtk",
    ("fem.effects.support_condition", "fem.springs"): "the declarations load with fem.params, before scikit-fem, which "
                                                      "its foundation's term needs only in a run",
}
"""Function-local imports of a project module inside fem/, each with its reason."""


def _module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    out: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            out.update(id(sub) for stmt in node.body for sub in ast.walk(stmt))
    return out


def import_graph(root: Path = ROOT) -> tuple[dict[str, set[str]], list[tuple[str, str]]]:
    """``(edges, local)``: each fem module's imported fem modules, and the function-local ones as pairs."""
    modules = {_module_name(p, root): p for p in root.rglob("*.py")}
    edges: dict[str, set[str]] = {m: set() for m in modules}
    local: list[tuple[str, str]] = []
    for name, path in modules.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        skip = _type_checking_nodes(tree)
        in_function = {id(sub) for node in ast.walk(tree) if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
                       for sub in ast.walk(node)}
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                # ``from fem import submodule`` depends on the submodule; ``from fem.x import name`` on fem.x
                submodules = [f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in modules]
                targets = submodules or [node.module]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            for target in targets:
                if target in modules and target != name:
                    edges[name].add(target)
                    if id(node) in in_function:
                        local.append((name, target))
    return edges, local


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The graph's strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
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
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def test_fem_has_no_import_cycle():
    edges, _ = import_graph()
    assert len(edges) > 30  # the whole package was read
    assert cycles(edges) == []


def test_function_local_imports_of_fem_modules_are_only_the_listed_ones():
    _, local = import_graph()
    assert sorted(set(local) - set(LOCAL_ALLOWED)) == []


def test_the_cycle_finder_finds_a_cycle_behind_a_local_import(tmp_path):
    pkg = tmp_path / "fem"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from fem.b import x\n")
    (pkg / "b.py").write_text("def x():\n    from fem.a import y\n")
    (pkg / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from fem.a import y\n")
    edges, local = import_graph(pkg)
    assert cycles(edges) == [["fem.a", "fem.b"]]
    assert local == [("fem.b", "fem.a")]
    assert edges["fem.c"] == set()
