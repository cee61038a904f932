"""Import-graph checks: every import of a package's modules (module level or inside a function),
its cycles, and imports that go up a declared layer order."""

from __future__ import annotations

import ast
from collections.abc import Mapping, Sequence
from pathlib import Path


def module_name(root: Path, path: Path) -> str:
    """Dotted name of `path` inside the package rooted at directory `root`."""
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_graph(root: Path) -> dict[str, set[str]]:
    """For every module of the package at `root`, the package's modules it imports."""
    package = root.name
    modules = {module_name(root, p): p for p in sorted(root.rglob("*.py"))}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        is_pkg = path.name == "__init__.py"
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".") if is_pkg else name.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    stem = ".".join(base + ([node.module] if node.module else []))
                else:
                    stem = node.module or ""
                for alias in node.names:  # a submodule by name, else a name in `stem`
                    sub = f"{stem}.{alias.name}"
                    targets.add(sub if sub in modules else stem)
        resolved = set()
        for t in targets:
            if t != package and not t.startswith(package + "."):
                continue
            while t and t not in modules:  # `from a.b import c` where c is a name in a.b
                t = t.rpartition(".")[0]
            if t and t != name:
                resolved.add(t)
        graph[name] = resolved
    return graph


def find_cycle(graph: Mapping[str, set[str]], ignore: Sequence[tuple[str, str]] = ()
               ) -> list[str] | None:
    """One import cycle as [a, b, ..., a], or None; edges in `ignore` are skipped."""
    skip = set(ignore)
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if (node, nxt) in skip:
                continue
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if state.get(nxt) is None:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if state.get(start) is None:
            found = visit(start)
            if found:
                return found
    return None


def layer_of(module: str, layers: Sequence[Sequence[str]]) -> int:
    """Index of the layer (0 = top) whose prefixes match `module` most specifically."""
    best, best_len = -1, -1
    for i, prefixes in enumerate(layers):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best_len:
                best, best_len = i, len(prefix)
    if best < 0:
        raise KeyError(f"module {module} is in no layer")
    return best


def upward_imports(graph: Mapping[str, set[str]], layers: Sequence[Sequence[str]]
                   ) -> list[tuple[str, str]]:
    """(importer, imported) pairs where a lower layer imports a higher one."""
    return sorted((a, b) for a, targets in graph.items() for b in targets
                  if layer_of(b, layers) < layer_of(a, layers))
