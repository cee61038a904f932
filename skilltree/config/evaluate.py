"""Evaluation settings: episodes and start states of the final table."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class EvaluateConfig:
    """How policies are evaluated."""

    episodes: int = 100
    """Episodes per policy (the paper's Table 1 averages over episodes and seeds)."""
    num_envs: int = 20
    """Episodes run side by side in the batched environment."""
    seed_offset: int = 10_000
    """Evaluation start states use seed + this offset, so they differ from training episodes."""
