"""Reading a Minari dataset by id or path, validated field by field, into `OfflineDataset`.

Loading reads with h5py directly rather than through `MinariDataset`, so that every error
(truncated file, missing field, NaN, wrong shape) can name the file, the episode and the field.
Only the hdf5 data format is supported, without JPEG-encoded image observations.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import h5py
import numpy as np
from minari.serialization import deserialize_space

from skilltree.data.episode import Episode
from skilltree.data.minari_layout import (
    ID_PATTERN,
    METADATA_KEY,
    dataset_root,
    display_path,
    id_dir,
)
from skilltree.data.validate import check_space_shape, dataset_error, validate_episode
from skilltree.errors import DatasetError

_EPISODE_FIELDS = ("observations", "actions", "rewards", "terminations", "truncations")


class DatasetNotFoundError(DatasetError, FileNotFoundError):
    """No dataset with this id or at this path (also a `FileNotFoundError`, like Minari's)."""



@dataclass(frozen=True)
class OfflineDataset:
    """A fully read and validated offline dataset."""

    dataset_id: str
    """Minari id recorded in the metadata, e.g. `minikitchen/play-600ep-s0-v0`."""
    path: Path
    """Dataset directory (the one holding `data/`)."""
    episodes: list[Episode]
    """Every episode, flat float32 observations (T + 1, observation_dim) and actions (T, dim)."""
    observation_dim: int
    """Features per (flattened) observation."""
    action_dim: int
    """Features per (flattened) action."""
    feature_names: tuple[str, ...] | None
    """Name of each observation feature (stored, or generated for dict observations), or None."""
    subtask_names: tuple[str, ...] | None
    """Names that `Episode.subtasks` labels index, or None when the dataset has none."""
    env_id: str | None
    """Gymnasium id of the environment that produced the data, if recorded."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments of that environment (from Minari's stored env spec)."""
    metadata: dict[str, Any] = field(default_factory=dict)
    """Minari's `metadata.json` as plain JSON; SkillTree's entry is under `"skilltree"`."""

    @property
    def num_steps(self) -> int:
        """Total number of transitions (actions) over all episodes."""
        return int(sum(ep.length for ep in self.episodes))



def load_dataset(
    id_or_path: str | Path,
    *,
    root: Path | None = None,
    observation_space: gym.Space | None = None,
    action_space: gym.Space | None = None,
    obs_keys: Sequence[str] | None = None,
) -> OfflineDataset:
    """Read and validate every episode of a dataset given by Minari id (under `root`) or path.

    A path may be the dataset directory, its `data/` directory or `data/main_data.hdf5`. The
    expected spaces are the caller's, else the ones in the dataset's metadata. Dict observations
    are flattened by concatenating `obs_keys` in order (default `("observation",)`); a key may
    name a nested entry as `"achieved_goal/kettle"`, and a nested dict is concatenated in key
    order. Raises `DatasetNotFoundError` if nothing is there, `DatasetError` (one line naming
    file, episode and field) for anything unreadable or invalid.
    """
    root = Path(root).absolute() if root is not None else dataset_root()
    data_dir = _resolve(id_or_path, root)
    meta_file = data_dir / "metadata.json"
    metadata = _read_metadata(meta_file)
    meta_src = display_path(meta_file)
    if metadata.get("data_format", "hdf5") != "hdf5":
        raise dataset_error(meta_src, field="data_format", problem=(
            f"{metadata['data_format']!r} is not supported (only hdf5)"))
    obs_space = observation_space or _space(metadata, "observation_space", meta_src)
    act_space = action_space or _space(metadata, "action_space", meta_src)
    entry = metadata.get(METADATA_KEY)
    if entry is not None and not isinstance(entry, dict):
        raise dataset_error(meta_src, field=METADATA_KEY, problem="is not a JSON object")
    subtask_names = _stored_names(entry, "subtask_names", meta_src)

    data_file = data_dir / "main_data.hdf5"
    episodes, generated_names = _read_episodes(
        data_file, metadata, obs_space, act_space, obs_keys, entry is not None,
        None if subtask_names is None else len(subtask_names),
    )
    obs_dim = int(episodes[0].observations.shape[1])
    feature_names = _stored_names(entry, "feature_names", meta_src) or generated_names
    if feature_names is not None and len(feature_names) != obs_dim:
        raise dataset_error(meta_src, field=f"{METADATA_KEY}.feature_names", problem=(
            f"{len(feature_names)} names for {obs_dim} observation features"))
    env_id, env_kwargs = _env_from_spec(metadata.get("env_spec"), meta_src)
    return OfflineDataset(
        dataset_id=str(metadata.get("dataset_id", data_dir.parent.name)),
        path=data_dir.parent,
        episodes=episodes,
        observation_dim=obs_dim,
        action_dim=int(episodes[0].actions.shape[1]),
        feature_names=feature_names,
        subtask_names=subtask_names,
        env_id=env_id,
        env_kwargs=env_kwargs,
        metadata=metadata,
    )


def list_local_datasets(root: Path | None = None) -> list[str]:
    """Sorted ids of the complete datasets under `root` (hidden, in-progress writes excluded)."""
    root = Path(root).absolute() if root is not None else dataset_root()
    found: list[str] = []

    def walk(directory: Path) -> None:
        for child in sorted(directory.iterdir()):
            if not child.is_dir() or child.name.startswith("."):
                continue
            if (child / "data" / "metadata.json").is_file():
                found.append(child.relative_to(root).as_posix())
            else:
                walk(child)

    if root.is_dir():
        walk(root)
    return sorted(found)


def _resolve(id_or_path: str | Path, root: Path) -> Path:
    """The `data/` directory for an id under `root` or for a path to a dataset."""
    candidate: Path | None = None
    if isinstance(id_or_path, str) and ID_PATTERN.fullmatch(id_or_path):
        candidate = id_dir(root, id_or_path)
        if candidate.is_dir():
            return candidate / "data"
    path = Path(id_or_path).absolute()
    if path.is_file():
        if path.name != "main_data.hdf5":
            raise dataset_error(display_path(path), problem="not a Minari dataset (expected a "
                                "dataset directory or its data/main_data.hdf5)")
        return path.parent
    if (path / "data").is_dir():
        return path / "data"
    if (path / "metadata.json").is_file() or (path / "main_data.hdf5").is_file():
        return path
    if candidate is not None and not path.exists():
        raise DatasetNotFoundError(
            f"dataset '{id_or_path}' not found under {display_path(root)} "
            "(set MINARI_DATASETS_PATH or pass root=)"
        )
    raise DatasetNotFoundError(f"{display_path(path)}: no Minari dataset there")


def _read_metadata(meta_file: Path) -> dict[str, Any]:
    src = display_path(meta_file)
    try:
        metadata = json.loads(meta_file.read_text())
    except FileNotFoundError:
        raise dataset_error(src, problem="file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise dataset_error(src, problem=f"not valid JSON ({exc})") from None
    if not isinstance(metadata, dict):
        raise dataset_error(src, problem="not a JSON object")
    return metadata


def _space(metadata: dict, key: str, src: str) -> gym.Space | None:
    """Deserialize a space from the metadata; None if the dataset does not record it."""
    if key not in metadata:
        return None
    try:
        return deserialize_space(metadata[key])
    except Exception as exc:  # json, KeyError, NotImplementedError for unknown space types
        raise dataset_error(src, field=key, problem=f"not a readable space ({exc!r})") from None


def _stored_names(entry: dict | None, key: str, src: str) -> tuple[str, ...] | None:
    value = None if entry is None else entry.get(key)
    if value is None:
        return None
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise dataset_error(src, field=f"{METADATA_KEY}.{key}", problem="not a list of strings")
    return tuple(value)


def _env_from_spec(env_spec: Any, src: str) -> tuple[str | None, dict[str, Any]]:
    """Env id and kwargs from Minari's stored EnvSpec JSON, without importing the env."""
    if env_spec is None:
        return None, {}
    try:
        spec = json.loads(env_spec)
        return str(spec["id"]), dict(spec.get("kwargs") or {})
    except (TypeError, ValueError, KeyError) as exc:
        raise dataset_error(src, field="env_spec", problem=f"unreadable ({exc!r})") from None


def _read_episodes(
    data_file: Path,
    metadata: dict,
    obs_space: gym.Space | None,
    act_space: gym.Space | None,
    obs_keys: Sequence[str] | None,
    has_labels: bool,
    num_subtasks: int | None,
) -> tuple[list[Episode], tuple[str, ...] | None]:
    src = display_path(data_file)
    if not data_file.is_file():
        raise dataset_error(src, problem="file not found")
    try:
        file = h5py.File(data_file, "r")
    except OSError as exc:
        raise dataset_error(src, problem=f"cannot open, truncated or corrupt ({exc})") from None
    episodes: list[Episode] = []
    names: tuple[str, ...] | None = None
    with file:
        total = metadata.get("total_episodes")
        if not isinstance(total, int):
            try:
                total = sum(1 for k in file.keys() if k.startswith("episode_"))
            except (OSError, RuntimeError, KeyError) as exc:
                raise dataset_error(src, problem=f"unreadable, truncated or corrupt ({exc})"
                                    ) from None
        if total == 0:
            raise dataset_error(src, problem="no episodes")
        for i in range(total):
            raw = _read_raw_episode(file, i, src)
            episode, names = _assemble(raw, i, src, obs_space, act_space, obs_keys, has_labels)
            validate_episode(
                episode, source=src, index=i,
                observation_space=None if isinstance(obs_space, gym.spaces.Dict) else obs_space,
                action_space=None if isinstance(act_space, gym.spaces.Dict) else act_space,
                num_subtasks=num_subtasks,
            )
            episodes.append(episode)
    return episodes, names


def _read_node(node: h5py.Group | h5py.Dataset) -> np.ndarray | dict:
    if isinstance(node, h5py.Group):
        return {k: _read_node(node[k]) for k in node.keys()}
    return node[()]


def _read_raw_episode(file: h5py.File, i: int, src: str) -> dict[str, Any]:
    """Every field of `episode_i` as arrays (dicts for groups); I/O errors name the field."""
    current: str | None = None
    try:
        name = f"episode_{i}"
        if name not in file:
            raise dataset_error(src, i, problem=f"group '{name}' missing")
        group = file[name]
        raw: dict[str, Any] = {}
        for current in (*_EPISODE_FIELDS, "infos"):
            if current not in group:
                if current == "infos":
                    continue
                raise dataset_error(src, i, current, "missing")
            raw[current] = _read_node(group[current])
        current = "seed"
        seed = group.attrs.get("seed")
        raw["seed"] = None if seed is None else int(seed)
        return raw
    except DatasetError:
        raise
    except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:
        raise dataset_error(
            src, i, current, f"unreadable, the file is truncated or corrupt ({exc})"
        ) from None


def _flatten(
    value: np.ndarray | dict, space: gym.Space | None, label: str, steps: int, src: str, i: int
) -> tuple[np.ndarray, list[str]]:
    """(steps, features) float32 and a name per feature; dicts concatenated in key order."""
    if isinstance(value, dict):
        keys = list(space.spaces) if isinstance(space, gym.spaces.Dict) else sorted(value)
        parts = [
            _flatten(value[k], _subspace(space, k), f"{label}/{k}", steps, src, i)
            for k in keys if k in value
        ]
        if not parts:
            raise dataset_error(src, i, label, "empty dict")
        return (np.concatenate([p[0] for p in parts], axis=1),
                [n for p in parts for n in p[1]])
    array = np.asarray(value)
    if array.ndim == 0 or len(array) != steps:
        got = len(array) if array.ndim else 0
        raise dataset_error(src, i, label, f"{got} steps, expected {steps} (one more than the "
                            f"{steps - 1} actions)")
    flat = _as_float32(_rows(array), label, src, i)
    key = label.removeprefix("observations/")
    return flat, [f"{key}[{j}]" for j in range(flat.shape[1])]


def _rows(array: np.ndarray) -> np.ndarray:
    """(steps, features): each step flattened (also for 0 steps, where reshape(-1) fails)."""
    return array.reshape(len(array), int(np.prod(array.shape[1:], dtype=np.int64)))


def _subspace(space: gym.Space | None, key: str) -> gym.Space | None:
    if isinstance(space, gym.spaces.Dict) and key in space.spaces:
        return space.spaces[key]
    return None


def _as_float32(array: np.ndarray, label: str, src: str, i: int) -> np.ndarray:
    try:
        return np.asarray(array, dtype=np.float32)
    except (TypeError, ValueError):
        raise dataset_error(src, i, label, f"dtype {array.dtype} is not numeric") from None


def _assemble(
    raw: dict[str, Any],
    i: int,
    src: str,
    obs_space: gym.Space | None,
    act_space: gym.Space | None,
    obs_keys: Sequence[str] | None,
    has_labels: bool,
) -> tuple[Episode, tuple[str, ...] | None]:
    """Check raw shapes against the spaces, flatten observations, restore labels and extras."""
    obs, act = raw["observations"], raw["actions"]
    if isinstance(act, dict):
        raise dataset_error(src, i, "actions", "dict actions are not supported")
    for name, value, space in (("observations", obs, obs_space), ("actions", act, act_space)):
        # A Box given for dict data describes the flattened observation: checked after flattening.
        if space is not None and (isinstance(space, gym.spaces.Dict) or not isinstance(value,
                                                                                      dict)):
            check_space_shape(value, space, source=src, episode=i, field=name)
    act = np.asarray(act)
    if act.ndim == 0:
        raise dataset_error(src, i, "actions", "is a scalar, expected one entry per step")
    steps = len(act)
    names: tuple[str, ...] | None = None
    if isinstance(obs, dict):
        keys = tuple(obs_keys) if obs_keys is not None else ("observation",)
        if obs_keys is None and "observation" not in obs:
            raise dataset_error(src, i, "observations", f"dict with keys {sorted(obs)} and no "
                                "'observation' key: pass obs_keys")
        parts = [
            _flatten(_lookup(obs, k, src, i), _subspace_path(obs_space, k),
                     f"observations/{k}", steps + 1, src, i)
            for k in keys
        ]
        if not parts:
            raise dataset_error(src, i, "observations", "obs_keys is empty")
        flat_obs = np.concatenate([p[0] for p in parts], axis=1)
        names = tuple(n for p in parts for n in p[1])
    else:
        obs = np.asarray(obs)
        if obs.ndim == 0:
            raise dataset_error(src, i, "observations", "is a scalar, expected one per step")
        flat_obs = _as_float32(_rows(obs), "observations", src, i)
    subtasks, extras = None, {}
    infos = raw.get("infos")
    if has_labels and isinstance(infos, dict):
        if "subtask" in infos:
            subtasks = _drop_reset(infos["subtask"], steps, "infos/subtask", src, i)
            subtasks = subtasks.astype(np.int64)
        for k, v in (infos.get("extras") or {}).items():
            extras[k] = _drop_reset(v, steps, f"infos/extras/{k}", src, i)
    episode = Episode(
        observations=flat_obs,
        actions=_as_float32(_rows(act), "actions", src, i),
        rewards=_as_float32(np.asarray(raw["rewards"]), "rewards", src, i),
        terminations=np.asarray(raw["terminations"]).astype(bool),
        truncations=np.asarray(raw["truncations"]).astype(bool),
        subtasks=subtasks,
        id=i,
        extras=extras,
        reset_seed=raw.get("seed"),
    )
    return episode, names


def _lookup(obs: dict, key: str, src: str, i: int) -> np.ndarray | dict:
    value: Any = obs
    for part in key.split("/"):
        if not isinstance(value, dict) or part not in value:
            raise dataset_error(src, i, f"observations/{key}", "missing (obs_keys entry)")
        value = value[part]
    return value


def _subspace_path(space: gym.Space | None, key: str) -> gym.Space | None:
    for part in key.split("/"):
        space = _subspace(space, part)
    return space


def _drop_reset(value: Any, steps: int, label: str, src: str, i: int) -> np.ndarray:
    """Per-step info stored with the reset entry first (T + 1 long): return entries 1..T."""
    array = np.asarray(value)
    if array.ndim == 0 or len(array) != steps + 1:
        got = len(array) if array.ndim else 0
        raise dataset_error(src, i, label, f"length {got}, expected {steps + 1} "
                            "(reset entry + one per action)")
    return array[1:]
