"""Evaluation settings: episodes and start states of the final table."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from skilltree.fingerprint import EXECUTION
from skilltree.protocol import evaluation_offset


@dataclass
class EvaluateConfig:
    """How policies are evaluated."""

    episodes: int = 100
    """Episodes per policy (the paper's Table 1 averages over episodes and seeds)."""
    num_envs: int = 20
    """Episodes run side by side in the batched environment."""
    split: Literal["development", "test"] = "development"
    """Which start states the final table uses: development ones (every run), or the reserved
    test ones, only for the table seeds 100-104 (docs/protocol.md), so that no choice made
    during development has seen them."""
    seed_offset: int | None = None
    """Start states use seed + this offset; None = the split's own offset."""
    env_workers: int = field(default=1, metadata=EXECUTION)
    """Worker processes that step the evaluation, roll-out and closed-loop envs
    (`skilltree.envs.parallel`); 1 steps them in this process. Results do not depend on it."""

    def start_seed(self, seed: int) -> int:
        """The generator seed of the final table's start states for run seed `seed`."""
        offset = evaluation_offset(self.split) if self.seed_offset is None else self.seed_offset
        return seed + offset
