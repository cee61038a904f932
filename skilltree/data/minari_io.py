"""Minari dataset I/O: atomic writing, validated loading by id or path, and the dataset root.

Datasets are ordinary Minari 0.5 hdf5 datasets, `<root>/<namespace>/<name>-vN/data/` holding
`metadata.json` and `main_data.hdf5`, so `minari.load_dataset(id)` reads them too (with
`MINARI_DATASETS_PATH=<root>`). What SkillTree adds travels inside the Minari layout:

- Per-step expert subtask labels and `Episode.extras` are episode `infos`. Minari's own collector
  stores infos with T + 1 entries (the reset info, then one per step), so we do the same:
  `infos["subtask"]` and `infos["extras"][name]` have T + 1 entries and entry 0, the reset, is a
  filler -1 (cast to the array's dtype); entry t + 1 belongs to action t. Loading drops entry 0.
- Subtask names, feature names and the caller's `extra_metadata` are stored in `metadata.json`
  under the key `"skilltree"` (Minari keeps unknown metadata keys).

Writing is atomic: Minari writes into a hidden temporary directory next to the final one (Minari
skips hidden directories when it lists datasets) and `skilltree.io.atomic_dir` renames it into
place only after the whole dataset is on disk. A concurrent reader therefore sees either no
dataset or a complete one, and an interrupted write leaves no directory with that id.

Loading reads with h5py directly rather than through `MinariDataset`, so that every error
(truncated file, missing field, NaN, wrong shape) can name the file, the episode and the field.
Only the hdf5 data format is supported, without JPEG-encoded image observations.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import threading
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import h5py
import minari
import numpy as np
from minari.data_collector import EpisodeBuffer
from minari.dataset.minari_dataset import parse_dataset_id
from minari.serialization import deserialize_space

from skilltree.data.episode import Episode
from skilltree.data.validate import (
    check_space_shape,
    dataset_error,
    one_line,
    validate_episode,
    validate_episodes,
)
from skilltree.errors import DatasetError
from skilltree.io import atomic_dir, write_json

__all__ = [
    "DatasetNotFoundError",
    "OfflineDataset",
    "dataset_root",
    "list_local_datasets",
    "load_dataset",
    "write_dataset",
]

METADATA_KEY = "skilltree"
"""Key of SkillTree's own entry in Minari's `metadata.json`."""
FORMAT_VERSION = 1
"""Version of the layout described in the module docstring."""
INFO_FILLER = -1
"""Value of the reset entry (index 0) of the per-step infos we store."""

_ID_RE = re.compile(r"^(?:[-_\w][-_\w/]*[-_\w]+/)?[-_\w]+?-v\d+$")
_EPISODE_FIELDS = ("observations", "actions", "rewards", "terminations", "truncations")
# `minari.create_dataset_from_buffers` only writes under MINARI_DATASETS_PATH; writes swap that
# process-wide variable, so they are serialised, and a `minari.load_dataset` call in another
# thread of this process during a write would look in the temporary root.
_MINARI_ENV_LOCK = threading.Lock()
_MINARI_NONE_WARNINGS = r"`(code_permalink|author_email|eval_env)` is set to None"


class DatasetNotFoundError(DatasetError, FileNotFoundError):
    """No dataset with this id or at this path (also a `FileNotFoundError`, like Minari's)."""


def dataset_root() -> Path:
    """Where dataset ids resolve: `$MINARI_DATASETS_PATH` if set, else `./data/minari`.

    The default is relative to the current working directory (the project root when run from a
    checkout), not Minari's `~/.minari/datasets`, so a project's data stays with the project.
    Set `MINARI_DATASETS_PATH` to share one folder with plain `minari.load_dataset`.
    """
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env).absolute() if env else Path.cwd() / "data" / "minari"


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


# ----------------------------------------------------------------------------------- writing


def write_dataset(
    dataset_id: str,
    episodes: Sequence[Episode],
    env_id: str,
    env_kwargs: dict | None = None,
    *,
    description: str = "",
    author: str = "skilltree",
    algorithm_name: str = "unspecified",
    root: Path | None = None,
    extra_metadata: dict | None = None,
) -> Path:
    """Validate `episodes` and write them as Minari dataset `dataset_id`; return its directory.

    `env_id` / `env_kwargs` are made once with `gymnasium.make` for the spaces and the env spec
    that Minari stores. Subtask and feature names come from `extra_metadata["subtask_names"]` /
    `["feature_names"]` if given, else from the env's `unwrapped.subtask_names` (or `.subtasks`)
    and `unwrapped.feature_names` when those are sequences of strings. Episodes are renumbered
    0..N-1 in order. An existing dataset with this id is replaced: a reader sees the old one, the
    new one or (between two renames) none, never a partial one.
    """
    root = Path(root).absolute() if root is not None else dataset_root()
    namespace = _parse_id(dataset_id)
    env = _make_env(dataset_id, env_id, env_kwargs or {})
    try:
        extra = _jsonable(dict(extra_metadata or {}), dataset_id)
        subtask_names = _names(extra.pop("subtask_names", None), env, ("subtask_names", "subtasks"))
        feature_names = _names(extra.pop("feature_names", None), env, ("feature_names",))
        source = f"{dataset_id} (before writing)"
        validate_episodes(
            episodes, source=source, observation_space=env.observation_space,
            action_space=env.action_space,
            num_subtasks=None if subtask_names is None else len(subtask_names),
        )
        obs_dim = int(np.asarray(episodes[0].observations).shape[1])
        if feature_names is not None and len(feature_names) != obs_dim:
            raise dataset_error(source, field="feature_names", problem=(
                f"{len(feature_names)} names for {obs_dim} observation features"))
        buffers = [_episode_buffer(ep, i, source) for i, ep in enumerate(episodes)]
        entry = {
            "format_version": FORMAT_VERSION,
            "subtask_names": None if subtask_names is None else list(subtask_names),
            "feature_names": None if feature_names is None else list(feature_names),
            "infos_layout": "infos['subtask'] and infos['extras'][name] have T + 1 entries; "
            f"entry 0 (the reset) is the filler {INFO_FILLER}, entry t + 1 belongs to action t",
            "extra": extra,
        }
        final = _id_dir(root, dataset_id)
        with atomic_dir(final) as tmp:
            stage = tmp / ".stage"
            with _minari_root(stage), warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=_MINARI_NONE_WARNINGS)
                written = minari.create_dataset_from_buffers(
                    dataset_id, buffers, env=env, algorithm_name=algorithm_name,
                    author=author, description=description,
                )
                written.storage.update_metadata({METADATA_KEY: entry})
            os.replace(_id_dir(stage, dataset_id) / "data", tmp / "data")
            shutil.rmtree(stage)
    finally:
        env.close()
    _ensure_namespace_metadata(root, namespace)
    return final


def _parse_id(dataset_id: str) -> str | None:
    """Return the namespace of a well-formed `(namespace/)name-vN` id; refuse anything else."""
    if not isinstance(dataset_id, str) or not _ID_RE.fullmatch(dataset_id):
        raise DatasetError(
            f"{dataset_id!r}: malformed dataset id, expected '(namespace/)name-vN'"
        )
    namespace, _, _ = parse_dataset_id(dataset_id)
    return namespace


def _id_dir(root: Path, dataset_id: str) -> Path:
    return root.joinpath(*dataset_id.split("/"))


def _make_env(dataset_id: str, env_id: str, env_kwargs: dict) -> gym.Env:
    """Make the env for its spaces and spec; refuse one whose spec Minari could not store."""
    try:
        env = gym.make(env_id, **env_kwargs)
    except Exception as exc:  # NameNotFound, TypeError for bad kwargs, the env's own errors
        raise DatasetError(
            f"cannot write dataset '{dataset_id}': gymnasium.make({env_id!r}) failed: "
            f"{one_line(exc)}"
        ) from exc
    try:
        env.spec.to_json()
    except (AttributeError, TypeError, ValueError) as exc:
        env.close()
        raise DatasetError(
            f"cannot write dataset '{dataset_id}': the env spec of {env_id!r} cannot be stored "
            f"as JSON (register it with a string entry point 'module:Class' and JSON kwargs): "
            f"{one_line(exc)}"
        ) from exc
    return env


def _names(given: Any, env: gym.Env, attrs: Sequence[str]) -> tuple[str, ...] | None:
    """Names given by the caller, else the first string-sequence attribute of the env."""

    def is_names(value: Any) -> bool:
        return (isinstance(value, Sequence) and not isinstance(value, str)
                and all(isinstance(v, str) for v in value))

    if given is not None:
        if not is_names(given):
            raise DatasetError(f"{attrs[0]} must be a list of strings, got {given!r}")
        return tuple(given)
    for attr in attrs:
        value = getattr(env.unwrapped, attr, None)
        if is_names(value):
            return tuple(value)
    return None


def _jsonable(extra: dict, dataset_id: str) -> dict:
    """Plain-JSON copy of the caller's metadata (NumPy values become numbers and lists)."""

    def convert(obj: Any) -> Any:
        if isinstance(obj, np.ndarray):
            return obj.tolist()
        if isinstance(obj, np.generic):
            return obj.item()
        if isinstance(obj, Path | set | frozenset):
            return str(obj) if isinstance(obj, Path) else sorted(obj)
        raise TypeError(f"{type(obj).__name__} is not JSON serializable")

    try:
        return json.loads(json.dumps(extra, default=convert))
    except (TypeError, ValueError) as exc:
        raise DatasetError(f"cannot write dataset '{dataset_id}': extra_metadata: {exc}") from exc


def _with_reset_filler(per_step: np.ndarray) -> np.ndarray:
    """Prepend the reset entry so a per-step array has Minari's T + 1 info layout."""
    per_step = np.asarray(per_step)
    filler = np.full((1, *per_step.shape[1:]), INFO_FILLER).astype(per_step.dtype)
    return np.concatenate([filler, per_step], axis=0)


def _episode_buffer(ep: Episode, index: int, source: str) -> EpisodeBuffer:
    """Whole stacked arrays, no per-step `add_step_data` (that needs jax)."""
    infos: dict[str, Any] = {}
    if ep.subtasks is not None:
        infos["subtask"] = _with_reset_filler(np.asarray(ep.subtasks, dtype=np.int64))
    if ep.extras:
        for name in ep.extras:
            if not name or "/" in name:
                raise dataset_error(source, index, f"extras/{name}",
                                    "name must be non-empty and contain no '/'")
        infos["extras"] = {k: _with_reset_filler(v) for k, v in ep.extras.items()}
    return EpisodeBuffer(
        id=index,
        observations=np.asarray(ep.observations),
        actions=np.asarray(ep.actions),
        rewards=np.asarray(ep.rewards),
        terminations=np.asarray(ep.terminations, dtype=bool),
        truncations=np.asarray(ep.truncations, dtype=bool),
        infos=infos or None,
    )


@contextlib.contextmanager
def _minari_root(path: Path) -> Iterator[None]:
    """Point Minari's dataset root at `path` for the duration of the block."""
    with _MINARI_ENV_LOCK:
        old = os.environ.get("MINARI_DATASETS_PATH")
        os.environ["MINARI_DATASETS_PATH"] = str(path)
        try:
            yield
        finally:
            if old is None:
                del os.environ["MINARI_DATASETS_PATH"]
            else:
                os.environ["MINARI_DATASETS_PATH"] = old


def _ensure_namespace_metadata(root: Path, namespace: str | None) -> None:
    """Write the `namespace_metadata.json` files Minari's namespace listing looks for."""
    if namespace is None:
        return
    parts = namespace.split("/")
    for depth in range(1, len(parts) + 1):
        file = root.joinpath(*parts[:depth]) / "namespace_metadata.json"
        if not file.exists():
            write_json(file, {})


# ----------------------------------------------------------------------------------- loading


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
    meta_src = _display(meta_file)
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


def _display(path: Path) -> str:
    """Path relative to the working directory when it lies below it: shorter messages."""
    try:
        return str(path.absolute().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def _resolve(id_or_path: str | Path, root: Path) -> Path:
    """The `data/` directory for an id under `root` or for a path to a dataset."""
    candidate: Path | None = None
    if isinstance(id_or_path, str) and _ID_RE.fullmatch(id_or_path):
        candidate = _id_dir(root, id_or_path)
        if candidate.is_dir():
            return candidate / "data"
    path = Path(id_or_path).absolute()
    if path.is_file():
        if path.name != "main_data.hdf5":
            raise dataset_error(_display(path), problem="not a Minari dataset (expected a "
                                "dataset directory or its data/main_data.hdf5)")
        return path.parent
    if (path / "data").is_dir():
        return path / "data"
    if (path / "metadata.json").is_file() or (path / "main_data.hdf5").is_file():
        return path
    if candidate is not None and not path.exists():
        raise DatasetNotFoundError(
            f"dataset '{id_or_path}' not found under {_display(root)} "
            "(set MINARI_DATASETS_PATH or pass root=)"
        )
    raise DatasetNotFoundError(f"{_display(path)}: no Minari dataset there")


def _read_metadata(meta_file: Path) -> dict[str, Any]:
    src = _display(meta_file)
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
    src = _display(data_file)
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
