"""Stage 2 settings: discrete SAC on the tree policy (shared by the RL baselines)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

from skilltree.config.sac import SACSettings
from skilltree.fingerprint import EXECUTION, RESUME_SAFE, fingerprint_fields


@dataclass
class TrainConfig(SACSettings):
    """Stage 2 hyperparameters: SkillTree's SAC settings (`SACSettings`), the tree's own, and
    the budget and protocol every RL method shares (defaults: the authors' Kitchen values
    unless noted)."""

    total_env_steps: int = field(default=400_000, metadata=RESUME_SAFE)
    """Env steps to train for, summed over envs (paper: 2M for Kitchen; MiniKitchen needs fewer)."""
    num_envs: int = 8
    """Envs stepped together by the batched collector."""
    skill_horizon: int = 10
    """h, env steps per skill; must match the skill model's horizon."""
    router_lr: float | None = None
    """Adam learning rate of a tree policy's inner nodes (routing); None = `policy_lr`. A slower
    router lets the leaves adapt quickly while the partition of the state space changes slowly
    (docs/design.md, "Tree learning rates and model selection")."""
    delta: float = 1.5
    """Target divergence KL(pi || prior) that alpha is tuned toward (Kitchen 1.5)."""
    critic_embed_dim: int = 64
    """H, the dimension of the factorised critic's inner product (>= K keeps it expressive)."""
    critic_code_hidden: int = 64
    """Width of the critic's code network psi (one hidden layer)."""
    finetune_codebook: bool = True
    """Fine-tune the codebook through the policy loss (the decoder stays frozen)."""
    codebook_lr: float = 1e-4
    """Adam learning rate of the codebook when fine-tuned."""
    codebook_radius: float = 0.25
    """Trust region of fine-tuning: after every step each code is projected back into a ball
    around its pretrained value whose radius is this fraction of the distance to its nearest
    other pretrained code. Unconstrained, the policy loss drags codes toward wherever the
    critic's code network extrapolates highest, far from anything the frozen decoder was
    trained on, and the critic diverges (docs/design.md, "Codebook fine-tuning in a trust
    region"). Below 0.5 no code can cross into another code's cell, so skill k keeps meaning
    skill k. 0 freezes the codebook; inf removes the constraint."""
    eval_every: int = 50_000
    """Evaluate every this many env steps (and at the end)."""
    eval_episodes: int = 16
    """Episodes per evaluation, for each of soft (sampled) and hard (most-probable-leaf) routing."""
    keep_best: bool = True
    """Write as THE trained policy the one with the best mean of soft and hard ACS at the
    periodic evaluations (ties: the later), and the final one as `policy_tree_last.json`.
    Validation-based model selection, as SB3's EvalCallback: those evaluations use their own
    start states (seed + 7919 on a separately seeded env), never the final Table-1 ones. A
    policy can still fall late in a run, and selection keeps the best one seen (docs/design.md,
    "Critic stability: clipped states and layer norm")."""
    checkpoint_every: int = 50_000
    """Write the resumable checkpoint every this many env steps (and at the end)."""
    log_every: int = 2_000
    """Log averaged update scalars every this many env steps."""
    seed: int = 0
    """Seed of network initialisation, rollouts, replay sampling and evaluation."""
    env_workers: int = field(default=1, metadata=EXECUTION)
    """Worker processes that step the training and validation envs, each owning its share of
    the `num_envs` simulations (`skilltree.envs.parallel`); 1 steps them in this process.
    Results do not depend on it: envs are seeded by index, so the transitions are the same."""
    num_threads: int = field(default=2, metadata=EXECUTION)
    """torch intra-op threads during training (restored afterwards). 2 uses both cores of an
    idle 2-core machine; use 1 when another job shares the cores, where 2 threads thrash
    (docs/design.md, "Threads"). The sweep sets 1 per cell. Results do not depend on it (the
    SAC update is bitwise the same with 1 and 2 threads)."""


SHARED_TRAIN_FIELDS: tuple[str, ...] = (
    "total_env_steps", "num_envs", "skill_horizon", "eval_every", "eval_episodes", "keep_best",
    "checkpoint_every", "log_every", "seed", "num_threads", "env_workers",
)
"""`TrainConfig` fields every RL method takes from the run: budget, protocol and bookkeeping."""


def method_train_config(train: TrainConfig, sac: SACSettings, **extra: Any) -> TrainConfig:
    """The `TrainConfig` a baseline trains with: the run's shared fields, the method's own
    `sac` settings, `extra` (e.g. its `delta`), and `TrainConfig` defaults for the rest, never
    SkillTree's tuned values."""
    shared = {name: getattr(train, name) for name in SHARED_TRAIN_FIELDS}
    return replace(TrainConfig(), **{**shared, **asdict(sac), **extra})


def shared_train_fingerprint(train: TrainConfig) -> dict[str, Any]:
    """The fingerprinted part of `train` that every baseline depends on."""
    return {k: v for k, v in fingerprint_fields(train).items() if k in SHARED_TRAIN_FIELDS}
