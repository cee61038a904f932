"""Environments and datasets for a preset: the one place that maps a family to its code.

`make_env` builds the batched environment every stage steps (the preset's task, or its
task-free play variant), in this process or split over worker processes
(`skilltree.envs.parallel`); `load_play_data` opens the dataset a run learns from, puts its
observations in the layout of the preset's environment (`adapt_dataset`) and checks it against
the spaces of that environment's play variant (the task does not change them). A new
environment family is added here and in `skilltree.config.presets`.
"""

from __future__ import annotations

import importlib
import os
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from minari.serialization import deserialize_space

from skilltree.config import Config
from skilltree.config.presets import EnvPreset
from skilltree.data.minari_read import OfflineDataset, load_dataset
from skilltree.data.validate import check_fits_env, dataset_error
from skilltree.envs.minikitchen import (
    BatchedMiniKitchen,
    MiniKitchenEnv,
    sample_start_observations,
)
from skilltree.envs.parallel import EnvMaker, ParallelEnv
from skilltree.envs.reset_seeding import PerEnvSeeding, ResetSeeding, StartObservationSeeding
from skilltree.errors import SkillTreeError
from skilltree.models.features import match_features
from skilltree.models.slots import binding_slots


def _kitchen_module(preset: EnvPreset) -> Any:
    """`skilltree.envs.kitchen`, or a one-line error naming the extra it needs."""
    try:
        from skilltree.envs import kitchen  # the optional `kitchen` extra (MuJoCo)
    except ImportError as exc:
        raise SkillTreeError(
            f"--env {preset.name} needs the `kitchen` extra (pip install -e '.[kitchen]'): {exc}"
        ) from None
    return kitchen


def _ogbench_module(preset: EnvPreset, module: str) -> Any:
    """`skilltree.envs.scene` / `.cube`, or a one-line error naming the extra they need."""
    try:
        return importlib.import_module(f"skilltree.envs.{module}")  # the `ogbench` extra
    except ImportError as exc:
        raise SkillTreeError(
            f"--env {preset.name} needs the `ogbench` extra (pip install -e '.[ogbench]'): {exc}"
        ) from None


def make_env(preset: EnvPreset, num_envs: int, seed: int, play: bool = False,
             max_episode_steps: int | None = None, workers: int = 1) -> Any:
    """The batched environment of the preset's task (or, with `play`, its task-free variant).

    `max_episode_steps` overrides the preset's horizon (the closed-loop check replays
    demonstrations longer than an evaluation episode on the play env). `workers` > 1 steps the
    envs in that many processes (`skilltree.envs.parallel.ParallelEnv`), with the same
    transitions as the serial env of the same seed."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    make, seeding = env_builder(preset, seed, play, max_episode_steps)
    if workers == 1:
        return make(num_envs)
    return ParallelEnv(make, num_envs, workers, seed, seeding)


def env_builder(preset: EnvPreset, seed: int, play: bool = False,
                max_episode_steps: int | None = None) -> tuple[EnvMaker, ResetSeeding]:
    """(``make(num_envs)`` -> the family's serial batched env, how that env seeds its resets):
    what `make_env` builds, and what a `ParallelEnv` needs to split it over workers."""
    tasks = () if play else preset.tasks
    steps = preset.max_episode_steps if max_episode_steps is None else int(max_episode_steps)
    cls: Any
    seeding: ResetSeeding = PerEnvSeeding()
    if preset.family == "minikitchen":
        cls = BatchedMiniKitchen
        seeding = StartObservationSeeding(sample_start_observations)
    elif preset.family == "kitchen":
        cls = _kitchen_module(preset).BatchedKitchenEnv
    elif preset.family == "calvin":
        cls = _ogbench_module(preset, "scene").BatchedSceneEnv
    elif preset.family == "office":
        cls = partial(_ogbench_module(preset, "cube").BatchedCubeEnv,
                      obs_layout=preset.obs_layout)
    else:
        raise SkillTreeError(f"no batched environment for family '{preset.family}'")
    return partial(cls, tasks=tasks, max_episode_steps=steps, seed=seed), seeding


def adapt_dataset(preset: EnvPreset, data: OfflineDataset, play_env: Any | None = None
                  ) -> OfflineDataset:
    """The dataset with observations in the layout of the preset's environment.

    Franka Kitchen: a Minari dataset recorded on gymnasium-robotics' `FrankaKitchen-v1` (e.g.
    `D4RL/kitchen/mixed-v2`) has dict observations whose `observation` entry (59 values, which
    `load_dataset` takes by default) is converted to the env's named 39-feature layout (robot
    qpos, robot qvel, object qpos: its first 39 values) with those feature names, so such data
    trains with no conversion step. Data already in the named layout (`skilltree collect`) is
    returned as is; any other width is refused with the expected layouts. With
    `obs_layout="relational"` the family's relational features are appended to data recorded
    in the absolute layout (`_with_relational_features`), whose names and function come from
    `play_env` (the preset's play env; one is opened and closed here if None).
    """
    if preset.obs_layout == "relational":
        env = play_env if play_env is not None else _play_env(preset)
        try:
            return _with_relational_features(preset, data, env)
        finally:
            if play_env is None:
                env.close()
    if preset.family != "kitchen":
        return data
    kitchen = _kitchen_module(preset)
    names = kitchen.NAMED_FEATURES
    dim = int(data.observation_dim)
    if dim == len(names):
        return data
    if dim == 59:
        episodes = [replace(ep, observations=kitchen.observation_from_raw(ep.observations,
                                                                          "named"))
                    for ep in data.episodes]
        return replace(data, episodes=episodes, observation_dim=len(names),
                       feature_names=names)
    raise SkillTreeError(
        f"dataset '{data.dataset_id}' has {dim}-dim observations; --env {preset.name} needs the "
        f"named Kitchen layout ({len(names)} features, as `skilltree collect` writes) "
        "or FrankaKitchen-v1's 59-dim `observation` (as in D4RL/kitchen/mixed-v2)"
    )


def _with_relational_features(preset: EnvPreset, data: OfflineDataset, env: Any
                              ) -> OfflineDataset:
    """Play data recorded in the absolute layout (as `skilltree collect` writes it) with the
    family's relational features appended, computed by the play env `env` from each step's
    observation."""
    names, absolute, relational = tuple(env.feature_names), env.absolute_dim, env.relational
    dim = int(data.observation_dim)
    if dim == len(names):
        return data
    if dim != absolute:
        raise SkillTreeError(
            f"dataset '{data.dataset_id}' has {dim}-dim observations; --env {preset.name} "
            f"with obs_layout=relational reads the absolute layout ({absolute} features, as "
            f"`skilltree collect` writes) or the relational one ({len(names)})")
    episodes = [replace(ep, observations=np.concatenate(
        [ep.observations, relational(ep.observations)], axis=1).astype(ep.observations.dtype))
        for ep in data.episodes]
    return replace(data, episodes=episodes, observation_dim=len(names), feature_names=names)


def _play_env(preset: EnvPreset) -> Any:
    """One play env of the preset's family, in the layout the stages use."""
    if preset.family == "minikitchen":
        return MiniKitchenEnv()
    if preset.family == "kitchen":
        return _kitchen_module(preset).FrankaKitchenEnv((), obs_layout="named")
    if preset.family == "calvin":
        return _ogbench_module(preset, "scene").SceneTaskEnv()
    if preset.family == "office":
        return _ogbench_module(preset, "cube").CubeTaskEnv(obs_layout=preset.obs_layout)
    raise SkillTreeError(f"no environment for family '{preset.family}'")


def check_feature_options(cfg: Config) -> None:
    """Refuse, before any work, a feature pattern (`pretrain.decoder_features`,
    `pretrain.effect_features`) that matches none of the env's observation features, and
    decoder slots (`pretrain.decoder_slots`) on an observation without object bindings; every
    dataset a stage reads has the env's layout."""
    patterns, effect = cfg.pretrain.decoder_features, cfg.pretrain.effect_features
    if patterns is None and effect is None and not cfg.pretrain.decoder_slots:
        return
    env = _play_env(cfg.preset)
    try:
        names = tuple(env.feature_names)
    finally:
        env.close()
    if patterns is not None:
        match_features(patterns, names, "pretrain.decoder_features")
    if effect is not None:
        match_features(effect, names, "pretrain.effect_features")
    if cfg.pretrain.decoder_slots:
        binding_slots(names, "pretrain.decoder_slots")


RENDERED_FAMILIES = ("kitchen", "calvin", "office")
"""The MuJoCo families, whose scenes `make_render_env` can draw."""


def make_render_env(preset: EnvPreset) -> Any:
    """One play env of the preset's MuJoCo family that renders RGB frames (`render()`), for
    drawing recorded states (`set_state`); needs an OpenGL backend (MUJOCO_GL)."""
    if preset.family == "kitchen":
        return _kitchen_module(preset).FrankaKitchenEnv((), obs_layout="named",
                                                        render_mode="rgb_array")
    if preset.family == "calvin":
        return _ogbench_module(preset, "scene").SceneTaskEnv(render_mode="rgb_array")
    if preset.family == "office":
        return _ogbench_module(preset, "cube").CubeTaskEnv(render_mode="rgb_array",
                                                            obs_layout=preset.obs_layout)
    raise SkillTreeError(f"environment family '{preset.family}' is not rendered in 3-D "
                         f"(rendered: {', '.join(RENDERED_FAMILIES)})")


def _stored_space(data: OfflineDataset, key: str, source: str) -> gym.Space | None:
    if key not in data.metadata:
        return None
    try:
        return deserialize_space(data.metadata[key])
    except Exception as exc:  # minari raises several types for unknown or malformed spaces
        raise dataset_error(source, field=key, problem=f"not a readable space ({exc!r})") from None


def _display(path: Path) -> str:
    try:
        return os.path.relpath(path) if path.is_relative_to(Path.cwd()) else str(path)
    except ValueError:
        return str(path)


def load_play_data(preset: EnvPreset, dataset_ref: str) -> OfflineDataset:
    """Open the dataset `dataset_ref` (Minari id or path) for `preset` and refuse, in one
    line, one its environment cannot replay: widths, dtypes and bounds of observations (after
    `adapt_dataset`) and actions against the play env's spaces (`check_fits_env`)."""
    try:
        data = load_dataset(dataset_ref)
    except FileNotFoundError:
        raise SkillTreeError(
            f"dataset '{dataset_ref}' not found under the dataset root; run "
            f"`skilltree collect --env {preset.name}` first (or pass --dataset ID_OR_PATH)"
        ) from None
    env = _play_env(preset)  # one env for the layout and the spaces (a MuJoCo compile each)
    try:
        data = adapt_dataset(preset, data, env)
        obs_space, act_space = env.observation_space, env.action_space
    finally:
        env.close()
    data_file = _display(data.path / "data" / "main_data.hdf5")
    check_fits_env(
        data.episodes, source=f"{data_file} (for --env {preset.name})",
        env_name=preset.play_env_id, observation_space=obs_space, action_space=act_space,
        stored_observation_space=_stored_space(data, "observation_space", data_file),
        stored_action_space=_stored_space(data, "action_space", data_file),
        feature_names=data.feature_names,
    )
    return data
