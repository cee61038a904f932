"""The high-level roll-out records distillation learns from, and data cleaning (the paper's DC).

A `HighLevelDataset` is validated once and frozen, so every later step (cleaning, splitting,
fitting) can trust its shapes and dtypes.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from skilltree.errors import DatasetError, SkillTreeError
from skilltree.tensorfiles import load_tensors, save_tensors

FIELDS = ("states", "labels", "trajectory_ids", "completed", "policy_probs")
"""The arrays of a `HighLevelDataset`, also the names in its safetensors file."""


@dataclass(frozen=True)
class HighLevelDataset:
    """(state, skill) records of high-level steps, grouped into trajectories.

    Arrays are copied, converted to fixed dtypes and made read-only, so a dataset that passed
    validation stays valid. Trajectory ids are 0..T-1 and index `completed`.
    """

    states: np.ndarray
    """(N, D) float64 states at high-level decision steps."""
    labels: np.ndarray
    """(N,) int64 skill the policy executed there (a sample of pi_h, or its argmax when the
    roll-out acted greedily)."""
    trajectory_ids: np.ndarray
    """(N,) int64 trajectory of each state, in 0..T-1."""
    completed: np.ndarray
    """(T,) int64 subtasks each trajectory completed (what data cleaning filters on)."""
    policy_probs: np.ndarray | None = None
    """(N, K) float64 pi_h(.|s) at each state, or None; without it `labels` are taken to be the
    most likely skills."""

    def __post_init__(self) -> None:
        states = np.array(self.states, dtype=np.float64)
        labels = np.array(self.labels)
        traj = np.array(self.trajectory_ids)
        completed = np.array(self.completed)
        if states.ndim != 2:
            raise DatasetError(f"HighLevelDataset: states must be (N, D), got shape {states.shape}")
        n = states.shape[0]
        for name, arr in (("labels", labels), ("trajectory_ids", traj)):
            if arr.shape != (n,):
                raise DatasetError(f"HighLevelDataset: {name} must be ({n},), got {arr.shape}")
            if n and not np.issubdtype(arr.dtype, np.integer):
                raise DatasetError(f"HighLevelDataset: {name} must be integers, got {arr.dtype}")
        integer_completed = completed.size == 0 or np.issubdtype(completed.dtype, np.integer)
        if completed.ndim != 1 or not integer_completed:
            raise DatasetError(
                f"HighLevelDataset: completed must be a 1-D int array, got {completed.dtype} "
                f"{completed.shape}"
            )
        if not np.all(np.isfinite(states)):
            row = int(np.argwhere(~np.isfinite(states))[0, 0])
            raise DatasetError(f"HighLevelDataset: state {row} is not finite")
        if n and labels.min() < 0:
            raise DatasetError(f"HighLevelDataset: negative skill label {int(labels.min())}")
        if n and (traj.min() < 0 or traj.max() >= completed.shape[0]):
            raise DatasetError(
                f"HighLevelDataset: trajectory ids must lie in 0..{completed.shape[0] - 1}, got "
                f"{int(traj.min())}..{int(traj.max())}"
            )
        probs = None
        if self.policy_probs is not None:
            probs = np.array(self.policy_probs, dtype=np.float64)
            if probs.ndim != 2 or probs.shape[0] != n:
                raise DatasetError(
                    f"HighLevelDataset: policy_probs must be ({n}, K), got {probs.shape}"
                )
            if n and labels.max() >= probs.shape[1]:
                raise DatasetError(
                    f"HighLevelDataset: label {int(labels.max())} >= K = {probs.shape[1]} skills"
                )
            if not np.all(np.isfinite(probs)) or np.any(probs < 0):
                raise DatasetError("HighLevelDataset: policy_probs must be finite and >= 0")
        for name, arr in (
            ("states", states),
            ("labels", labels.astype(np.int64)),
            ("trajectory_ids", traj.astype(np.int64)),
            ("completed", completed.astype(np.int64)),
            ("policy_probs", probs),
        ):
            if arr is not None:
                arr.flags.writeable = False
            object.__setattr__(self, name, arr)

    @classmethod
    def from_trajectories(
        cls,
        states: Sequence[np.ndarray],
        labels: Sequence[np.ndarray],
        completed: Sequence[int],
        policy_probs: Sequence[np.ndarray] | None = None,
    ) -> HighLevelDataset:
        """Stack per-trajectory records (trajectory i gets id i), the shape a roll-out loop has."""
        if not (len(states) == len(labels) == len(completed)):
            raise DatasetError(
                f"HighLevelDataset: {len(states)} state arrays, {len(labels)} label arrays and "
                f"{len(completed)} completion counts; they must match"
            )
        if policy_probs is not None and len(policy_probs) != len(states):
            raise DatasetError(
                f"HighLevelDataset: {len(policy_probs)} probability arrays for {len(states)} "
                f"trajectories"
            )
        if not states:
            raise DatasetError("HighLevelDataset: no trajectories")
        ids = [np.full(len(s), i, dtype=np.int64) for i, s in enumerate(states)]
        return cls(
            states=np.concatenate([np.asarray(s, dtype=np.float64) for s in states]),
            labels=np.concatenate([np.asarray(lab) for lab in labels]).astype(np.int64),
            trajectory_ids=np.concatenate(ids),
            completed=np.asarray(completed, dtype=np.int64),
            policy_probs=None if policy_probs is None else np.concatenate(policy_probs),
        )

    @classmethod
    def concatenate(cls, parts: Sequence[HighLevelDataset]) -> HighLevelDataset:
        """One dataset of all `parts`' trajectories, in order (part j's ids shifted past part
        j-1's). Probabilities are kept only when every part has them."""
        if not parts:
            raise DatasetError("HighLevelDataset.concatenate: no datasets")
        offsets = np.cumsum([0] + [p.n_trajectories for p in parts[:-1]])
        probs = None
        if all(p.policy_probs is not None for p in parts):
            probs = np.concatenate([p.policy_probs for p in parts])
        return cls(
            states=np.concatenate([p.states for p in parts]),
            labels=np.concatenate([p.labels for p in parts]),
            trajectory_ids=np.concatenate([p.trajectory_ids + o for p, o in zip(parts, offsets,
                                                                                strict=True)]),
            completed=np.concatenate([p.completed for p in parts]),
            policy_probs=probs,
        )

    @property
    def n_states(self) -> int:
        return int(self.states.shape[0])

    @property
    def n_trajectories(self) -> int:
        return int(self.completed.shape[0])

    def most_likely(self) -> np.ndarray:
        """The policy's most likely skill per state: argmax of `policy_probs`, else `labels`."""
        if self.policy_probs is None:
            return self.labels
        return np.argmax(self.policy_probs, axis=1).astype(np.int64)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the arrays to a safetensors file (atomically; `policy_probs` only when set)."""
        save_tensors(path, {name: getattr(self, name) for name in FIELDS
                            if getattr(self, name) is not None})

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> HighLevelDataset:
        """The dataset `save` wrote (validated again on construction)."""
        arrays = load_tensors(path, as_numpy=True)
        return cls(**{name: arrays.get(name) for name in FIELDS})

    def decision_index(self) -> np.ndarray:
        """(N,) int64 position of each state within its trajectory (0 = its first decision);
        states of one trajectory are in the order they were visited."""
        index = np.zeros(len(self.trajectory_ids), dtype=np.int64)
        for t in np.unique(self.trajectory_ids):
            rows = np.flatnonzero(self.trajectory_ids == t)
            index[rows] = np.arange(len(rows))
        return index

    def select_trajectories(self, keep: np.ndarray) -> HighLevelDataset:
        """The dataset restricted to trajectories `keep` (ids), renumbered 0..len(keep)-1.

        States keep their original order; the new id of a trajectory is its rank in sorted `keep`.
        """
        keep = np.unique(np.asarray(keep, dtype=np.int64))
        if keep.size and (keep[0] < 0 or keep[-1] >= self.n_trajectories):
            raise DatasetError(
                f"HighLevelDataset: trajectory ids to keep must lie in 0..{self.n_trajectories - 1}"
            )
        mask = np.isin(self.trajectory_ids, keep)
        new_id = np.full(self.n_trajectories, -1, dtype=np.int64)
        new_id[keep] = np.arange(keep.size)
        return HighLevelDataset(
            states=self.states[mask],
            labels=self.labels[mask],
            trajectory_ids=new_id[self.trajectory_ids[mask]],
            completed=self.completed[keep],
            policy_probs=None if self.policy_probs is None else self.policy_probs[mask],
        )

    def split_by_trajectory(
        self, heldout_fraction: float, rng: np.random.Generator
    ) -> tuple[HighLevelDataset, HighLevelDataset]:
        """(train, held-out) with whole trajectories on each side, so no episode leaks across.

        round(fraction * T) trajectories are held out, at least one when the fraction is positive
        and at least one always stays for training.
        """
        if not 0.0 <= heldout_fraction < 1.0:
            raise SkillTreeError(f"heldout_fraction must be in [0, 1), got {heldout_fraction}")
        t = self.n_trajectories
        n_held = heldout_count(t, heldout_fraction)
        if n_held >= t:
            raise DatasetError(
                f"HighLevelDataset: {t} trajectory(ies) cannot be split into a training part and "
                f"{n_held} held-out trajectory(ies); record more episodes or set heldout_fraction=0"
            )
        order = rng.permutation(t)
        return self.select_trajectories(order[n_held:]), self.select_trajectories(order[:n_held])


def heldout_count(n_trajectories: int, heldout_fraction: float) -> int:
    """How many of `n_trajectories` `split_by_trajectory` holds out: round(fraction * T), at
    least one when the fraction is positive."""
    n_held = int(round(heldout_fraction * n_trajectories))
    return max(n_held, 1) if heldout_fraction > 0 else n_held


def min_trajectories_to_split(heldout_fraction: float) -> int:
    """The fewest trajectories `split_by_trajectory(heldout_fraction)` can split, keeping at
    least one for training: what a fit needs after data cleaning."""
    t = 1
    while heldout_count(t, heldout_fraction) >= t:
        t += 1
    return t


def dc_filter(data: HighLevelDataset, threshold: int | None) -> HighLevelDataset:
    """Data cleaning: keep exactly the trajectories that completed MORE than `threshold` subtasks.

    `None` keeps everything. Removing failed episodes keeps the tree from imitating the policy
    where it was wrong, which is what the paper's DC variant does.
    """
    if threshold is None:
        return data
    return data.select_trajectories(np.flatnonzero(data.completed > threshold))


def effective_dc_threshold(completed: np.ndarray, threshold: int, min_fraction: float) -> int:
    """The largest threshold <= `threshold` that keeps at least max(1, ceil(min_fraction * T))
    of the T trajectories (kept = completed MORE than it); -1 keeps every trajectory."""
    completed = np.asarray(completed, dtype=np.int64)
    need = max(1, int(np.ceil(min_fraction * completed.size)))
    t = int(threshold)
    while t >= 0 and int(np.sum(completed > t)) < need:
        t -= 1
    return t
