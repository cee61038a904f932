"""Ordered-subtask bookkeeping for N parallel episodes, independent of any simulator.

An environment only has to say, at every step, which subtask conditions hold (an (N, S) bool
array, e.g. "microwave door angle past its goal"). This module turns those into the quantities the
paper's ordered tasks need, the same way for MiniKitchen and for a Franka Kitchen adapter:

- completion EVENT: the first step at which a subtask's condition holds. A condition that later
  stops holding (a door closed again) does not undo the event, and a second opening is no event;
- in-order progress through the task's subtask list and the reward: +1 only for an event of the
  next subtask in order (several in-order events in the same step all count, in task order);
- a task subtask whose event comes before its turn is recorded as out of order and can never be
  rewarded later, so that task can no longer be completed (like skipping a step of a recipe);
- termination when every task subtask has been completed in order. An empty task (play data) is
  never done and never rewarded. Subtasks outside the task are only recorded as events.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from skilltree.errors import SkillTreeError
from skilltree.subtasks import KITCHEN_SUBTASKS, MKBL, MLSH  # noqa: F401 (re-exported)


def subtask_indices(subtasks: Sequence[str], tasks: Sequence[str]) -> np.ndarray:
    """Indices of `tasks` in `subtasks`; unknown or repeated names are a user-facing error."""
    names = list(subtasks)
    out = []
    for name in tasks:
        if name not in names:
            raise SkillTreeError(f"unknown subtask {name!r} in tasks; known: {', '.join(names)}")
        out.append(names.index(name))
    if len(set(out)) != len(out):
        raise SkillTreeError(f"tasks repeat a subtask: {list(tasks)}")
    return np.asarray(out, dtype=np.int64)


def env_mask(mask: np.ndarray | None, num_envs: int) -> np.ndarray:
    """A batched env's (num_envs,) bool mask of the envs an operation applies to; None = all."""
    if mask is None:
        return np.ones(num_envs, dtype=bool)
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != (num_envs,):
        raise ValueError(f"mask must have shape ({num_envs},), got {mask.shape}")
    return mask


class OrderedTaskTracker:
    """Completion events, in-order progress, reward and termination for `num_envs` episodes."""

    STATE_KEYS = ("subtask_done", "completed_in_order", "out_of_order", "progress")

    def __init__(self, subtasks: Sequence[str], tasks: Sequence[str], num_envs: int) -> None:
        self.subtasks = tuple(subtasks)
        self.tasks = tuple(tasks)
        self.num_envs = int(num_envs)
        self.task_index = subtask_indices(self.subtasks, self.tasks)
        self.task_mask = np.zeros(len(self.subtasks), dtype=bool)
        self.task_mask[self.task_index] = True
        n, s = self.num_envs, len(self.subtasks)
        self.subtask_done = np.zeros((n, s), dtype=bool)
        """Events so far: the subtask's condition has held at some step of this episode."""
        self.completed_in_order = np.zeros((n, s), dtype=bool)
        """Task subtasks whose event came at their turn (and was rewarded)."""
        self.out_of_order = np.zeros((n, s), dtype=bool)
        """Task subtasks whose event came before their turn (never rewarded)."""
        self.progress = np.zeros(n, dtype=np.int64)
        """Number of task subtasks completed in order (the ACS contribution)."""

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Clear the bookkeeping of all episodes, or of those where `mask` is True."""
        rows = slice(None) if mask is None else np.asarray(mask, dtype=bool)
        self.subtask_done[rows] = False
        self.completed_in_order[rows] = False
        self.out_of_order[rows] = False
        self.progress[rows] = 0

    def update(self, conditions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Record one step; return (reward (N,) float32, new events (N, S) bool)."""
        conditions = np.asarray(conditions, dtype=bool)
        if conditions.shape != self.subtask_done.shape:
            raise ValueError(
                f"conditions must have shape {self.subtask_done.shape}, got {conditions.shape}"
            )
        events = conditions & ~self.subtask_done
        self.subtask_done |= events
        reward = np.zeros(self.num_envs, dtype=np.float32)
        # Walk the task in order so that two in-order events in one step both count.
        for position, index in enumerate(self.task_index):
            hit = (self.progress == position) & events[:, index]
            self.completed_in_order[:, index] |= hit
            self.progress += hit
            reward += hit
        self.out_of_order |= events & self.task_mask & ~self.completed_in_order
        return reward, events

    @property
    def all_done(self) -> np.ndarray:
        """(N,) bool: every task subtask completed in order (always False for the empty task)."""
        if len(self.tasks) == 0:
            return np.zeros(self.num_envs, dtype=bool)
        return self.progress == len(self.tasks)

    def completed_names(self, env: int) -> list[str]:
        """Task subtasks completed in order by episode `env`, in task order."""
        return [self.tasks[i] for i in range(int(self.progress[env]))]

    def out_of_order_names(self, env: int) -> list[str]:
        """Task subtasks of episode `env` completed out of order, in task order."""
        pairs = zip(self.tasks, self.task_index, strict=True)
        return [name for name, i in pairs if self.out_of_order[env, i]]

    def get_state(self) -> dict[str, np.ndarray]:
        """Copies of the bookkeeping arrays (to restore an episode exactly)."""
        return {key: getattr(self, key).copy() for key in self.STATE_KEYS}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        for key in self.STATE_KEYS:
            current = getattr(self, key)
            value = np.asarray(state[key], dtype=current.dtype)
            if value.shape != current.shape:
                raise ValueError(f"state[{key!r}]: shape {value.shape}, expected {current.shape}")
            current[...] = value
