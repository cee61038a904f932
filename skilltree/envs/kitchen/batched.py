"""`BatchedKitchenEnv`: N `FrankaKitchenEnv` copies behind the project's batched-env protocol,
so the stages drive Franka Kitchen exactly as they drive `BatchedMiniKitchen`."""

from __future__ import annotations

from collections.abc import Sequence

from skilltree.envs.kitchen.env import FrankaKitchenEnv
from skilltree.envs.looped import LoopedBatchEnv
from skilltree.subtasks import MKBL


class BatchedKitchenEnv(LoopedBatchEnv):
    """N FrankaKitchenEnv copies (a loop: MuJoCo steps one simulation at a time); 9-dim
    joint-velocity and gripper actions."""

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
        super().__init__(
            [FrankaKitchenEnv(tasks, obs_layout=obs_layout, max_episode_steps=max_episode_steps)
             for _ in range(num_envs)], act_dim=9, seed=seed)
