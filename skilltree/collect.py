"""Stage 0: generate a task-agnostic play dataset with the scripted demonstrator.

The paper learns from human "kitchen-mixed" play; instead, every environment family here
generates its own with a noisy scripted expert (so a run needs no download) and writes it as a
Minari dataset. The expert's subtask label at each step is stored for later checks of what the
learned skills mean; it is never used for training.

Families: `minikitchen` (the NumPy demonstrator, one process), `kitchen` (Franka Kitchen's
scripted IK experts, `skilltree.envs.franka`, in `workers` processes; needs the `kitchen`
extra), `calvin` and `office` (OGBench's shipped oracles, `skilltree.envs.ogbench_play`, in
`workers` processes; need the `ogbench` extra). Each records on its task-free play env
(`MiniKitchen-v0`, `Kitchen-v0`, `Scene-v0`, `Cube-v0`).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from skilltree.config.collect import CollectConfig
from skilltree.data.minari_layout import dataset_root
from skilltree.data.minari_read import load_dataset
from skilltree.data.minari_write import write_dataset
from skilltree.envs.minikitchen import DEFAULT_NOISE as DEFAULT_MINIKITCHEN_NOISE
from skilltree.envs.minikitchen import generate_play_episodes
from skilltree.errors import SkillTreeError
from skilltree.progress import progress_bar


def collect(
    config: CollectConfig, family: str, root: Path | None = None, progress: bool = True
) -> dict[str, Any]:
    """Generate and write the play dataset; return its id, path and generation statistics.

    A complete dataset under the id is reused, unless its recorded generation settings differ
    from `config`'s (an error: reusing it would train on other data than asked for).
    """
    dataset_id = config.resolved_dataset_id(family)
    if problems := config.family_problems(family):
        raise SkillTreeError("; ".join(problems))
    root = Path(root) if root is not None else dataset_root()
    if not config.overwrite:
        try:
            ds = load_dataset(dataset_id, root=root)
        except FileNotFoundError:
            pass
        except SkillTreeError:
            pass  # an unreadable dataset under this id is regenerated
        else:
            _check_reuse(config, dataset_id, ds.path, ds.metadata)
            return {"dataset_id": dataset_id, "path": str(ds.path), "episodes": len(ds.episodes),
                    "steps": ds.num_steps, "skipped": True}

    if family == "minikitchen":
        return _collect_minikitchen(config, dataset_id, root, progress)
    if family == "kitchen":
        return _collect_kitchen(config, dataset_id, root, progress)
    if family in OGBENCH_PLAY:
        return _collect_ogbench(config, family, dataset_id, root, progress)
    raise SkillTreeError(f"no play-data generator for environment family '{family}'")


def _check_reuse(config: CollectConfig, dataset_id: str, path: Path,
                 metadata: dict[str, Any]) -> None:
    """Raise if the dataset's recorded generation settings are not `config`'s. Settings a
    dataset does not record (written before they existed) are at their defaults."""
    stored = (metadata.get("skilltree") or {}).get("extra") or {}
    # A family-specific setting is at its default elsewhere (`family_problems`), as is what a
    # family's datasets do not record, so every setting can be compared.
    wanted: dict[str, Any] = {"generator_seed": config.seed, "demonstrator": config.demonstrator,
                              "clean_actions": config.clean_actions,
                              "oracle_backoff": config.oracle_backoff}
    if config.noise is not None:
        wanted["noise"] = float(config.noise)
    defaults = {"demonstrator": "plan", "clean_actions": False, "oracle_backoff": "random"}
    for key, value in wanted.items():
        have = stored.get(key, defaults.get(key, value))
        if have != value:
            option = "collect.seed" if key == "generator_seed" else f"collect.{key}"
            raise SkillTreeError(
                f"{path}: dataset '{dataset_id}' was generated with {key}={have!r}, not "
                f"{option}={value!r}; pass --collect.overwrite to regenerate it or "
                "--collect.dataset-id to write another")


def _collect_minikitchen(
    config: CollectConfig, dataset_id: str, root: Path, progress: bool
) -> dict[str, Any]:
    kwargs: dict[str, Any] = {}
    if config.noise is not None:
        kwargs["noise"] = config.noise
    return _generate_and_write(
        lambda cb: generate_play_episodes(config.episodes, seed=config.seed, progress=cb, **kwargs),
        config, dataset_id, root, progress,
        progress_label=f"collect {dataset_id}",
        env_id="MiniKitchen-v0",
        description=(
            "MiniKitchen task-agnostic play data: each trajectory does 2-4 random subtasks in "
            "random order (never the MKBL or MLSH sequence), by a noisy scripted expert."
        ),
        algorithm_name="skilltree scripted demonstrator",
        metadata={"noise": DEFAULT_MINIKITCHEN_NOISE if config.noise is None
                  else float(config.noise)},
        summary_extra={},
    )


KITCHEN_PLAY_ENV_ID = "Kitchen-v0"
"""The task-free Franka Kitchen env (no reward, no termination) the play data is recorded on."""


def _collect_kitchen(
    config: CollectConfig, dataset_id: str, root: Path, progress: bool
) -> dict[str, Any]:
    """Franka Kitchen play data from the scripted IK experts, in `config.workers` processes.

    Each trajectory does 2-4 random subtasks in a random feasible order (never exactly MKBL or
    MLSH), capped at the generator's `PLAY_MAX_STEPS` (520, above the longest 4-subtask chain;
    docs/design.md, "Franka Kitchen: horizon, experts and data"), named observation layout
    (39 features).
    """
    try:
        from skilltree.envs.franka import (
            DEFAULT_NOISE,
            PLAY_MAX_STEPS,
            generate_kitchen_play_episodes,
        )
        from skilltree.envs.kitchen import register_kitchen_envs
    except ImportError as exc:
        raise SkillTreeError(
            f"Franka Kitchen needs the `kitchen` extra (pip install -e '.[kitchen]'): {exc}"
        ) from None

    register_kitchen_envs()
    workers = config.resolved_workers()
    noise = DEFAULT_NOISE if config.noise is None else float(config.noise)
    return _generate_and_write(
        lambda cb: generate_kitchen_play_episodes(
            config.episodes, seed=config.seed, progress=cb, workers=workers, noise=noise,
            demonstrator=config.demonstrator, clean_actions=config.clean_actions,
        ),
        config, dataset_id, root, progress,
        progress_label=f"collect {dataset_id} ({workers} worker{'s' if workers > 1 else ''})",
        env_id=KITCHEN_PLAY_ENV_ID,
        description=(
            "Franka Kitchen (gymnasium-robotics FrankaKitchen-v1) task-agnostic play data: each "
            "trajectory does 2-4 random subtasks in a random feasible order (never the MKBL or "
            f"MLSH sequence), by noisy scripted IK experts ({config.demonstrator}) with a "
            "per-trajectory style."
        ),
        algorithm_name="skilltree scripted Kitchen experts",
        metadata={"workers": workers, "noise": noise, "max_episode_steps": PLAY_MAX_STEPS,
                  "obs_layout": "named", "demonstrator": config.demonstrator,
                  "clean_actions": config.clean_actions},
        summary_extra={"workers": workers},
    )


OGBENCH_PLAY: dict[str, tuple[str, str, str]] = {
    "calvin": ("scene", "Scene-v0", "CALVIN-like play data on OGBench `scene`"),
    "office": ("cube", "Cube-v0", "Office-like play data on OGBench `cube` with 3 containers"),
}
"""Family -> (generator family of `skilltree.envs.ogbench_play`, play env id, description)."""


def _collect_ogbench(
    config: CollectConfig, family: str, dataset_id: str, root: Path, progress: bool
) -> dict[str, Any]:
    """OGBench play data from the shipped oracles (`skilltree.envs.ogbench_play`), in
    `config.workers` processes: 2-4 random feasible subtasks per trajectory, never the
    evaluation chain in order."""
    try:
        from skilltree.envs import ogbench_play
    except ImportError as exc:
        raise SkillTreeError(
            f"--env {family} needs the `ogbench` extra (pip install -e '.[ogbench]'): {exc}"
        ) from None
    generator, env_id, what = OGBENCH_PLAY[family]
    workers = config.resolved_workers()
    noise = ogbench_play.DEFAULT_NOISE if config.noise is None else float(config.noise)
    generate = getattr(ogbench_play, f"generate_{generator}_play_episodes")
    return _generate_and_write(
        lambda cb: generate(config.episodes, seed=config.seed, workers=workers,
                            progress=cb or False, noise=noise,
                            clean_actions=config.clean_actions, backoff=config.oracle_backoff),
        config, dataset_id, root, progress,
        progress_label=f"collect {dataset_id} ({workers} worker{'s' if workers > 1 else ''})",
        env_id=env_id,
        description=(f"{what}: each trajectory does 2-4 random feasible subtasks in random "
                     "order (never the evaluation chain), by OGBench's Markov oracles with a "
                     "per-trajectory speed, noise and idle time."),
        algorithm_name="OGBench manipspace Markov oracles",
        metadata={"workers": workers, "noise": noise, "clean_actions": config.clean_actions,
                  "oracle_backoff": config.oracle_backoff,
                  "max_episode_steps": ogbench_play.FAMILIES[generator].max_steps},
        summary_extra={"workers": workers},
    )


def _generate_and_write(
    generate, config: CollectConfig, dataset_id: str, root: Path, progress: bool, *,
    progress_label: str, env_id: str, description: str, algorithm_name: str,
    metadata: dict[str, Any], summary_extra: dict[str, Any],
) -> dict[str, Any]:
    """Run `generate(progress_callback) -> episodes` (timed), write the Minari dataset with
    `metadata`, and return its summary (plus `summary_extra`)."""
    start = time.perf_counter()
    episodes = _with_progress(generate, total=config.episodes, description=progress_label,
                              enabled=progress)
    gen_seconds = time.perf_counter() - start
    path = write_dataset(
        dataset_id, episodes, env_id=env_id, description=description,
        algorithm_name=algorithm_name, root=root,
        extra_metadata={"generator_seed": config.seed, "generation_seconds": gen_seconds,
                        **metadata},
    )
    steps = int(sum(ep.length for ep in episodes))
    return {"dataset_id": dataset_id, "path": str(path), "episodes": len(episodes),
            "steps": steps, "generation_seconds": gen_seconds, **summary_extra, "skipped": False}


def _with_progress(fn, total: int, description: str, enabled: bool):
    """Run `fn(callback)` under `progress_bar()`; the callback receives the count done."""
    with progress_bar(description, total=total, enabled=enabled) as bar:
        # Disabled, the generator gets no callback at all, as it would without a bar.
        return fn((lambda n: bar.update(completed=n)) if enabled else None)
