"""`BatchedKitchenEnv`: N `FrankaKitchenEnv` copies behind the project's batched-env protocol,
so the stages drive Franka Kitchen exactly as they drive `BatchedMiniKitchen`."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from skilltree.envs.kitchen.env import FrankaKitchenEnv
from skilltree.envs.kitchen.layout import SUBTASKS
from skilltree.subtasks import MKBL


class BatchedKitchenEnv:
    """N FrankaKitchenEnv copies behind the project's batched-env protocol (as
    `BatchedMiniKitchen`): `reset(seed, mask)`, `step(actions)` with array infos, no auto-reset,
    `reset_to_observations(obs)`, `get_state() / set_state(state)`.

    MuJoCo steps one simulation at a time, so this is a loop, not a vectorised core.
    """

    def __init__(
        self,
        num_envs: int,
        tasks: Sequence[str] = MKBL,
        max_episode_steps: int = 280,
        seed: int | None = None,
        obs_layout: str = "named",
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.envs = [
            FrankaKitchenEnv(tasks, obs_layout=obs_layout, max_episode_steps=max_episode_steps)
            for _ in range(num_envs)
        ]
        self.num_envs = int(num_envs)
        self.tasks = self.envs[0].tasks
        self.subtasks = SUBTASKS
        self.feature_names = self.envs[0].feature_names
        self.obs_dim = len(self.feature_names)
        self.act_dim = 9
        self._rng = np.random.default_rng(seed)
        self._obs = np.zeros((num_envs, self.obs_dim), dtype=np.float32)

    def reset(self, seed: int | None = None, mask: np.ndarray | None = None) -> np.ndarray:
        """Reset all envs (or those where `mask` is True); per-env seeds come from `seed`."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        seeds = self._rng.integers(0, 2**31, self.num_envs)
        rows = np.ones(self.num_envs, bool) if mask is None else np.asarray(mask, dtype=bool)
        for i in np.flatnonzero(rows):
            self._obs[i] = self.envs[i].reset(seed=int(seeds[i]))[0]
        return self._obs.copy()

    def reset_to_observations(self, obs: np.ndarray) -> np.ndarray:
        """Start every env from the state its row of `obs` describes (see
        `FrankaKitchenEnv.reset_to_observation`), the noise seeded from this batch's seed."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape != (self.num_envs, self.obs_dim):
            raise ValueError(
                f"expected observations ({self.num_envs}, {self.obs_dim}), got {obs.shape}"
            )
        seeds = self._rng.integers(0, 2**31, self.num_envs)  # observation noise, reproducibly
        for i, env in enumerate(self.envs):
            self._obs[i] = env.reset_to_observation(obs[i], seed=int(seeds[i]))
        return self._obs.copy()

    def step(self, actions: np.ndarray):
        actions = np.asarray(actions, dtype=np.float32)
        n = self.num_envs
        reward = np.zeros(n, np.float32)
        terminated = np.zeros(n, bool)
        truncated = np.zeros(n, bool)
        done = np.zeros((n, len(SUBTASKS)), bool)
        in_order = np.zeros((n, len(SUBTASKS)), bool)
        completed = np.zeros(n, np.int64)
        elapsed = np.zeros(n, np.int64)
        fault = np.zeros(n, bool)
        for i, env in enumerate(self.envs):
            self._obs[i], reward[i], terminated[i], truncated[i], info = env.step(actions[i])
            done[i] = [info["subtask_done"][name] for name in SUBTASKS]
            in_order[i] = [name in info["tasks_completed"] for name in SUBTASKS]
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

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        for i, env in enumerate(self.envs):
            self._obs[i] = env.set_state({key: value[i] for key, value in state.items()})

    def close(self) -> None:
        for env in self.envs:
            env.close()
