"""The layering of ``mjxplan``, read from the source with ``ast`` (nothing is imported).

Every ``.py`` file under ``mjxplan/`` (sub-packages included) is a module named after its path.
An edge ``a -> b`` means that running ``a`` may import ``b``: any ``import`` statement anywhere
in ``a`` (module level, inside functions, under ``if``) counts, in every form: ``import
mjxplan.x``, ``from mjxplan import x``, ``from mjxplan.x import y``, relative imports. Importing
``mjxplan.p.m`` also runs the package ``mjxplan.p`` (an edge to it too), unless ``a`` lives in
that package.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parents[1] / "mjxplan"

#: The most lines a module file may have.
MAX_LINES = 600

#: Entry modules with a ``main`` (a CLI), besides ``collect``, ``train``, ``stand`` and every
#: ``__main__``, that may import the edge modules (``cli``, ``viz``, ``video``): none today
#: (the search CLI is ``mjxplan/search/__main__.py``).
MAIN_ONLY_MODULES = frozenset()
ENTRY_MODULES = frozenset({"mjxplan.collect", "mjxplan.train", "mjxplan.stand", "mjxplan.rl.train",
                           "mjxplan.rl.evaluate"}) | MAIN_ONLY_MODULES
EDGE_MODULES = frozenset({"mjxplan.cli", "mjxplan.viz", "mjxplan.video"})

#: What ``terrain`` may import: it sits below the controller and the verification.
TERRAIN_ALLOWED = frozenset({"mjxplan.robot", "mjxplan.geometry"})
TERRAIN_FORBIDDEN = frozenset({"mjxplan.controller", "mjxplan.mpc", "mjxplan.wbc",
                               "mjxplan.rollout", "mjxplan.verify"})


def module_files(package_dir: Path = PACKAGE_DIR) -> dict[str, Path]:
    """Module name -> file, for every ``.py`` under ``package_dir`` (recursively)."""
    files = {}
    for path in sorted(package_dir.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        parts = path.relative_to(package_dir.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        files[".".join(parts)] = path
    return files


def _is_within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def imports_of(source: str, name: str, is_package: bool, modules: set[str]) -> set[str]:
    """The ``modules`` that module ``name`` (source text ``source``) imports, anywhere in it.

    Args:
      source: the module's source.
      name: its dotted name; ``is_package``: it is a package's ``__init__``.
      modules: every known module name (to tell ``from p import submodule`` from a name).
    """
    package = name if is_package else name.rpartition(".")[0]
    targets = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            targets.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                base = ".".join(base + ([node.module] if node.module else []))
            else:
                base = node.module
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                targets.add(sub if sub in modules else base)
    edges = set()
    for target in targets:
        # ``import a.b.c`` runs a, a.b and a.b.c; unknown trailing parts are names, not modules.
        parts = target.split(".")
        for k in range(1, len(parts) + 1):
            prefix = ".".join(parts[:k])
            if prefix in modules and not _is_within(name, prefix):
                edges.add(prefix)
    return edges


def import_graph(package_dir: Path = PACKAGE_DIR) -> dict[str, set[str]]:
    """Module -> the ``mjxplan`` modules it imports (see the module docstring)."""
    files = module_files(package_dir)
    names = set(files)
    return {name: imports_of(path.read_text(), name, path.name == "__init__.py", names)
            for name, path in files.items()}


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (``[a, b, ..., a]``) per strongly connected component that has one."""
    index, low, stack, on_stack, sccs = {}, {}, [], set(), []

    def connect(v):                                 # Tarjan's algorithm
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                scc.add(w)
                if w == v:
                    break
            sccs.append(scc)

    for v in sorted(graph):
        if v not in index:
            connect(v)
    cycles = []
    for scc in sccs:
        start = min(scc)
        if len(scc) == 1 and start not in graph.get(start, ()):
            continue
        # Shortest path start -> ... -> start inside the component (breadth first).
        parent, frontier = {}, [start]
        while start not in parent:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v] & scc):
                    if w not in parent:
                        parent[w] = v
                        nxt.append(w)
            frontier = nxt
        path, v = [start], parent[start]
        while v != start:
            path.append(v)
            v = parent[v]
        cycles.append([start] + path[::-1])
    return cycles


def _closure(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for w in graph.get(todo.pop(), ()):
            if w not in seen:
                seen.add(w)
                todo.append(w)
    return seen


def _is_entry(name: str) -> bool:
    return name in ENTRY_MODULES or name.rpartition(".")[2] == "__main__"


# --------------------------------------------------------------------------------------------
# The checker itself.


def test_parser_sees_every_import_form():
    modules = {"mjxplan", "mjxplan.a", "mjxplan.b", "mjxplan.c", "mjxplan.d", "mjxplan.e",
               "mjxplan.p", "mjxplan.p.q", "mjxplan.p.r", "mjxplan.p.s"}
    source = '''
"""from mjxplan import e (a docstring, not an import)"""
import os
import mjxplan.a
from mjxplan import b as b_lib, __version__
from mjxplan.c import SomeName


def f():
    from mjxplan import d
    if True:
        import mjxplan.p.q


class K:
    def g(self):
        from . import r
        from .s import thing
'''
    assert imports_of(source, "mjxplan.p.x", False, modules) == {
        "mjxplan.a", "mjxplan.b", "mjxplan.c", "mjxplan.d", "mjxplan.p.q", "mjxplan.p.r",
        "mjxplan.p.s"}
    # From outside the package, importing a submodule runs the package too.
    assert imports_of("from mjxplan.p import q", "mjxplan.a", False, modules) == {
        "mjxplan.p", "mjxplan.p.q"}
    # A package's __init__: relative imports resolve inside it.
    assert imports_of("from . import q\nfrom .r import x", "mjxplan.p", True,
                      modules) == {"mjxplan.p.q", "mjxplan.p.r"}


def test_cycle_finder():
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"a"}}) == [["a", "a"]]


def test_graph_covers_the_package():
    graph = import_graph()
    assert {"mjxplan.robot", "mjxplan.geometry", "mjxplan.terrain", "mjxplan.rollout"} <= set(graph)
    assert "mjxplan.geometry" in graph["mjxplan.robot"]
    assert "mjxplan.controller" in graph["mjxplan.rollout"]


# --------------------------------------------------------------------------------------------
# The rules.


def test_no_import_cycle():
    cycles = find_cycles(import_graph())
    assert not cycles, "import cycle(s) among mjxplan modules:\n" + "\n".join(
        " -> ".join(c) for c in cycles)


def test_terrain_sits_below_the_controller():
    graph = import_graph()
    direct = graph["mjxplan.terrain"]
    assert direct <= TERRAIN_ALLOWED, (
        f"mjxplan.terrain imports {sorted(direct - TERRAIN_ALLOWED)}; it may import only "
        f"{sorted(TERRAIN_ALLOWED)}")
    reached = _closure(graph, "mjxplan.terrain") & TERRAIN_FORBIDDEN
    assert not reached, f"mjxplan.terrain reaches {sorted(reached)} through its imports"


def test_only_entry_modules_import_cli_viz_video():
    bad = {name: sorted(targets & EDGE_MODULES) for name, targets in import_graph().items()
           if targets & EDGE_MODULES and not _is_entry(name) and name not in EDGE_MODULES}
    assert not bad, ("library modules import entry-point helpers (only "
                     f"{sorted(ENTRY_MODULES)} and __main__ modules may): {bad}")


def test_no_module_over_max_lines():
    long = {name: n for name, path in module_files().items()
            if (n := len(path.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"
