"""Fixtures shared by every test directory, and the grouping of tests for pytest-xdist."""

from __future__ import annotations

import inspect
from pathlib import Path

import pytest
import torch

TESTS = Path(__file__).resolve().parent


def pytest_configure(config: pytest.Config) -> None:
    """One torch intra-op thread per test process, as every pipeline stage runs
    (`torch_threads(1)` in `run_stage`): the suite's two xdist workers already fill two cores,
    and more threads on small tensors only wait on each other."""
    torch.set_num_threads(1)


def _shared_fixture_group(item: pytest.Item) -> str | None:
    """The xdist group of a test that uses one of this suite's session- or module-scoped
    fixtures: the session fixture's name, else its module; None for a test that uses neither."""
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return None
    session, module = [], False
    for name, defs in info.name2fixturedefs.items():
        fixture = defs[-1]
        if fixture.scope not in ("session", "package", "module"):
            continue
        try:
            source = Path(inspect.getfile(fixture.func)).resolve()
        except TypeError:
            continue
        if not source.is_relative_to(TESTS):
            continue  # pytest's own (tmp_path_factory, ...) and plugins'
        if fixture.scope == "module":
            module = True
        else:
            session.append(name)
    if session:
        return "+".join(sorted(session))
    return item.nodeid.split("::")[0] if module else None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under `--dist loadgroup` (pyproject's addopts), the tests that share an expensive
    fixture (`tiny_run`, a module's dataset or browser) run on one worker, so the fixture is
    built once per suite rather than once per worker that happens to get one of them."""
    for item in items:
        if not any(item.iter_markers("xdist_group")):
            group = _shared_fixture_group(item)
            if group is not None:
                item.add_marker(pytest.mark.xdist_group(group))


class Killed(RuntimeError):
    """Raised by `KillAfter`: stands for the process being killed."""


class KillAfter:
    """Wraps an env and raises `Killed` after ``calls`` step calls: a process killed mid-run."""

    def __init__(self, env, calls: int):
        self.env, self.calls = env, calls

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, actions):
        self.calls -= 1
        if self.calls < 0:
            raise Killed("killed")
        return self.env.step(actions)


@pytest.fixture
def kill_after():
    """``kill_after(env, calls)`` -> the env, killed at its ``calls + 1``-th step; catch
    ``kill_after.Killed``."""
    def wrap(env, calls: int) -> KillAfter:
        return KillAfter(env, calls)

    wrap.Killed = Killed
    return wrap


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A finished `skilltree run --budget tiny` (MiniKitchen-MKBL, seed 0), shared by the
    modules that inspect one: (root, the CLI args used, the run directory)."""
    from skilltree.cli import main

    root = tmp_path_factory.mktemp("e2e")
    args = ["run", "--budget", "tiny", "--runs-root", str(root / "runs"), "--no-progress"]
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MINARI_DATASETS_PATH", str(root / "datasets"))
        assert main(args) == 0
    return root, args, root / "runs" / "minikitchen-mkbl-seed0-tiny"


@pytest.fixture
def tiny_datasets(tiny_run, monkeypatch):
    """`tiny_run`, with MINARI_DATASETS_PATH pointing at its datasets for this test."""
    root = tiny_run[0]
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root / "datasets"))
    return tiny_run
