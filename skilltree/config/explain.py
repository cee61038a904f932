"""Explain-stage settings: what is measured and drawn."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass
class ExplainConfig:
    """What the `explain` stage measures and draws."""

    episodes_per_skill: int = 20
    """Episodes per skill for the skill x subtask matrix (policy fixed to that skill)."""
    states_file: Path | None = None
    """Optional .npy/.csv/.json file of states (N, obs_dim) whose decision paths are explained;
    default: the states of the recorded episode."""
    max_path_states: int = 8
    """At most this many states get a written decision path."""
    label_windows: int = 20_000
    """Dataset windows encoded to count demonstrator labels per skill."""
