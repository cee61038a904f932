"""Stage 0: generate a task-agnostic play dataset with the scripted demonstrator.

The paper learns from human "kitchen-mixed" play; no dataset can be downloaded here, so every
environment family generates its own with a noisy scripted expert and writes it as a Minari
dataset. The expert's subtask label at each step is stored for later checks of what the learned
skills mean; it is never used for training.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from skilltree.errors import SkillTreeError


@dataclass
class CollectConfig:
    """How the play dataset is generated."""

    episodes: int = 600
    """Number of play trajectories (each 2-4 random subtasks, never the evaluation sequence)."""
    seed: int = 0
    """Seed of the demonstrator; independent of the run seed so all seeds share one dataset."""
    noise: float | None = None
    """Expert action-noise scale; None = the demonstrator's default."""
    dataset_id: str | None = None
    """Minari id to write; default `<family>/play-<episodes>ep-s<seed>-v0`."""
    overwrite: bool = False
    """Regenerate even if a complete dataset with this id exists."""

    def resolved_dataset_id(self, family: str) -> str:
        if self.dataset_id is not None:
            return self.dataset_id
        return f"{family}/play-{self.episodes}ep-s{self.seed}-v0"


def collect(
    config: CollectConfig, family: str, root: Path | None = None, progress: bool = True
) -> dict[str, Any]:
    """Generate and write the play dataset; return its id, path and generation statistics."""
    from skilltree.data.minari_io import dataset_root, load_dataset, write_dataset

    dataset_id = config.resolved_dataset_id(family)
    root = Path(root) if root is not None else dataset_root()
    if not config.overwrite:
        try:
            ds = load_dataset(dataset_id, root=root)
        except FileNotFoundError:
            pass
        except SkillTreeError:
            pass  # an unreadable dataset under this id is regenerated
        else:
            return {"dataset_id": dataset_id, "path": str(ds.path), "episodes": len(ds.episodes),
                    "steps": ds.num_steps, "skipped": True}

    if family != "minikitchen":
        raise SkillTreeError(f"no play-data generator for environment family '{family}'")
    from skilltree.envs.demonstrator import generate_play_episodes

    kwargs: dict[str, Any] = {}
    if config.noise is not None:
        kwargs["noise"] = config.noise
    start = time.perf_counter()
    episodes = _with_progress(
        lambda cb: generate_play_episodes(config.episodes, seed=config.seed, progress=cb, **kwargs),
        total=config.episodes,
        description=f"collect {dataset_id}",
        enabled=progress,
    )
    gen_seconds = time.perf_counter() - start
    path = write_dataset(
        dataset_id,
        episodes,
        env_id="MiniKitchen-v0",
        description=(
            "MiniKitchen task-agnostic play data: each trajectory does 2-4 random subtasks in "
            "random order (never the MKBL or MLSH sequence), by a noisy scripted expert."
        ),
        algorithm_name="skilltree scripted demonstrator",
        root=root,
        extra_metadata={"generator_seed": config.seed, "generation_seconds": gen_seconds},
    )
    steps = int(sum(ep.length for ep in episodes))
    return {"dataset_id": dataset_id, "path": str(path), "episodes": len(episodes),
            "steps": steps, "generation_seconds": gen_seconds, "skipped": False}


def _with_progress(fn, total: int, description: str, enabled: bool):
    """Run `fn(callback)` under a rich progress bar; the callback receives the count done."""
    if not enabled:
        return fn(None)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    with Progress(
        "[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
        TimeElapsedColumn(),
    ) as bar:
        task = bar.add_task(description, total=total)
        return fn(lambda n: bar.update(task, completed=n))
