"""Every configuration section: documented fields (they are `--help`), and light imports."""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import subprocess
import sys

import pytest

SECTION_MODULES = ["collect", "pretrain", "sac", "train", "distill", "evaluate", "explain",
                   "baselines", "presets", "run"]


@pytest.mark.parametrize("name", SECTION_MODULES)
def test_every_config_field_has_a_docstring(name: str) -> None:
    module = importlib.import_module(f"skilltree.config.{name}")
    classes = [obj for obj in vars(module).values()
               if inspect.isclass(obj) and dataclasses.is_dataclass(obj)
               and obj.__module__ == module.__name__]
    assert classes, f"skilltree.config.{name} defines no dataclass"
    for cls in classes:
        documented: set[str] = set()
        for base in cls.__mro__:  # fields a dataclass inherits are documented where declared
            if not dataclasses.is_dataclass(base):
                continue
            body = ast.parse(inspect.getsource(base)).body[0].body
            documented |= {
                node.target.id for node, nxt in zip(body, body[1:], strict=False)
                if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)}
        assert documented == {f.name for f in dataclasses.fields(cls)}, cls.__name__


def test_configuration_and_run_bookkeeping_import_without_torch_or_simulators() -> None:
    code = ("import sys, skilltree.config, skilltree.config.presets, skilltree.io, "
            "skilltree.runs; "
            "print(sorted(m for m in ('torch', 'sklearn', 'mujoco', 'ogbench') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
