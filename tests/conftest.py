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
