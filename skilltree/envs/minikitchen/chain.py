"""Chains of scripted experts: one `SubtaskExpert` per subtask, in order, on one episode (for
tests and examples: does the expert solve MKBL from this state, and with which actions)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from skilltree.envs.minikitchen.batched import BatchedMiniKitchen
from skilltree.envs.minikitchen.env import MiniKitchenEnv
from skilltree.envs.minikitchen.expert import ExpertStyle, SubtaskExpert
from skilltree.envs.minikitchen.world import ACT_DIM, SUBTASKS


@dataclass(frozen=True)
class ChainResult:
    """What `run_expert_chain` did, one entry per requested subtask."""

    success: tuple[bool, ...]
    """Whether the subtask's completion event happened while its expert ran."""
    steps: tuple[int, ...]
    """Env steps its expert used (0 when the chain had already ended)."""
    total_reward: float
    terminated: bool
    truncated: bool
    observations: np.ndarray
    """(T + 1, D) observations of the whole chain."""
    actions: np.ndarray
    """(T, 3) actions."""


def run_expert_chain(
    env: BatchedMiniKitchen | MiniKitchenEnv,
    subtasks: Sequence[str],
    rng: np.random.Generator,
    style: ExpertStyle | None = None,
    max_steps_per_subtask: int = 150,
) -> ChainResult:
    """Run one expert per subtask, in order, from the env's current state (a one-env batch or a
    `MiniKitchenEnv`), until the chain ends or the episode terminates / truncates."""
    if isinstance(env, BatchedMiniKitchen):
        if env.num_envs != 1:
            raise ValueError("run_expert_chain needs a BatchedMiniKitchen with num_envs == 1")
        obs = env.observations()[0]
        done = env.tracker.subtask_done[0].copy()

        def step(a: np.ndarray) -> tuple[np.ndarray, float, bool, bool, np.ndarray]:
            o, r, te, tr, info = env.step(a[None])
            return o[0], float(r[0]), bool(te[0]), bool(tr[0]), info["subtask_done"][0]
    else:
        core = env.unwrapped.core
        obs = core.observations()[0]
        done = core.tracker.subtask_done[0].copy()

        def step(a: np.ndarray) -> tuple[np.ndarray, float, bool, bool, np.ndarray]:
            o, r, te, tr, info = env.step(a)
            return o, r, te, tr, np.array([info["subtask_done"][n] for n in SUBTASKS])

    style = style if style is not None else ExpertStyle()
    observations, actions = [obs], []
    success, steps = [], []
    total, terminated, truncated = 0.0, False, False
    for name in subtasks:
        i = SUBTASKS.index(name)
        expert = SubtaskExpert(name, rng, style, max_steps=max_steps_per_subtask)
        was_done, used = bool(done[i]), 0
        while not (expert.done or terminated or truncated):
            a = expert.act(obs)
            if expert.done:
                break
            obs, r, terminated, truncated, done = step(a)
            observations.append(obs)
            actions.append(a)
            total += r
            used += 1
        success.append(bool(done[i]) and not was_done)
        steps.append(used)
    return ChainResult(
        success=tuple(success),
        steps=tuple(steps),
        total_reward=total,
        terminated=terminated,
        truncated=truncated,
        observations=np.asarray(observations, dtype=np.float32),
        actions=np.asarray(actions, dtype=np.float32).reshape(-1, ACT_DIM),
    )
