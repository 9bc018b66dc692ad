"""Import arrows point down, with no circles: every module under readjax/ and experiments/ is
parsed with `ast`, every import it makes is an arrow to the module it names, and the graph of
those arrows must have no cycle. Every import counts: those inside functions, those under
`if TYPE_CHECKING:` (a circle of types is a circle too), and `lazy_import("name")` (an import
deferred to its first use).

An arrow goes to the module an import names: `from readjax.envs import plan_text` to
readjax.envs.plan_text (a module), `from readjax.envs.base import Task` to readjax.envs.base, and
`import readjax.envs` to the package readjax.envs (its __init__). The parent packages that Python
runs on the way are not arrows (a package's __init__ may import its own submodules, as a registry
does). Imports by computed name (`importlib.import_module(f"...")`) are not seen.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("readjax", "experiments")


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Every module of PACKAGES by its dotted name (a package by its own name, for its __init__)."""
    found = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            found[".".join(parts)] = path
    return found


def _lazy_target(node: ast.AST) -> str | None:
    """The module a `lazy_import("name")` call names (readjax.config.lazy_import), else None."""
    if not isinstance(node, ast.Call) or len(node.args) != 1:
        return None
    func, arg = node.func, node.args[0]
    called = func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else None
    if called == "lazy_import" and isinstance(arg, ast.Constant) and isinstance(arg.value, str):
        return arg.value
    return None


def _imports(tree: ast.AST):
    """The modules `tree` imports, at any depth (TYPE_CHECKING blocks included): its Import /
    ImportFrom nodes, and the names of its `lazy_import("name")` calls as strings."""
    for node in ast.walk(tree):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif (target := _lazy_target(node)) is not None:
            yield target


def _resolve(name: str, known: dict[str, Path]) -> str | None:
    """`name` if it is one of `known`, else its longest known prefix (an attribute of a module)."""
    while name:
        if name in known:
            return name
        name = name.rpartition(".")[0]
    return None


def arrows(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The modules of `known` that module `name` (the file `path`) imports."""
    is_package = path.name == "__init__.py"
    found = set()
    for node in _imports(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, str):              # lazy_import("name")
            targets = [node]
        elif isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        else:
            base = node.module or ""
            if node.level:
                anchor = name.split(".") if is_package else name.split(".")[:-1]
                anchor = anchor[:len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base
                       for alias in node.names]
        for target in targets:
            resolved = _resolve(target, known)
            if resolved is not None and resolved != name:
                found.add(resolved)
    return found


def import_graph(known: dict[str, Path] | None = None) -> dict[str, set[str]]:
    """Each module's arrows to the modules of PACKAGES it imports."""
    known = modules() if known is None else known
    return {name: arrows(name, path, known) for name, path in known.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each as one cycle
    through it, sorted: empty when the imports have no circle."""
    index, low, on_stack, stack, components = {}, {}, set(), [], []

    def visit(v: str) -> None:          # recursion depth is bounded by the module count
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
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
                components.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(_cycle_through(graph, set(c)) for c in components)


def _cycle_through(graph: dict[str, set[str]], component: set[str]) -> list[str]:
    """One cycle inside `component`, from its first module back to it (breadth-first, shortest)."""
    start = min(component)
    parent, frontier = {start: None}, [start]
    while frontier:
        following = []
        for v in frontier:
            for w in sorted(graph[v] & component):
                if w == start:
                    path = [v]
                    while parent[path[-1]] is not None:
                        path.append(parent[path[-1]])
                    return [*reversed(path), start]
                if w not in parent:
                    parent[w] = v
                    following.append(w)
        frontier = following
    raise AssertionError(f"no cycle in the component {sorted(component)}")


def test_graph_sees_function_level_imports():
    graph = import_graph()
    assert len(graph) > 50
    assert "readjax.envs.overcooked.env" in graph["readjax.envs"]     # imported inside _make_overcooked


def test_graph_sees_type_checking_and_lazy_imports(tmp_path):
    (tmp_path / "readjax").mkdir()
    for leaf in ("a", "b", "c", "d"):
        (tmp_path / "readjax" / f"{leaf}.py").write_text("")
    (tmp_path / "readjax" / "top.py").write_text(
        "from typing import TYPE_CHECKING\n"
        "from readjax.config import lazy_import\n"
        "import readjax.config\n"
        "b = lazy_import('readjax.b')\n"
        "c = readjax.config.lazy_import('readjax.c')\n"
        "if TYPE_CHECKING:\n"
        "    from readjax.a import Thing\n"
        "def f():\n"
        "    from readjax import d\n")
    (tmp_path / "readjax" / "config.py").write_text("")
    known = modules(tmp_path)
    assert arrows("readjax.top", known["readjax.top"], known) == {"readjax.a", "readjax.b", "readjax.c", "readjax.d",
                                                                  "readjax.config"}


def test_cycles_are_found():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e"}}
    assert cycles(graph) == [["a", "b", "c", "a"]]


def test_no_import_circles():
    found = cycles(import_graph())
    assert not found, "import circles:\n" + "\n".join(" -> ".join(c) for c in found)


def _is_experiments(module: str) -> bool:
    return module == "experiments" or module.startswith("experiments.")


def entry_point_imports(root: Path = ROOT) -> list[str]:
    """The imports (at any depth) that break the house rule "experiments/*.py are thin entry points
    over the library": an experiments module importing another experiments module, or a file of
    benchmarks/ importing one; each as "importer -> imported", sorted."""
    known = modules(root)
    bad = [f"{name} -> {target}" for name, path in known.items() if _is_experiments(name)
           for target in arrows(name, path, known) if _is_experiments(target)]
    for path in sorted((root / "benchmarks").rglob("*.py")):
        name = ".".join(path.relative_to(root).with_suffix("").parts)
        bad += [f"{name} -> {target}" for target in arrows(name, path, known) if _is_experiments(target)]
    return sorted(bad)


def test_entry_points_import_no_entry_point():
    found = entry_point_imports()
    assert not found, ("entry points import entry points (call the library function instead):\n"
                       + "\n".join(found))


def test_entry_point_imports_are_found(tmp_path):
    (tmp_path / "readjax").mkdir()
    (tmp_path / "readjax" / "lib.py").write_text("")
    (tmp_path / "experiments").mkdir()
    (tmp_path / "experiments" / "__init__.py").write_text("")
    (tmp_path / "experiments" / "a.py").write_text("from readjax import lib\n")
    (tmp_path / "experiments" / "b.py").write_text("def main():\n    from experiments import a\n    from . import a\n")
    (tmp_path / "experiments" / "c.py").write_text("import experiments.a as a\n")
    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "benchmarks" / "x.py").write_text("import readjax.lib\nif True:\n    from experiments.b import main\n")
    assert entry_point_imports(tmp_path) == ["benchmarks.x -> experiments.b", "experiments.b -> experiments.a",
                                             "experiments.c -> experiments.a"]
