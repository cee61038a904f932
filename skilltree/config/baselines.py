"""The baselines' own settings (SPiRL, VQ-SPiRL, BC+SAC, CART); everything shared is SkillTree's."""

from __future__ import annotations

from dataclasses import dataclass, field

from skilltree.config.sac import SACSettings
from skilltree.fingerprint import EXECUTION

BASELINES: tuple[str, ...] = ("spirl", "vq-spirl", "bc-sac", "cart")


TITLES = {"spirl": "SPiRL", "vq-spirl": "VQ-SPiRL", "bc-sac": "BC+SAC", "cart": "CART"}


@dataclass
class SpirlConfig:
    """SPiRL hyperparameters (the skill model's shared parts come from `PretrainConfig`)."""

    kl_weight: float = 5e-4
    """Weight of KL(q(z|window) || N(0, I)) in the skill loss (SPiRL's Kitchen value 5e-4)."""
    prior_hidden: int = 128
    """Width of the Gaussian prior MLP p(z|s); the SAC policy copies this architecture."""
    prior_layers: int = 5
    """Hidden layers of the prior MLP (and of the prior-initialised policy)."""
    prior_refit_steps: int = 3000
    """Extra steps, after the joint training, that fit the prior alone to the FINAL encoder's
    posteriors of every training window (0 = off, the authors' recipe): the same refit
    SkillTree's prior gets, because during joint training the prior chases moving posteriors."""
    prior_refit_lr: float = 1e-3
    """Adam learning rate of the prior refit."""
    delta: float = 5.0
    """Target divergence KL(pi || prior) that alpha is tuned toward (authors' value 5)."""
    action_range: float = 2.0
    """The policy's z = action_range * tanh(u) (authors' value 2)."""
    sac: SACSettings = field(default_factory=SACSettings)
    """SPiRL's SAC settings (authors' values: Adam 3e-4, alpha_0 1, 5 x 256 critics)."""


@dataclass
class VQSpirlConfig:
    """VQ-SPiRL hyperparameters (skills and SAC settings are SkillTree's)."""

    delta: float = 1.5
    """Target divergence KL(pi || prior) of the discrete SAC (paper: 1.5)."""
    prior_hidden: int = 256
    """Width of the MLP prior p(k|s) (the policy copies it)."""
    prior_layers: int = 3
    """Hidden layers of the MLP prior (and policy)."""
    prior_steps: int = 3000
    """Gradient steps fitting the MLP prior."""
    prior_batch_size: int = 256
    """Windows per prior gradient step."""
    prior_lr: float = 1e-3
    """Adam learning rate of the prior fit."""
    sac: SACSettings = field(default_factory=SACSettings)
    """VQ-SPiRL's SAC settings (the SkillTree authors' values: Adam 3e-4, alpha_0 1)."""
    distill: bool = True
    """Also distil the trained policy with SkillTree's Stage 3 into the paper's D and DC+D
    CARTs (the `distill` section's roll-outs, depth and threshold): the rows "VQ-SPiRL D /
    DC+D (ours: distilled)", an explainable tree of the MLP policy."""


@dataclass
class BCSACConfig:
    """Behaviour cloning and flat-SAC settings (other SAC settings are Stage 2's)."""

    hidden: int = 256
    """Width of the BC / SAC policy MLP."""
    layers: int = 3
    """Hidden layers of the BC / SAC policy MLP."""
    steps: int = 5000
    """Behaviour-cloning gradient steps."""
    batch_size: int = 256
    """(s, a) pairs per BC gradient step."""
    lr: float = 1e-3
    """Adam learning rate of behaviour cloning."""
    action_clip: float = 0.999
    """Dataset actions are clipped to +-this before atanh (a saturated +-1 has no finite u)."""
    target_entropy: float | None = None
    """Entropy target of the flat SAC's alpha; None = -act_dim (the usual SAC choice)."""
    sac: SACSettings = field(default_factory=SACSettings)
    """The flat SAC's settings, per ENV step (gamma 0.99 and one update per env step, as
    standard SAC)."""


@dataclass
class CartConfig:
    """CART-baseline settings."""

    episodes: int = 1000
    """Teacher (SPiRL) roll-outs to imitate (paper: 1000 trajectories)."""
    max_depth: int = 10
    """Depth of the regression tree (paper: 10, ~1000 leaves)."""
    min_samples_leaf: int = 1
    """Smallest number of training states in a leaf (sklearn's `min_samples_leaf`)."""
    heldout_fraction: float = 0.2
    """Fraction of teacher TRAJECTORIES held out to measure the tree's action error."""


@dataclass
class BaselineConfig:
    """The baselines' own settings; everything shared with SkillTree comes from `Config`."""

    spirl: SpirlConfig = field(default_factory=SpirlConfig)
    """SPiRL: continuous skills, Gaussian prior, SAC over z."""
    vq_spirl: VQSpirlConfig = field(default_factory=VQSpirlConfig)
    """VQ-SPiRL: SkillTree's VQ skills with an MLP prior and MLP policy."""
    bc_sac: BCSACConfig = field(default_factory=BCSACConfig)
    """BC+SAC: behaviour cloning, then flat SAC."""
    cart: CartConfig = field(default_factory=CartConfig)
    """CART: a depth-10 regression tree imitating the SPiRL agent on raw actions."""
    num_threads: int = field(default=1, metadata=EXECUTION)
    """torch intra-op threads while a baseline runs (restored afterwards); these networks are
    small, and on a shared machine extra threads mostly add contention."""


