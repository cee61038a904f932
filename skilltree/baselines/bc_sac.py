"""BC+SAC: behaviour cloning of single steps, then flat SAC fine-tuning on the task (no skills).

1. `fit_bc`: a tanh-squashed Gaussian policy a = tanh(u), u ~ N(mu(s), sigma(s)), fitted by
   maximum likelihood to every (s_t, a_t) of the play data (trajectory split as Stage 1, held-out
   NLL and action MSE reported). Targets are the dataset actions clipped into the open interval
   (-1, 1) and mapped through atanh; the tanh Jacobian then does not depend on the parameters, so
   minimising the Gaussian NLL of u minimises the squashed NLL of a.
2. Fine-tuning: `SquashedGaussianSAC` (the SPiRL module's SAC) on raw actions with no prior, i.e.
   standard max-entropy SAC whose alpha is tuned toward a target entropy (default -act_dim), the
   policy initialised from the BC policy and the critics fresh. It acts every env step through
   the same collector as the skill methods (horizon 1, `identity_decode`), with gamma per env step.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from skilltree.baselines.spirl import (
    GaussianMLP,
    ObsNormalizer,
    gaussian_log_prob,
    squashed_gaussian_log_prob,
)
from skilltree.config.baselines import BCSACConfig
from skilltree.config.train import method_train_config
from skilltree.data.episode import Episode
from skilltree.data.windows import split_by_trajectory
from skilltree.errors import DatasetError
from skilltree.rl.sac import TrainConfig
from skilltree.runs import MetricsLogger, RunDir


def identity_decode(obs_raw: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """The 'decoder' of a flat policy run through the skill collector: the action itself."""
    return torch.as_tensor(action, dtype=torch.float32)


def _pairs(episodes: Sequence[Episode]) -> tuple[np.ndarray, np.ndarray]:
    obs = np.concatenate([ep.observations[:-1] for ep in episodes]).astype(np.float32)
    act = np.concatenate([ep.actions for ep in episodes]).astype(np.float32)
    return obs, act


def fit_bc(episodes: Sequence[Episode], config: BCSACConfig, val_fraction: float, seed: int,
           run_dir: RunDir, log_every: int = 100, stage: str = "bc"
           ) -> tuple[GaussianMLP, ObsNormalizer, dict[str, Any]]:
    """Fit the BC policy; return it, its observation normaliser and a report."""
    train_eps, val_eps = split_by_trajectory(episodes, val_fraction, seed)
    train_eps = [ep for ep in train_eps if ep.length > 0]
    if not train_eps:
        raise DatasetError("fit_bc: no training episode with at least one action")
    obs, act = _pairs(train_eps)
    normalizer = ObsNormalizer(obs.shape[1]).fit(obs)
    x = normalizer(obs)
    u = torch.atanh(torch.from_numpy(np.clip(act, -config.action_clip, config.action_clip)))

    torch.manual_seed(seed)
    policy = GaussianMLP(obs.shape[1], act.shape[1], config.hidden, config.layers)
    opt = torch.optim.Adam(policy.parameters(), lr=config.lr)
    rng = np.random.default_rng(seed)
    with MetricsLogger(run_dir, stage) as logger:
        logger.truncate_after(-1)
        total, n = 0.0, 0
        for step in range(config.steps):
            idx = torch.from_numpy(rng.integers(0, len(u), size=config.batch_size))
            mean, log_std = policy(x[idx])
            loss = -gaussian_log_prob(u[idx], mean, log_std).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total, n = total + float(loss.detach()), n + 1
            if (step + 1) % log_every == 0 or step + 1 == config.steps:
                logger.log(step + 1, {"nll_u": total / n}, prefix="train/")
                total, n = 0.0, 0
        report: dict[str, Any] = {"train_pairs": int(len(u)), "steps": config.steps}
        splits = [("train", train_eps)] + ([("val", val_eps)] if val_eps else [])
        with torch.no_grad():
            for name, eps in splits:
                o, a = _pairs(eps)
                a_clipped = torch.from_numpy(np.clip(a, -config.action_clip, config.action_clip))
                mean, log_std = policy(normalizer(o))
                nll = -squashed_gaussian_log_prob(torch.atanh(a_clipped), mean, log_std, 1.0)
                report[f"{name}_nll"] = float(nll.mean())
                report[f"{name}_action_mse"] = float(
                    (torch.tanh(mean) - torch.from_numpy(a).clamp(-1, 1)).pow(2).mean())
        logger.log(config.steps, {k: v for k, v in report.items() if k.endswith(("nll", "mse"))},
                   prefix="final/")
    return policy.eval(), normalizer, report


def bc_sac_train_config(train: TrainConfig, config: BCSACConfig, act_dim: int,
                        seed: int) -> TrainConfig:
    """The flat SAC's settings: BC+SAC's own `sac` section on the run's shared budget, one env
    step per transition, and `delta` = -target_entropy (the regulariser is log pi, so
    E[log pi] -> delta)."""
    target_entropy = -float(act_dim) if config.target_entropy is None else config.target_entropy
    return method_train_config(train, config.sac, skill_horizon=1, delta=-target_entropy,
                               seed=seed)
