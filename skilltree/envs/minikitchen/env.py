"""`MiniKitchenEnv`: one MiniKitchen episode behind the Gymnasium API, for `gymnasium.make`,
the environment checker and the Minari datasets (the stages use `BatchedMiniKitchen`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from skilltree.envs.minikitchen.batched import BatchedMiniKitchen
from skilltree.envs.minikitchen.render import render_observation
from skilltree.envs.minikitchen.world import (
    ACT_DIM,
    FEATURE_NAMES,
    MAX_EPISODE_STEPS,
    OBS_DIM,
    OBS_HIGH,
    OBS_LOW,
    SUBTASKS,
    sample_start_observations,
)


class MiniKitchenEnv(gym.Env):
    """One MiniKitchen episode with the Gymnasium API (wraps `BatchedMiniKitchen(1)`).

    It truncates itself at `max_episode_steps`; register it without a TimeLimit.
    `reset(options={"observation": obs})` starts from a given observation instead of a random one.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 12}

    def __init__(
        self,
        tasks: Sequence[str] = (),
        max_episode_steps: int = MAX_EPISODE_STEPS,
        render_mode: str | None = None,
        image_size: int = 256,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        self.core = BatchedMiniKitchen(1, tasks=tuple(tasks), max_episode_steps=max_episode_steps)
        self.tasks = self.core.tasks
        self.subtasks = SUBTASKS
        self.feature_names = FEATURE_NAMES
        self.render_mode = render_mode
        self.image_size = int(image_size)
        self.observation_space = gym.spaces.Box(OBS_LOW, OBS_HIGH, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACT_DIM,), dtype=np.float32)
        self._obs = self.core.observations()[0]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options is not None and "observation" in options:
            start = np.asarray(options["observation"], dtype=np.float32).reshape(1, OBS_DIM)
        else:
            start = sample_start_observations(self.np_random, 1)
        self._obs = self.core.reset_to_observations(start)[0]
        return self._obs.copy(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, _ = self.core.step(
            np.asarray(action, dtype=np.float32).reshape(1, ACT_DIM)
        )
        self._obs = obs[0]
        done = bool(terminated[0]), bool(truncated[0])
        return obs[0].copy(), float(reward[0]), done[0], done[1], self._info()

    def _info(self) -> dict[str, Any]:
        tracker = self.core.tracker
        return {
            "tasks_completed": tracker.completed_names(0),
            "tasks_out_of_order": tracker.out_of_order_names(0),
            "num_completed": int(tracker.progress[0]),
            "subtask_done": {
                name: bool(tracker.subtask_done[0, i]) for i, name in enumerate(SUBTASKS)
            },
        }

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return render_observation(self._obs, self.image_size)
