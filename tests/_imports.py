"""Import graph of a package and the architecture checks made on it: cycles and layer rules.

Standard library only (ast): the files are parsed, never imported, so the check runs without the
package's dependencies and sees every import statement, not only those that run at import time.
Every `import` / `from ... import` anywhere in a file counts: module level, function bodies,
`if TYPE_CHECKING:` blocks and try/except fallbacks. A lazy import inside a function still ties the
two modules together (and still cycles at run time once the function is called); a TYPE_CHECKING
import still makes the type checker, and the reader, depend on the other module.

Not seen: `importlib.import_module("...")` and other imports named by strings (registries); parent
packages that `import a.b.c` runs implicitly (a/__init__, a/b/__init__) are not edges either, since
every module would otherwise "import" its own package.
"""

from __future__ import annotations

import ast
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True, order=True)
class Edge:
    """One import statement's dependency: the imported module, and where the import is written."""

    target: str
    lineno: int
    file: Path


Graph = Mapping[str, list[Edge]]


# --- Module names and the import graph ---------------------------------------------------------


def module_name(path: Path, package_dir: Path, package: str) -> str:
    """Dotted name of a .py file under package_dir: pkg/__init__.py -> pkg, pkg/a/b.py -> pkg.a.b."""
    parts = list(path.relative_to(package_dir).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([package, *parts])


def package_files(package_dir: Path, package: str) -> dict[str, Path]:
    """Every module of the package by dotted name (bytecode caches left out), sorted by name."""
    files = {
        module_name(p, package_dir, package): p
        for p in package_dir.rglob("*.py")
        if "__pycache__" not in p.parts
    }
    return dict(sorted(files.items()))


def _relative_base(module: str, is_package: bool, level: int) -> str | None:
    """The package a relative import of `level` dots starts from, None if it climbs above the top.

    One dot is the module's own package: the module itself for an __init__.py (its own name is the
    package's), its parent for a plain module. Each further dot goes one package up.
    """
    parts = module.split(".")
    if not is_package:
        parts = parts[:-1]
    drop = level - 1
    if drop >= len(parts):
        return None
    return ".".join(parts[: len(parts) - drop])


def _within(name: str, package: str) -> bool:
    """Whether a dotted name is the package or something under it (whole components only)."""
    return name == package or name.startswith(package + ".")


def _targets(
    node: ast.Import | ast.ImportFrom,
    module: str,
    is_package: bool,
    package: str,
    modules: set[str],
) -> list[str]:
    """The package modules one import statement depends on (outside ones dropped).

    `from x import y` depends on the module x.y when y is a submodule, else on x itself (y is then a
    name defined in x). A target that is not a module of the package stays in the list: the caller
    reports it as a dangling import.
    """
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names if _within(alias.name, package)]

    if node.level:
        base = _relative_base(module, is_package, node.level)
        if base is None:
            # Climbs above the top package: an ImportError at run time. Keep it as a name that can
            # never be a module so that it is reported as dangling, written as in the source.
            return ["." * node.level + (node.module or "")]
        source = f"{base}.{node.module}" if node.module else base
    else:
        source = node.module or ""
        if not _within(source, package):
            return []

    out: list[str] = []
    for alias in node.names:
        sub = f"{source}.{alias.name}"
        target = sub if alias.name != "*" and sub in modules else source
        if target not in out:
            out.append(target)
    return out


def module_imports(package_dir: Path, package: str) -> dict[str, list[Edge]]:
    """The package's import graph: each module's imports of other modules of the package.

    Keys are every module of the package (also those that import nothing), so a target that is not
    a key is a dangling import. Edges are in source order; one statement importing several
    submodules gives one edge per submodule, all on its line.
    """
    files = package_files(package_dir, package)
    known = set(files)
    graph: dict[str, list[Edge]] = {}
    for module, path in files.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        is_package = path.name == "__init__.py"
        edges: list[Edge] = []
        # ast.walk reaches every nested statement: function bodies, if TYPE_CHECKING:, try/except.
        for node in ast.walk(tree):
            if isinstance(node, ast.Import | ast.ImportFrom):
                for target in _targets(node, module, is_package, package, known):
                    edges.append(Edge(target, node.lineno, path))
        # ast.walk is breadth first; sort so the edges read in source order.
        graph[module] = sorted(edges, key=lambda e: (e.lineno, e.target))
    return graph


def dangling_imports(graph: Graph) -> list[str]:
    """Imports of package modules that do not exist (typically left behind by a move)."""
    return [
        f"{e.file}:{e.lineno}: dangling import: {module} -> {e.target} (no such module in the package)"
        for module, edges in graph.items()
        for e in edges
        if e.target not in graph
    ]


# --- Cycles --------------------------------------------------------------------------------------


def _successors(graph: Graph, node: str) -> list[str]:
    """Distinct package modules a module imports (dangling targets left out), sorted."""
    return sorted({e.target for e in graph[node] if e.target in graph})


def strongly_connected_components(graph: Graph) -> list[list[str]]:
    """Tarjan's algorithm, iterative so that a deep import chain cannot hit the recursion limit."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    components: list[list[str]] = []
    counter = 0

    for start in sorted(graph):
        if start in index:
            continue
        # Each work item is a node and an iterator over the successors still to visit.
        work = [(start, iter(_successors(graph, start)))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(_successors(graph, child))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            # All successors done: close the component rooted here, then hand low up to the parent.
            work.pop()
            if low[node] == index[node]:
                component: list[str] = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                components.append(sorted(component))
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
    return components


def _cycle_through(graph: Graph, start: str, members: set[str]) -> list[str]:
    """A shortest cycle from start back to start inside one component (breadth-first search)."""
    previous: dict[str, str] = {}
    frontier = [start]
    while frontier:
        following: list[str] = []
        for node in frontier:
            for child in _successors(graph, node):
                if child not in members:
                    continue
                if child == start:
                    path = [node]
                    while path[-1] != start:
                        path.append(previous[path[-1]])
                    return [*reversed(path), start]
                if child not in previous:
                    previous[child] = node
                    following.append(child)
        frontier = following
    raise AssertionError(f"{start} is in a strongly connected component but on no cycle")


def find_cycles(graph: Graph) -> list[list[str]]:
    """Import cycles, one per strongly connected component of more than one module, plus each
    module that imports itself; each as a path that starts and ends at the component's first
    module by name, e.g. ["a", "b", "a"] or ["a", "a"]."""
    cycles: list[list[str]] = []
    for component in strongly_connected_components(graph):
        node = component[0]
        if len(component) > 1:
            cycles.append(_cycle_through(graph, node, set(component)))
        elif node in _successors(graph, node):
            cycles.append([node, node])
    return cycles


def _first_edge(graph: Graph, source: str, target: str) -> Edge:
    """The first import of target written in source (to name a file:line for one hop of a cycle)."""
    return next(e for e in graph[source] if e.target == target)


def cycle_problems(graph: Graph) -> list[str]:
    """Each cycle as one line, with the file:line of every import along it."""
    lines = []
    for cycle in find_cycles(graph):
        hops = [
            f"{e.file}:{e.lineno}: {a} -> {b}"
            for a, b in zip(cycle, cycle[1:])
            for e in [_first_edge(graph, a, b)]
        ]
        lines.append(f"import cycle {' -> '.join(cycle)}: " + "; ".join(hops))
    return lines


# --- Layers --------------------------------------------------------------------------------------


def _matches(module: str, prefix: str) -> bool:
    """Prefix match on whole dotted components: "a.b" matches "a.b" and "a.b.c", not "a.bc"."""
    return module == prefix or module.startswith(prefix + ".")


def group_tiers(layers: list[list[str]]) -> dict[str, int]:
    """Each group's tier (index in layers, lowest first); a group named twice is a config error."""
    tiers: dict[str, int] = {}
    for tier, groups in enumerate(layers):
        for group in groups:
            if group in tiers:
                raise ValueError(f"group {group!r} is in tier {tiers[group]} and tier {tier}")
            tiers[group] = tier
    return tiers


def group_of(module: str, tiers: Mapping[str, int]) -> str | None:
    """The group a module belongs to: the longest group prefix it matches, None if none does."""
    matching = [g for g in tiers if _matches(module, g)]
    return max(matching, key=len) if matching else None


def layer_violations(graph: Graph, layers: list[list[str]], roots: set[str]) -> list[str]:
    """Imports that break the layer rules, and modules placed in no layer.

    A module may import its own group and any group of a strictly lower tier; a peer group of its
    own tier or any group of a higher tier is a violation. Roots (namespace packages) may be
    imported by anyone and must import nothing of the package. A module in no group that is not a
    root is reported once, so that a new module has to be given a place; its edges are not judged.
    Dangling targets are left to dangling_imports.
    """
    tiers = group_tiers(layers)
    problems: list[str] = []
    for module, edges in graph.items():
        if module in roots:
            for e in edges:
                problems.append(
                    f"{e.file}:{e.lineno}: root imports the package: {module} -> {e.target} "
                    f"(root {module} must import nothing of the package)"
                )
            continue
        group = group_of(module, tiers)
        if group is None:
            problems.append(f"unassigned module: {module} is in no layer group and is not a root")
            continue
        tier = tiers[group]
        for e in edges:
            if e.target in roots or e.target not in graph:
                continue
            target_group = group_of(e.target, tiers)
            if target_group is None or target_group == group:
                continue  # unassigned targets are reported on their own
            target_tier = tiers[target_group]
            if target_tier < tier:
                continue
            kind = "peer import" if target_tier == tier else "upward import"
            problems.append(
                f"{e.file}:{e.lineno}: {kind}: {module} -> {e.target} "
                f"(tier {tier} {group} imports tier {target_tier} {target_group})"
            )
    return problems


def check(package_dir: Path, package: str, layers: list[list[str]], roots: set[str]) -> list[str]:
    """Every architecture problem of the package: dangling imports, cycles, layer violations and
    unassigned modules, one readable line each."""
    graph = module_imports(package_dir, package)
    return [*dangling_imports(graph), *cycle_problems(graph), *layer_violations(graph, layers, roots)]
