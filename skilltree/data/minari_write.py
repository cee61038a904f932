"""Writing a Minari dataset atomically, in the layout of `skilltree.data.minari_layout`.

Minari writes into a hidden temporary directory next to the final one (Minari skips hidden
directories when it lists datasets) and `skilltree.io.atomic_dir` renames it into place only
after the whole dataset is on disk, so a concurrent reader sees either no dataset or a complete
one, and an interrupted write leaves no directory with that id.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import threading
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import minari
import numpy as np
from minari.data_collector import EpisodeBuffer

from skilltree.data.episode import Episode
from skilltree.data.minari_layout import (
    FORMAT_VERSION,
    INFO_FILLER,
    METADATA_KEY,
    dataset_root,
    id_dir,
    parse_id,
)
from skilltree.data.validate import dataset_error, one_line, validate_episodes
from skilltree.errors import DatasetError
from skilltree.io import atomic_dir, write_json

# `minari.create_dataset_from_buffers` only writes under MINARI_DATASETS_PATH; writes swap that
# process-wide variable, so they are serialised, and a `minari.load_dataset` call in another
# thread of this process during a write would look in the temporary root.
_MINARI_ENV_LOCK = threading.Lock()
_MINARI_NONE_WARNINGS = r"`(code_permalink|author_email|eval_env)` is set to None"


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
    namespace = parse_id(dataset_id)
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
        final = id_dir(root, dataset_id)
        with atomic_dir(final) as tmp:
            stage = tmp / ".stage"
            with _minari_root(stage), warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=_MINARI_NONE_WARNINGS)
                written = minari.create_dataset_from_buffers(
                    dataset_id, buffers, env=env, algorithm_name=algorithm_name,
                    author=author, description=description,
                )
                written.storage.update_metadata({METADATA_KEY: entry})
            os.replace(id_dir(stage, dataset_id) / "data", tmp / "data")
            shutil.rmtree(stage)
    finally:
        env.close()
    _ensure_namespace_metadata(root, namespace)
    return final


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
        seed=None if ep.reset_seed is None else int(ep.reset_seed),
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
