"""Stage 0 settings: how the play dataset is generated."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from skilltree.errors import SkillTreeError
from skilltree.fingerprint import EXECUTION


@dataclass
class CollectConfig:
    """How the play dataset is generated."""

    episodes: int = 600
    """Number of play trajectories (each 2-4 random subtasks, never the evaluation sequence)."""
    seed: int = 0
    """Seed of the demonstrator; independent of the run seed so all seeds share one dataset."""
    noise: float | None = None
    """Expert action-noise scale; None = the demonstrator's default."""
    workers: int | None = field(default=None, metadata=EXECUTION)
    """Processes generating Franka Kitchen play data (MuJoCo steps one simulation per process);
    None = min(2, os.cpu_count()). The data is the same whatever the number. MiniKitchen's
    generator is vectorised and ignores it."""
    dataset_id: str | None = None
    """Minari id to write; default `<family>/play-<episodes>ep-s<seed>-v0`."""
    overwrite: bool = False
    """Regenerate even if a complete dataset with this id exists."""

    def resolved_workers(self) -> int:
        if self.workers is None:
            return min(2, os.cpu_count() or 1)
        if self.workers < 1:
            raise SkillTreeError(f"collect.workers must be >= 1, got {self.workers}")
        return int(self.workers)

    def resolved_dataset_id(self, family: str) -> str:
        if self.dataset_id is not None:
            return self.dataset_id
        return f"{family}/play-{self.episodes}ep-s{self.seed}-v0"
