"""Random fixed-length windows of offline trajectories, the training samples of Stage 1.

A window starting at step t of an episode holds the h + 1 states s_t .. s_{t+h} and the h actions
a_t .. a_{t+h-1}. Every valid start of every episode is equally likely, so long episodes weigh in
proportion to the number of windows they contain (not one vote per episode). A window may carry a
longer context of c >= h steps for an encoder that reads ahead (`steps`); past the episode's end
it repeats the last state and action, so the valid starts stay those of the h-step window.

All episodes are concatenated once into two flat arrays, and every valid start is precomputed as
a row offset into them; a batch is then one integer draw and one fancy-index gather per array,
with no Python loop per sample (the sampler runs every training step).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from skilltree.data.episode import Episode
from skilltree.errors import DatasetError
from skilltree.seeding import numpy_rng_state, restore_numpy_rng


def window_at(episode: Episode, t: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The window of `steps` actions starting at step t of `episode`: (steps + 1, D) states and
    (steps, A) actions, the last state and action repeated past the episode's end."""
    obs_rows = np.minimum(np.arange(t, t + steps + 1), episode.length)
    act_rows = np.minimum(np.arange(t, t + steps), episode.length - 1)
    return episode.observations[obs_rows], episode.actions[act_rows]


class WindowSampler:
    """Uniform random windows (h + 1 states, h actions) over all valid starts of all episodes.

    Episodes with fewer than `horizon` actions hold no full window and are skipped, with a
    warning that says how many; `skipped_episodes_` lists their positions in `episodes`.
    `steps` (default `horizon`, at least that) is the number of actions each gathered window
    holds, from the same starts: the context of an encoder that reads past the skill's h steps.
    """

    def __init__(self, episodes: Sequence[Episode], horizon: int = 10, seed: int = 0,
                 steps: int | None = None):
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        steps = horizon if steps is None else int(steps)
        if steps < horizon:
            raise ValueError(f"steps must be >= horizon={horizon}, got {steps}")
        self.horizon = int(horizon)
        self.steps = steps
        self.seed = int(seed)
        kept = [i for i, ep in enumerate(episodes) if ep.length >= horizon]
        self.skipped_episodes_ = [i for i, ep in enumerate(episodes) if ep.length < horizon]
        if not kept:
            raise DatasetError(
                f"no episode has at least horizon={horizon} actions "
                f"({len(episodes)} episodes given): no training window can be formed"
            )
        if self.skipped_episodes_:
            warnings.warn(
                f"WindowSampler: skipped {len(self.skipped_episodes_)} of {len(episodes)} episodes "
                f"shorter than horizon={horizon} actions",
                stacklevel=2,
            )
        eps = [episodes[i] for i in kept]
        self.observation_dim = int(eps[0].observations.shape[1])
        self.action_dim = int(eps[0].actions.shape[1])
        self.observations_ = np.concatenate([ep.observations for ep in eps]).astype(np.float32)
        self.actions_ = np.concatenate([ep.actions for ep in eps]).astype(np.float32)

        lengths = np.array([ep.length for ep in eps], dtype=np.int64)
        obs_offsets = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]])
        act_offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        n_starts = lengths - horizon + 1  # starts t = 0 .. T - h
        episode_of_start = np.repeat(np.arange(len(eps)), n_starts)
        first_start = np.concatenate([[0], np.cumsum(n_starts)[:-1]])
        t = np.arange(int(n_starts.sum())) - np.repeat(first_start, n_starts)
        self.start_episode_ = np.asarray(kept, dtype=np.int64)[episode_of_start]
        """Index (into the `episodes` given) of the episode each valid start belongs to."""
        self.start_time_ = t.astype(np.int64)
        """Step t within its episode of each valid start."""
        self._obs_start = obs_offsets[episode_of_start] + t
        self._act_start = act_offsets[episode_of_start] + t
        self._obs_last = (obs_offsets + lengths)[episode_of_start]
        self._act_last = (act_offsets + lengths - 1)[episode_of_start]
        self._obs_steps = np.arange(steps + 1)
        self._act_steps = np.arange(steps)
        self.rng = np.random.default_rng(seed)

    @property
    def num_windows(self) -> int:
        """Number of distinct valid windows (sum over episodes of T - h + 1)."""
        return int(self._obs_start.shape[0])

    def sample_indices(self, batch_size: int) -> np.ndarray:
        """Draw `batch_size` window ids uniformly (with replacement) from the sampler's RNG."""
        return self.rng.integers(0, self.num_windows, size=batch_size)

    def gather(self, window_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The windows with the given ids: (B, steps + 1, D) states and (B, steps, A) actions."""
        window_ids = np.asarray(window_ids, dtype=np.int64)
        obs_rows = self._obs_start[window_ids, None] + self._obs_steps
        act_rows = self._act_start[window_ids, None] + self._act_steps
        if self.steps > self.horizon:  # the context may run past an episode's end
            obs_rows = np.minimum(obs_rows, self._obs_last[window_ids, None])
            act_rows = np.minimum(act_rows, self._act_last[window_ids, None])
        return self.observations_[obs_rows], self.actions_[act_rows]

    def sample(self, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
        """A random batch: (B, steps + 1, D) float32 states and (B, steps, A) float32 actions."""
        return self.gather(self.sample_indices(batch_size))

    # -- exact resume -----------------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """The JSON-serialisable state of the sampler's RNG."""
        return numpy_rng_state(self.rng)

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore the RNG so the next batches equal those after `get_state` was taken."""
        self.rng = restore_numpy_rng(state)


def split_by_trajectory(
    episodes: Sequence[Episode], val_fraction: float, seed: int
) -> tuple[list[Episode], list[Episode]]:
    """Split whole episodes into (train, validation), never windows of the same episode.

    Windows of one trajectory overlap and are strongly correlated, so a window-level split would
    leak training data into validation. At least one episode lands in each part when
    `0 < val_fraction < 1` and there are at least two episodes; `val_fraction == 0` gives an empty
    validation list.
    """
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    n = len(episodes)
    n_val = int(round(val_fraction * n))
    if val_fraction > 0 and n >= 2:
        n_val = min(max(n_val, 1), n - 1)
    perm = np.random.default_rng(seed).permutation(n)
    val_ids = set(perm[:n_val].tolist())
    train = [ep for i, ep in enumerate(episodes) if i not in val_ids]
    val = [ep for i, ep in enumerate(episodes) if i in val_ids]
    return train, val
