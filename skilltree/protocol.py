"""The evaluation protocol's seeds: which run seeds and which start states serve which purpose.

Every batch of episodes is started from one generator seed E (`run_episodes(..., seed=E)`), so a
role's start states are fixed by E = run seed + the role's offset. The offsets below keep the
roles apart for every run seed the protocol uses, so that training, model selection,
distillation, development evaluation and the reserved test states never share start states
(`tests/test_protocol.py` checks it). docs/protocol.md explains the protocol in prose.
"""

from __future__ import annotations

from typing import Literal

DEVELOPMENT_SEEDS = range(0, 100)
"""Run seeds for development: every choice (presets, criteria, hyperparameter search) is made on
these, never on `TABLE_SEEDS`."""
TABLE_SEEDS = range(100, 105)
"""Run seeds reserved for the final tables (Table 1 v3 and later)."""

TRAIN_RESET_OFFSET = 1
"""Training episodes are started from `default_rng(seed + 1)` (the collector's generator)."""
VALIDATION_OFFSET = 7_919
"""Periodic evaluation during RL (learning curves, `keep_best` selection): start states seeded
`seed + 7_919`, on an env created with `seed + VALIDATION_ENV_OFFSET`."""
VALIDATION_ENV_OFFSET = 1_000_003
"""The periodic evaluation's env seed (its own simulator noise)."""
DEVELOPMENT_OFFSET = 10_000
"""The final table's start states in development (`evaluate.split = "development"`)."""
DISTILL_OFFSET = 20_000
"""Distillation roll-outs of the policy (and the CART baseline's imitation data)."""
DAGGER_OFFSET = 30_000
"""DAgger round r (1-based) rolls out at `seed + DAGGER_OFFSET + DAGGER_STRIDE * r`."""
DAGGER_STRIDE = 1_000
"""Spacing of DAgger rounds; with run seeds below it, rounds never meet."""
MAX_DAGGER_ROUNDS = 8
"""Rounds that fit between `DAGGER_OFFSET` and `EXPLAIN_EPISODE_OFFSET` (plus the scoring one)."""
EXPLAIN_MATRIX_OFFSET = 30_000
"""The skill x subtask matrix (task-free play env; explanation only)."""
EXPLAIN_EPISODE_OFFSET = 40_000
"""The recorded episode behind the skill timeline and decision paths (explanation only)."""
TEST_OFFSET = 500_000
"""The final table's reserved test start states (`evaluate.split = "test"`), used only with
`TABLE_SEEDS`."""

Split = Literal["development", "test"]


def evaluation_offset(split: Split) -> int:
    """The start-state offset of the final table for `split`."""
    return {"development": DEVELOPMENT_OFFSET, "test": TEST_OFFSET}[split]


def dagger_seed(seed: int, round_: int) -> int:
    """The roll-out seed of DAgger round `round_` (1-based; the last, scoring round included)."""
    return seed + DAGGER_OFFSET + DAGGER_STRIDE * round_


def role_seeds(seed: int, dagger_rounds: int = MAX_DAGGER_ROUNDS) -> dict[str, set[int]]:
    """Every generator seed a run with `seed` starts episodes from, by role."""
    return {
        "train": {seed + TRAIN_RESET_OFFSET},
        "validation": {seed + VALIDATION_OFFSET},
        "development": {seed + DEVELOPMENT_OFFSET},
        "distill": {seed + DISTILL_OFFSET},
        "dagger": {dagger_seed(seed, r) for r in range(1, dagger_rounds + 2)},
        "explain": {seed + EXPLAIN_MATRIX_OFFSET, seed + EXPLAIN_EPISODE_OFFSET},
        "test": {seed + TEST_OFFSET},
    }
