"""Stage 0 settings: how the play dataset is generated."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Literal

from skilltree.errors import SkillTreeError
from skilltree.fingerprint import EXECUTION, OMIT_AT_DEFAULT


@dataclass
class CollectConfig:
    """How the play dataset is generated."""

    episodes: int = 600
    """Number of play trajectories (each 2-4 random subtasks, never the evaluation sequence)."""
    seed: int = 0
    """Seed of the demonstrator; independent of the run seed so all seeds share one dataset."""
    noise: float | None = None
    """Expert action-noise scale; None = the demonstrator's default."""
    demonstrator: Literal["plan", "feedback"] = field(default="plan", metadata=OMIT_AT_DEFAULT)
    """Franka Kitchen only: `plan` tracks each subtask's plan over time; `feedback` acts on the
    current observation, subtask and per-trajectory style alone. Other families have one
    demonstrator."""
    clean_actions: bool = field(default=False, metadata=OMIT_AT_DEFAULT)
    """MuJoCo families (kitchen, calvin, office): record the demonstrator's action before its
    noise while the noisy one is executed (DART-style labels: the noise widens the states the
    data visits, each labelled with the demonstrator's correction); the executed actions go to
    `extras["executed_actions"]`."""
    oracle_backoff: Literal["random", "home"] = field(default="random", metadata=OMIT_AT_DEFAULT)
    """OGBench families (calvin, office): where each oracle backs off to after its subtask.
    `random`: OGBench's random pose, drawn per subtask and never observed; `home`: one fixed
    pose above the table's centre, so the back-off is a function of the state."""
    workers: int | None = field(default=None, metadata=EXECUTION)
    """Processes generating Franka Kitchen play data (MuJoCo steps one simulation per process);
    None = min(2, os.cpu_count()). The data is the same whatever the number. MiniKitchen's
    generator is vectorised and ignores it."""
    dataset_id: str | None = None
    """Minari id to write; default `<family>/play-<episodes>ep-s<seed>[-feedback][-n<noise>]
    [-clean][-home]-v0`, a tag for each setting away from its default (noise 0.1: `-n0p1`)."""
    overwrite: bool = False
    """Regenerate even if a complete dataset with this id exists."""

    def family_problems(self, family: str) -> list[str]:
        """Why these settings cannot generate `family`'s data (empty: they can)."""
        problems = []
        if self.demonstrator != "plan" and family != "kitchen":
            problems.append(f"collect.demonstrator={self.demonstrator} is for Franka Kitchen "
                            f"only; {family} has one demonstrator")
        if self.clean_actions and family == "minikitchen":
            problems.append("collect.clean_actions is for the MuJoCo families (kitchen, calvin, "
                            "office); MiniKitchen's demonstrator records the actions it executes")
        if self.oracle_backoff != "random" and family not in ("calvin", "office"):
            problems.append(f"collect.oracle_backoff is for the OGBench families (calvin, "
                            f"office); the {family} demonstrator has no such setting")
        return problems

    def resolved_workers(self) -> int:
        if self.workers is None:
            return min(2, os.cpu_count() or 1)
        if self.workers < 1:
            raise SkillTreeError(f"collect.workers must be >= 1, got {self.workers}")
        return int(self.workers)

    def resolved_dataset_id(self, family: str) -> str:
        if self.dataset_id is not None:
            return self.dataset_id
        tag = "" if self.demonstrator == "plan" else f"-{self.demonstrator}"
        tag += "" if self.noise is None else "-n" + f"{self.noise:g}".replace(".", "p")
        tag += "-clean" if self.clean_actions else ""
        tag += "" if self.oracle_backoff == "random" else f"-{self.oracle_backoff}"
        return f"{family}/play-{self.episodes}ep-s{self.seed}{tag}-v0"
