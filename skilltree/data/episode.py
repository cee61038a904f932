"""The in-memory episode record shared by demonstrators, dataset I/O and samplers."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Episode:
    """One trajectory s_0, a_0, ..., a_{T-1}, s_T.

    Arrays are float32 (observations, actions, rewards) and bool (terminations, truncations).
    `subtasks` is the scripted expert's label of which subtask it was pursuing at each step
    (index into the environment's subtask list, -1 for none). It is kept for checking what learned
    skills mean and is never used for training.
    """

    observations: np.ndarray
    """(T + 1, obs_dim) states, including the final one."""
    actions: np.ndarray
    """(T, act_dim) actions."""
    rewards: np.ndarray
    """(T,) rewards."""
    terminations: np.ndarray
    """(T,) terminated flags."""
    truncations: np.ndarray
    """(T,) truncated flags."""
    subtasks: np.ndarray | None = None
    """(T,) int expert subtask labels, or None when the data has none."""
    id: int = 0
    """Episode index within its dataset."""
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    """Other per-step arrays (length T), e.g. the expert's phase."""
    reset_seed: int | None = None
    """The seed whose `env.reset(seed=...)` on the recording env gave `observations[0]`, or None.
    It restores the simulator state and its noise stream exactly, which an observation cannot;
    written as the Minari episode's `seed`."""

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])
