"""The package's layers: no import cycles, and no module imports a layer above its own."""

from __future__ import annotations

from pathlib import Path

import pytest

import skilltree
from tests.architecture.layering import find_cycle, import_graph, upward_imports

ROOT = Path(skilltree.__file__).parent

LAYERS: list[list[str]] = [
    ["skilltree.cli"],
    ["skilltree.sweep", "skilltree.api"],
    ["skilltree.baselines"],
    ["skilltree.pipeline"],
    ["skilltree.pretrain", "skilltree.rl", "skilltree.distill", "skilltree.evaluate",
     "skilltree.explain", "skilltree.report", "skilltree.collect"],
    ["skilltree.models", "skilltree.data", "skilltree.envs"],
    ["skilltree.config"],
    ["skilltree.io", "skilltree.tensorfiles", "skilltree.checkpoint", "skilltree.errors",
     "skilltree.seeding",
     "skilltree.runs", "skilltree.fingerprint", "skilltree.progress", "skilltree.threads",
     "skilltree.subtasks", "skilltree.protocol"],
]
"""Top to bottom: a module may import its own layer or any layer below it."""

PACKAGE_FACADE = "skilltree"
"""The top-level package registers the environments and may offer the public API."""


def test_every_module_is_in_a_layer() -> None:
    from tests.architecture.layering import layer_of

    for module in import_graph(ROOT):
        if module != PACKAGE_FACADE:
            layer_of(module, LAYERS)


def test_no_import_cycles() -> None:
    graph = import_graph(ROOT)
    # Every submodule import runs the package's __init__ first; that edge is not a dependency.
    ignore = [(m, PACKAGE_FACADE) for m in graph]
    assert find_cycle(graph, ignore) is None, " -> ".join(find_cycle(graph, ignore) or [])


def test_no_upward_imports() -> None:
    graph = import_graph(ROOT)
    graph.pop(PACKAGE_FACADE, None)
    graph = {m: {t for t in ts if t != PACKAGE_FACADE} for m, ts in graph.items()}
    bad = upward_imports(graph, LAYERS)
    assert not bad, "; ".join(f"{a} imports {b}, a layer above it" for a, b in bad)


@pytest.fixture
def synthetic_package(tmp_path: Path) -> Path:
    """pkg.low imports pkg.high inside a function (a hidden cycle and an upward import)."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "high.py").write_text("from pkg.sub import low\n")
    (pkg / "sub" / "low.py").write_text("def f():\n    from pkg import high\n    return high\n")
    (pkg / "sub" / "ok.py").write_text("from . import low\n")
    return pkg


def test_checker_finds_a_planted_cycle_and_upward_import(synthetic_package: Path) -> None:
    graph = import_graph(synthetic_package)
    assert graph["pkg.sub.ok"] == {"pkg.sub.low"}  # relative imports resolve
    cycle = find_cycle(graph)
    assert cycle is not None and set(cycle) == {"pkg.high", "pkg.sub.low"}
    layers = [["pkg.high"], ["pkg.sub"]]
    assert upward_imports(graph, layers) == [("pkg.sub.low", "pkg.high")]
