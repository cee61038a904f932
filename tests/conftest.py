"""Fixtures shared by every test directory."""

from __future__ import annotations

import pytest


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
