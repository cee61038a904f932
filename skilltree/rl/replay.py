"""A NumPy ring buffer of high-level transitions, seeded, checkpointed pickle-free for exact resume.

A transition is ``(s, k, r+, s', terminated, truncated, n_steps)``: the raw state where skill k
was chosen, the summed reward of the env steps the skill ran, the state where it stopped, the
two end flags, and how many env steps it ran (< h when the episode ended inside the skill).
Raw states are stored (not normalised ones) so the buffer does not depend on the skill model.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from skilltree.checkpoint import Checkpoint
from skilltree.errors import ArtifactError
from skilltree.seeding import numpy_rng_state, restore_numpy_rng


class Batch(NamedTuple):
    """A sampled batch of transitions (NumPy arrays, leading dimension B)."""

    obs: np.ndarray
    skill: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    n_steps: np.ndarray


_FIELDS = Batch._fields
_DTYPES = {
    "obs": np.float32,
    "skill": np.int64,
    "reward": np.float32,
    "next_obs": np.float32,
    "terminated": np.bool_,
    "truncated": np.bool_,
    "n_steps": np.int32,
}


class ReplayBuffer:
    """Fixed-capacity FIFO of transitions with uniform sampling from its own Generator."""

    def __init__(self, capacity: int, obs_dim: int, seed: int = 0):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.obs_dim = int(obs_dim)
        self.rng = np.random.default_rng(seed)
        self.pos = 0
        self.size = 0
        # np.zeros maps lazily, so a 1e6 capacity costs memory only as it fills.
        self._data = {
            name: np.zeros((self.capacity, self.obs_dim) if name in ("obs", "next_obs")
                           else (self.capacity,), dtype=_DTYPES[name])
            for name in _FIELDS
        }

    def __len__(self) -> int:
        return self.size

    def add(self, obs: np.ndarray, skill: np.ndarray, reward: np.ndarray, next_obs: np.ndarray,
            terminated: np.ndarray, truncated: np.ndarray, n_steps: np.ndarray) -> None:
        """Append a batch of N transitions (one per env), overwriting the oldest when full."""
        values = dict(obs=obs, skill=skill, reward=reward, next_obs=next_obs,
                      terminated=terminated, truncated=truncated, n_steps=n_steps)
        n = len(np.asarray(skill))
        for name, v in values.items():
            v = np.asarray(v)
            want = (n, self.obs_dim) if name in ("obs", "next_obs") else (n,)
            if v.shape != want:
                raise ValueError(f"replay add: {name} has shape {v.shape}, expected {want}")
        if n > self.capacity:
            raise ValueError(f"replay add: {n} transitions exceed the capacity {self.capacity}")
        idx = (self.pos + np.arange(n)) % self.capacity
        for name, v in values.items():
            self._data[name][idx] = v
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, batch_size: int) -> Batch:
        """``batch_size`` transitions drawn uniformly with replacement."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = self.rng.integers(0, self.size, size=batch_size)
        return Batch(**{name: self._data[name][idx] for name in _FIELDS})

    def contents(self) -> Batch:
        """All stored transitions, oldest first (for tests and inspection)."""
        order = (self.pos + np.arange(self.size)) % self.capacity if self.size == self.capacity \
            else np.arange(self.size)
        return Batch(**{name: self._data[name][order] for name in _FIELDS})

    # -- persistence ----------------------------------------------------------------------------
    def put(self, ckpt: Checkpoint, name: str = "replay") -> None:
        """Add the filled rows (arrays ``<name>.<field>``) and counters + RNG (meta ``name``)."""
        ckpt.put_arrays(name, {field: self._data[field][: self.size] for field in _FIELDS})
        ckpt.meta[name] = {"capacity": self.capacity, "obs_dim": self.obs_dim, "pos": self.pos,
                           "size": self.size, "rng": numpy_rng_state(self.rng)}

    @classmethod
    def restore(cls, ckpt: Checkpoint, name: str = "replay") -> ReplayBuffer:
        """Rebuild a buffer that `put` added to ``ckpt``, RNG state included."""
        where = f"{ckpt.path}: replay {name!r}"
        if name not in ckpt.meta:
            raise ArtifactError(f"{where} missing")
        meta = ckpt.meta[name]
        arrays = ckpt.get_arrays(name)
        buf = cls(meta["capacity"], meta["obs_dim"])
        size = int(meta["size"])
        for field in _FIELDS:
            if field not in arrays or len(arrays[field]) != size:
                raise ArtifactError(f"{where}: field {field!r} missing or not {size} rows long")
            buf._data[field][:size] = arrays[field]
        buf.size, buf.pos = size, int(meta["pos"])
        buf.rng = restore_numpy_rng(meta["rng"])
        return buf
