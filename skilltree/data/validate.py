"""Episode validation with one-line errors that name the file, the episode and the field.

A bad offline dataset otherwise fails far from its cause (a NaN loss after an hour of training, a
shape error deep inside a sampler). Every check here raises `DatasetError` with a message of the
form `<source>: episode <i>: field '<name>': <problem>`, e.g. `data/minari/x/play-v0/data/
main_data.hdf5: episode 3: field 'observations': contains NaN at step 17` (on one line).

The same checks run on in-memory episodes before they are written (`validate_episodes`) and on
arrays read back from a file (`minari_read.load_dataset` calls `check_*` per field, then
`validate_episode` on the assembled record).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import gymnasium as gym
import numpy as np

from skilltree.data.episode import Episode
from skilltree.errors import DatasetError

__all__ = [
    "check_finite",
    "check_space_shape",
    "dataset_error",
    "flat_dim",
    "one_line",
    "validate_episode",
    "validate_episodes",
]


def one_line(text: object) -> str:
    """Collapse whitespace so a wrapped library message (h5py's are multi-line) fits one line."""
    return " ".join(str(text).split())


def dataset_error(
    source: str, episode: int | None = None, field: str | None = None, problem: str = "invalid"
) -> DatasetError:
    """Build the one-line `DatasetError`: `source: episode i: field 'f': problem`."""
    parts = [source]
    if episode is not None:
        parts.append(f"episode {episode}")
    if field is not None:
        parts.append(f"field '{field}'")
    parts.append(one_line(problem))
    return DatasetError(": ".join(parts))


def flat_dim(space: gym.Space) -> int:
    """Length of one step of `space` once flattened to a vector (Box: prod(shape); Dict: sum)."""
    if isinstance(space, gym.spaces.Box):
        return int(np.prod(space.shape, dtype=np.int64))
    return int(gym.spaces.flatdim(space))


def check_finite(array: np.ndarray, *, source: str, episode: int | None, field: str) -> None:
    """Refuse NaN or +-inf, naming the first bad step (integer and bool arrays are always ok)."""
    array = np.asarray(array)
    if not np.issubdtype(array.dtype, np.inexact) or array.size == 0:
        return
    bad = ~np.isfinite(array)
    if not bad.any():
        return
    first = np.unravel_index(int(np.argmax(bad)), array.shape)
    kind = "NaN" if np.isnan(array[first]) else "inf"
    where = f" at step {int(first[0])}" if array.ndim >= 1 else ""
    raise dataset_error(source, episode, field, f"contains {kind}{where}")


def check_space_shape(
    value: np.ndarray | Mapping[str, object],
    space: gym.Space,
    *,
    source: str,
    episode: int | None,
    field: str,
) -> None:
    """Check stacked per-step data (leading axis = steps) against a space's per-step shape.

    A Dict space is checked key by key (field `observations/<key>`), so a D4RL-style dict
    observation with a wrong component names that component.
    """
    if isinstance(space, gym.spaces.Dict):
        if not isinstance(value, Mapping):
            raise dataset_error(
                source, episode, field,
                f"is a single array but the space is a Dict with keys {list(space.spaces)}",
            )
        for key, subspace in space.spaces.items():
            if key not in value:
                raise dataset_error(source, episode, f"{field}/{key}", "missing")
            check_space_shape(
                value[key], subspace, source=source, episode=episode, field=f"{field}/{key}"
            )
        return
    if isinstance(value, Mapping):
        raise dataset_error(
            source, episode, field,
            f"is a dict with keys {sorted(value)} but the space is {type(space).__name__}",
        )
    expected = space.shape
    if expected is None:
        return  # Text, Graph, ...: no fixed per-step shape to compare
    got = tuple(np.shape(value)[1:])
    if got != tuple(expected):
        raise dataset_error(
            source, episode, field, f"step shape {got}, expected {tuple(expected)} from the space"
        )


def _check_length(
    array: np.ndarray, expected: int, why: str, *, source: str, episode: int | None, field: str
) -> None:
    if np.ndim(array) < 1:
        raise dataset_error(source, episode, field, f"is a scalar, expected length {expected}")
    if len(array) != expected:
        raise dataset_error(
            source, episode, field, f"length {len(array)}, expected {expected} ({why})"
        )


def validate_episode(
    episode: Episode,
    *,
    source: str = "<memory>",
    index: int | None = None,
    observation_space: gym.Space | None = None,
    action_space: gym.Space | None = None,
    num_subtasks: int | None = None,
) -> None:
    """Refuse an episode that would break training, with a one-line `DatasetError`.

    Checks, in order: 2-D observations/actions, at least one action, T + 1 observations for T
    actions, rewards / terminations / truncations / subtasks / extras of length T, per-step
    observation and action sizes against the spaces (flattened size, since `Episode` arrays are
    flat), subtask labels in [-1, num_subtasks), and finite observations, actions and rewards.
    """
    i = episode.id if index is None else index
    obs, act = np.asarray(episode.observations), np.asarray(episode.actions)
    for name, arr in (("observations", obs), ("actions", act)):
        if arr.ndim != 2:
            raise dataset_error(
                source, i, name, f"shape {arr.shape}, expected 2-D (steps, features)"
            )
    steps = act.shape[0]
    if steps == 0:
        raise dataset_error(source, i, "actions", "empty episode (0 actions)")
    if obs.shape[0] != steps + 1:
        raise dataset_error(
            source, i, "observations",
            f"{obs.shape[0]} steps, expected {steps + 1} (one more than the {steps} actions)",
        )
    per_step = [
        ("rewards", episode.rewards),
        ("terminations", episode.terminations),
        ("truncations", episode.truncations),
    ]
    if episode.subtasks is not None:
        per_step.append(("subtasks", episode.subtasks))
    per_step += [(f"extras/{k}", v) for k, v in episode.extras.items()]
    for name, arr in per_step:
        _check_length(np.asarray(arr), steps, "one per action", source=source, episode=i,
                      field=name)
    if np.ndim(episode.rewards) != 1:
        raise dataset_error(source, i, "rewards", f"shape {np.shape(episode.rewards)}, "
                            "expected 1-D")
    for name, arr, space in (("observations", obs, observation_space),
                             ("actions", act, action_space)):
        if space is not None and arr.shape[1] != flat_dim(space):
            raise dataset_error(
                source, i, name,
                f"{arr.shape[1]} features per step, expected {flat_dim(space)} from the space",
            )
    if episode.subtasks is not None:
        labels = np.asarray(episode.subtasks)
        if not np.issubdtype(labels.dtype, np.integer):
            raise dataset_error(source, i, "subtasks", f"dtype {labels.dtype}, expected integer")
        if labels.size and labels.min() < -1:
            raise dataset_error(source, i, "subtasks", f"label {int(labels.min())} below -1")
        if num_subtasks is not None and labels.size and labels.max() >= num_subtasks:
            raise dataset_error(
                source, i, "subtasks",
                f"label {int(labels.max())} out of range for {num_subtasks} subtask names",
            )
    for name, arr in (("observations", obs), ("actions", act), ("rewards", episode.rewards)):
        check_finite(arr, source=source, episode=i, field=name)


def validate_episodes(
    episodes: Sequence[Episode],
    *,
    source: str = "<memory>",
    observation_space: gym.Space | None = None,
    action_space: gym.Space | None = None,
    num_subtasks: int | None = None,
) -> None:
    """Validate every episode (numbered by position) and refuse an empty dataset."""
    if len(episodes) == 0:
        raise dataset_error(source, problem="no episodes")
    for i, episode in enumerate(episodes):
        validate_episode(
            episode, source=source, index=i, observation_space=observation_space,
            action_space=action_space, num_subtasks=num_subtasks,
        )
