"""Synthetic high-level roll-outs shared by the distillation tests."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from skilltree.distill import HighLevelDataset

NAMES6 = ["microwave", "kettle", "burner", "goal_x", "light", "slide"]
SKILLS4 = ["open microwave", "move kettle", "turn burner", "flip light"]


def random_dataset(seed: int = 0, n_traj: int = 60, length: int = 20, dim: int = 6,
                   completed: Sequence[int] | None = None) -> HighLevelDataset:
    """Policy probabilities that depend on a few features, one constant goal feature. With
    `completed`, one trajectory per entry, trajectory i having completed `completed[i]`
    subtasks; without, `n_traj` trajectories that completed 0-5 at random."""
    rng = np.random.default_rng(seed)
    n = n_traj if completed is None else len(completed)
    states, labels, probs = [], [], []
    for _ in range(n):
        s = rng.random((length, dim))
        s[:, 3] = 0.75  # a constant "goal" dimension
        logits = 6 * np.stack([s[:, 0], s[:, 1], 0.5 * s[:, 2] + 0.5 * s[:, 0], s[:, 4]], axis=1)
        p = np.exp(logits)
        p /= p.sum(axis=1, keepdims=True)
        states.append(s)
        probs.append(p)
        labels.append(np.array([rng.choice(4, p=row) for row in p]))
    done = rng.integers(0, 6, n) if completed is None else np.asarray(completed)
    return HighLevelDataset.from_trajectories(states, labels, done, probs)
