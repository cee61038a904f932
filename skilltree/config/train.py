"""Stage 2 settings: discrete SAC on the tree policy (shared by the RL baselines)."""

from __future__ import annotations

from dataclasses import dataclass, field

from skilltree.fingerprint import EXECUTION, RESUME_SAFE


@dataclass
class TrainConfig:
    """Stage 2 hyperparameters (defaults: the authors' Kitchen values unless noted)."""

    total_env_steps: int = field(default=400_000, metadata=RESUME_SAFE)
    """Env steps to train for, summed over envs (paper: 2M for Kitchen; MiniKitchen needs fewer)."""
    num_envs: int = 8
    """Envs stepped together by the batched collector."""
    skill_horizon: int = 10
    """h, env steps per skill; must match the skill model's horizon."""
    batch_size: int = 256
    """Transitions per gradient update."""
    policy_lr: float = 3e-4
    """Adam learning rate of the policy (for a tree: its leaf distributions)."""
    router_lr: float | None = None
    """Adam learning rate of a tree policy's inner nodes (routing); None = `policy_lr`. A slower
    router lets the leaves adapt quickly while the partition of the state space changes slowly
    (docs/design.md, "Tree learning rates and model selection")."""
    critic_lr: float = 3e-4
    """Adam learning rate of the twin critics."""
    alpha_lr: float = 3e-4
    """Adam learning rate of log alpha."""
    gamma: float = 0.99
    """Discount per high-level step (h env steps)."""
    tau: float = 5e-3
    """Polyak rate of the target critics."""
    delta: float = 1.5
    """Target divergence KL(pi || prior) that alpha is tuned toward (Kitchen 1.5)."""
    alpha_init: float = 1.0
    """Initial KL weight alpha."""
    warmup_transitions: int = 512
    """High-level transitions collected with the prior before the first update."""
    updates_per_step: float = 1.0
    """Gradient updates per high-level transition collected (fractions accumulate)."""
    replay_capacity: int = 1_000_000
    """Replay buffer capacity in high-level transitions."""
    critic_hidden: int = 256
    """Width of the critic's state trunk phi."""
    critic_layers: int = 5
    """Hidden layers of the critic's state trunk phi."""
    critic_embed_dim: int = 64
    """H, the dimension of the factorised critic's inner product (>= K keeps it expressive)."""
    critic_code_hidden: int = 64
    """Width of the critic's code network psi (one hidden layer)."""
    critic_layer_norm: bool = True
    """Layer norm before every hidden ReLU of phi and psi (see `skilltree.rl.critic`): without
    it the critic of a long run can diverge and take the policy with it (docs/design.md,
    "Critic stability: clipped states and layer norm")."""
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
    num_threads: int = field(default=2, metadata=EXECUTION)
    """torch intra-op threads during training (restored afterwards). 2 uses both cores of an
    idle 2-core machine; use 1 when another job shares the cores, where 2 threads thrash
    (docs/design.md, "Threads"). The sweep sets 1 per cell. Results do not depend on it (the
    SAC update is bitwise the same with 1 and 2 threads)."""
