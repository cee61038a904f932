"""`LoopedBatchEnv`: N single-simulation envs behind the project's batched-env protocol.

The MuJoCo families (Franka Kitchen, the OGBench scene and cube families) step one simulation at
a time, so their batch is a loop over N Gymnasium envs. Each env exposes `tasks`, `subtasks`,
`feature_names`, `reset(seed=)`, `step(action)` with the info keys `subtask_done` (name ->
bool), `tasks_completed`, `num_completed`, `elapsed` and, on a fault, `fault`;
`reset_to_observation(obs, seed=)` and `get_state()` / `set_state(state)`.
`reset_to_seeds(seeds)` restarts recorded episodes exactly (`Episode.reset_seed`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


class LoopedBatchEnv:
    """N envs of one family behind the batched-env protocol (as `BatchedMiniKitchen`):
    `reset(seed, mask)`, `step(actions)` with array infos, no auto-reset,
    `reset_to_observations(obs, mask)`, `get_state() / set_state(state)`, and
    `reset_to_seeds(seeds, mask)`.

    Every `reset` and `reset_to_observations` draws one seed per env from the batch's own
    generator (seeded by `seed`, or by `reset`'s `seed`), masked rows included, so which rows
    are reset never changes the seeds the others get.
    """

    def __init__(self, envs: Sequence[Any], act_dim: int, seed: int | None = None):
        if len(envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {len(envs)}")
        self.envs = list(envs)
        first = self.envs[0]
        self.num_envs = len(self.envs)
        self.tasks = first.tasks
        self.subtasks = first.subtasks
        self.feature_names = first.feature_names
        self.obs_dim = len(self.feature_names)
        self.act_dim = int(act_dim)
        self._rng = np.random.default_rng(seed)
        self._obs = np.zeros((self.num_envs, self.obs_dim), dtype=np.float32)

    def _rows(self, mask: np.ndarray | None) -> np.ndarray:
        if mask is None:
            return np.arange(self.num_envs)
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"mask must have shape ({self.num_envs},), got {mask.shape}")
        return np.flatnonzero(mask)

    def reset(self, seed: int | None = None, mask: np.ndarray | None = None) -> np.ndarray:
        """Reset all envs (or those where `mask` is True); per-env seeds come from `seed`."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        return self.reset_to_seeds(self._rng.integers(0, 2**31, self.num_envs), mask)

    def reset_to_observations(self, obs: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Start each env (or those where `mask` is True) from the state its row of `obs`
        describes (each env's `reset_to_observation`, its noise seeded from this batch)."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape != (self.num_envs, self.obs_dim):
            raise ValueError(
                f"expected observations ({self.num_envs}, {self.obs_dim}), got {obs.shape}"
            )
        seeds = self._rng.integers(0, 2**31, self.num_envs)
        for i in self._rows(mask):
            self._obs[i] = self.envs[i].reset_to_observation(obs[i], seed=int(seeds[i]))
        return self._obs.copy()

    def reset_to_seeds(self, seeds: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Reset env i (or those where `mask` is True) with `reset(seed=seeds[i])`, as the
        recording env was; the batch's own generator is not used."""
        seeds = np.asarray(seeds)
        if seeds.shape != (self.num_envs,):
            raise ValueError(f"expected {self.num_envs} seeds, got shape {seeds.shape}")
        for i in self._rows(mask):
            self._obs[i] = self.envs[i].reset(seed=int(seeds[i]))[0]
        return self._obs.copy()

    def step(self, actions: np.ndarray):
        actions = np.asarray(actions, dtype=np.float32)
        if actions.shape != (self.num_envs, self.act_dim):
            raise ValueError(
                f"actions must have shape ({self.num_envs}, {self.act_dim}), got {actions.shape}"
            )
        n, s = self.num_envs, len(self.subtasks)
        reward = np.zeros(n, np.float32)
        terminated = np.zeros(n, bool)
        truncated = np.zeros(n, bool)
        done = np.zeros((n, s), bool)
        in_order = np.zeros((n, s), bool)
        completed = np.zeros(n, np.int64)
        elapsed = np.zeros(n, np.int64)
        fault = np.zeros(n, bool)
        for i, env in enumerate(self.envs):
            self._obs[i], reward[i], terminated[i], truncated[i], info = env.step(actions[i])
            done[i] = [info["subtask_done"][name] for name in self.subtasks]
            in_order[i] = [name in info["tasks_completed"] for name in self.subtasks]
            completed[i] = info["num_completed"]
            elapsed[i] = info["elapsed"]
            fault[i] = "fault" in info
        info_arrays = {
            "num_completed": completed,
            "subtask_done": done,
            "completed_in_order": in_order,
            "elapsed": elapsed,
            "fault": fault,
        }
        return self._obs.copy(), reward, terminated, truncated, info_arrays

    def get_state(self) -> dict[str, np.ndarray]:
        states = [env.get_state() for env in self.envs]
        return {key: np.stack([st[key] for st in states]) for key in states[0]}

    def set_state(self, state: Mapping[str, np.ndarray]) -> None:
        for i, env in enumerate(self.envs):
            self._obs[i] = env.set_state({key: value[i] for key, value in state.items()})

    def close(self) -> None:
        for env in self.envs:
            env.close()
