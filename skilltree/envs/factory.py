"""Environments and datasets for a preset: the one place that maps a family to its code.

`make_env` builds the batched environment every stage steps (the preset's task, or its
task-free play variant); `load_play_data` opens the dataset a run learns from and puts its
observations in the layout of the preset's environment (`adapt_dataset`). A new environment
family is added here and in `skilltree.config.presets`.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from skilltree.config.presets import EnvPreset
from skilltree.data.minari_read import OfflineDataset, load_dataset
from skilltree.envs.minikitchen import BatchedMiniKitchen
from skilltree.errors import SkillTreeError


def _kitchen_module(preset: EnvPreset) -> Any:
    """`skilltree.envs.kitchen`, or a one-line error naming the extra it needs."""
    try:
        from skilltree.envs import kitchen  # the optional `kitchen` extra (MuJoCo)
    except ImportError as exc:
        raise SkillTreeError(
            f"--env {preset.name} needs the `kitchen` extra (pip install -e '.[kitchen]'): {exc}"
        ) from None
    return kitchen


def make_env(preset: EnvPreset, num_envs: int, seed: int, play: bool = False,
             max_episode_steps: int | None = None) -> Any:
    """The batched environment of the preset's task (or, with `play`, its task-free variant).

    `max_episode_steps` overrides the preset's horizon (the closed-loop check replays
    demonstrations longer than an evaluation episode on the play env)."""
    tasks = () if play else preset.tasks
    steps = preset.max_episode_steps if max_episode_steps is None else int(max_episode_steps)
    if preset.family == "minikitchen":
        return BatchedMiniKitchen(num_envs, tasks=tasks, max_episode_steps=steps, seed=seed)
    if preset.family == "kitchen":
        return _kitchen_module(preset).BatchedKitchenEnv(num_envs, tasks=tasks,
                                                   max_episode_steps=steps, seed=seed)
    raise SkillTreeError(f"no batched environment for family '{preset.family}'")


def adapt_dataset(preset: EnvPreset, data: OfflineDataset) -> OfflineDataset:
    """The dataset with observations in the layout of the preset's environment.

    Franka Kitchen: a Minari dataset recorded on gymnasium-robotics' `FrankaKitchen-v1` (e.g.
    `D4RL/kitchen/mixed-v2`) has dict observations whose `observation` entry (59 values, which
    `load_dataset` takes by default) is converted to the env's named 39-feature layout (robot
    qpos, robot qvel, object qpos: its first 39 values) with those feature names, so such data
    trains with no conversion step. Data already in the named layout (`skilltree collect`) is
    returned as is; any other width is refused with the expected layouts.
    """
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


def load_play_data(preset: EnvPreset, dataset_ref: str) -> OfflineDataset:
    """Open and validate the dataset `dataset_ref` (Minari id or path) for `preset`."""
    try:
        data = load_dataset(dataset_ref)
    except FileNotFoundError:
        raise SkillTreeError(
            f"dataset '{dataset_ref}' not found under the dataset root; run "
            f"`skilltree collect --env {preset.name}` first (or pass --dataset ID_OR_PATH)"
        ) from None
    return adapt_dataset(preset, data)
