"""SPiRL (Pertsch et al. 2020): continuous skills, a Gaussian skill prior, SAC over z.

Reads in this order: `gaussian` (the pure Gaussian math), `model` (`SpirlSkillModel`: SkillTree's
encoder and decoder with a Gaussian posterior, and a Gaussian MLP prior), `skills` (the
skill-learning loop, `pretrain_spirl`), `sac` (`SquashedGaussianSAC`, SAC over a tanh-squashed
Gaussian regularised toward the prior) and `learner` (the glue that runs a continuous policy
through the collector, the replay and `skilltree.rl.loop.train_online`, plus the policy files).
"""

from skilltree.baselines.spirl.gaussian import (
    LOG_2PI,
    LOG_STD_BOUNDS,
    gaussian_kl,
    gaussian_log_prob,
    kl_to_standard_normal,
    log_abs_det_tanh_jacobian,
    squash_log_std,
    squashed_gaussian_log_prob,
)
from skilltree.baselines.spirl.learner import (
    ActionReplay,
    ContinuousLearner,
    ContinuousSelector,
    load_policy,
    save_policy,
)
from skilltree.baselines.spirl.model import (
    GaussianMLP,
    ObsNormalizer,
    SpirlModelConfig,
    SpirlSkillModel,
)
from skilltree.baselines.spirl.sac import SquashedGaussianSAC, gaussian_act, spirl_train_config
from skilltree.baselines.spirl.skills import pretrain_spirl

__all__ = [
    "LOG_2PI",
    "LOG_STD_BOUNDS",
    "ActionReplay",
    "ContinuousLearner",
    "ContinuousSelector",
    "GaussianMLP",
    "ObsNormalizer",
    "SpirlModelConfig",
    "SpirlSkillModel",
    "SquashedGaussianSAC",
    "gaussian_act",
    "gaussian_kl",
    "gaussian_log_prob",
    "kl_to_standard_normal",
    "load_policy",
    "log_abs_det_tanh_jacobian",
    "pretrain_spirl",
    "save_policy",
    "spirl_train_config",
    "squash_log_std",
    "squashed_gaussian_log_prob",
]
