"""The SAC hyperparameters every RL method has, each in its own config section.

SkillTree's are in `train` (`TrainConfig` extends `SACSettings`); a baseline's are in
`baselines.<name>.sac`, starting from its authors' values, so that tuning one method never
changes another's (nor its fingerprint). What a comparison must hold equal (the env-step budget,
the envs stepped together, the in-training evaluation, checkpoints and seeds) every method takes
from the run's `train` section (`skilltree.config.train.method_train_config`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from skilltree.fingerprint import OMIT_AT_DEFAULT


@dataclass
class SACSettings:
    """One method's SAC hyperparameters (defaults: the authors' values, common to SPiRL's and
    SkillTree's code)."""

    policy_lr: float = 3e-4
    """Adam learning rate of the high-level policy (of a tree: its leaves; see `router_lr`)."""
    critic_lr: float = 3e-4
    """Adam learning rate of the twin critics."""
    alpha_lr: float = 3e-4
    """Adam learning rate of log alpha."""
    alpha_init: float = 1.0
    """Initial weight alpha of the divergence (or entropy) term."""
    gamma: float = 0.99
    """Discount per transition (a skill's h env steps, or one env step for flat SAC)."""
    tau: float = 5e-3
    """Polyak rate of the target critics."""
    batch_size: int = 256
    """Transitions per gradient update."""
    warmup_transitions: int = 512
    """Transitions collected with the initial policy before the first update."""
    updates_per_step: float = 1.0
    """Gradient updates per transition collected (fractions accumulate)."""
    replay_capacity: int = 1_000_000
    """Replay buffer capacity in transitions."""
    critic_hidden: int = 256
    """Width of the critics' hidden layers (of SkillTree's factorised critic: its state trunk
    phi)."""
    critic_layers: int = 5
    """Hidden layers of each critic (of SkillTree's: of phi)."""
    critic_layer_norm: bool = True
    """Layer norm before every hidden ReLU of the critics (see `skilltree.rl.critic`): without
    it the critic of a long run can diverge and take the policy with it (docs/design.md,
    "Critic stability: clipped states and layer norm"). False is the authors' plain MLP."""
    prior_mix: float = field(default=0.0, metadata=OMIT_AT_DEFAULT)
    """Exploration while collecting training data: each decision's skill is drawn from
    (1 - prior_mix) * policy + prior_mix * prior instead of the policy alone (a Gaussian
    skill's from the prior with probability prior_mix), so that a sharpened policy still tries
    what the prior would; the losses and evaluations are unchanged. 0 (the paper's) is off;
    methods without a prior (BC+SAC) must keep 0."""
