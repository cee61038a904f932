"""SPiRL's skill-learning loop, on Stage 1's windows, split, optimiser and schedule."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from skilltree.baselines.spirl.gaussian import gaussian_kl, kl_to_standard_normal
from skilltree.baselines.spirl.model import SpirlModelConfig, SpirlSkillModel
from skilltree.config.baselines import SpirlConfig
from skilltree.config.pretrain import PretrainConfig
from skilltree.data.episode import Episode
from skilltree.data.windows import WindowSampler, split_by_trajectory
from skilltree.errors import DatasetError
from skilltree.pretrain import learning_rate
from skilltree.progress import progress_bar
from skilltree.runs import MetricsLogger, RunDir


def pretrain_spirl(pretrain: PretrainConfig, spirl: SpirlConfig, episodes: Sequence[Episode],
                   feature_names: Sequence[str] | None, run_dir: RunDir, progress: bool = True,
                   stage: str = "pretrain") -> tuple[SpirlSkillModel, dict[str, Any]]:
    """Learn the SPiRL skill model on Stage 1's windows, split, optimiser and schedule.

    Same trajectory split, `WindowSampler`, RAdam, learning-rate schedule, batch size and number
    of steps as `skilltree.pretrain.pretrain`, so the two skill models see the same data and
    compute. No mid-run checkpoint: an interrupted run restarts this stage.
    """
    if not episodes:
        raise DatasetError("pretrain_spirl: no episodes given")
    obs_dim, act_dim = int(episodes[0].observations.shape[1]), int(episodes[0].actions.shape[1])
    train_eps, val_eps = split_by_trajectory(episodes, pretrain.val_fraction, pretrain.seed)
    sampler = WindowSampler(train_eps, pretrain.horizon, seed=pretrain.seed)
    val_source = [ep for ep in val_eps if ep.length >= pretrain.horizon] or train_eps
    val_obs, val_act = WindowSampler(val_source, pretrain.horizon,
                                     seed=pretrain.seed + 1).sample(pretrain.val_windows)

    torch.manual_seed(pretrain.seed)
    model = SpirlSkillModel(SpirlModelConfig.from_configs(pretrain, spirl, obs_dim, act_dim,
                                                          feature_names))
    model.fit_normalization(np.concatenate([ep.observations for ep in train_eps]),
                            np.concatenate([ep.actions for ep in train_eps]))
    model.train()
    opt = torch.optim.RAdam(model.parameters(), lr=pretrain.lr)
    gen = torch.Generator().manual_seed(pretrain.seed + 2)
    val_gen_seed = pretrain.seed + 3

    @torch.no_grad()
    def validate() -> dict[str, float]:
        model.eval()
        out = model.compute_losses(val_obs, val_act, torch.Generator().manual_seed(val_gen_seed))
        model.train()
        return {k: float(v) for k, v in out.items()}

    sums: dict[str, float] = {}
    count, last_val = 0, {}
    start = time.perf_counter()
    with MetricsLogger(run_dir, stage) as logger, progress_bar("pretrain SPiRL", pretrain.steps,
                                                                progress) as bar:
        logger.truncate_after(-1)
        for step in range(pretrain.steps):
            obs, act = sampler.sample(pretrain.batch_size)
            out = model.compute_losses(torch.from_numpy(obs), torch.from_numpy(act), gen)
            for group in opt.param_groups:
                group["lr"] = learning_rate(pretrain, step)
            opt.zero_grad(set_to_none=True)
            out["total"].backward()
            opt.step()
            for key, value in out.items():
                sums[key] = sums.get(key, 0.0) + float(value.detach())
            count += 1
            done = step + 1
            if done % pretrain.log_every == 0 or done == pretrain.steps:
                logger.log(done, {k: v / count for k, v in sums.items()}, prefix="train/")
                sums, count = {}, 0
            if done % pretrain.eval_every == 0 or done == pretrain.steps:
                last_val = validate()
                logger.log(done, last_val, prefix="val/")
            bar.update(advance=1, info=f"recon {float(out['recon'].detach()):.4f}")
    model.eval()
    refit = refit_gaussian_prior(model, train_eps, val_source, pretrain, spirl)
    summary = {"steps": pretrain.steps, "wall_time_s": time.perf_counter() - start,
               "train_episodes": len(train_eps), "val_episodes": len(val_eps),
               **{f"val_{k}": v for k, v in last_val.items()}, "prior_refit": refit}
    return model, summary


@torch.no_grad()
def window_posteriors(model: SpirlSkillModel, episodes: Sequence[Episode], chunk: int = 4096
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Normalised first state, posterior mean and log-std of EVERY full window of `episodes`."""
    h = model.config.horizon
    sampler = WindowSampler([ep for ep in episodes if ep.length >= h], h)
    states, means, log_stds = [], [], []
    for lo in range(0, sampler.num_windows, chunk):
        obs, act = sampler.gather(np.arange(lo, min(lo + chunk, sampler.num_windows)))
        mean, log_std = model.encode(torch.from_numpy(obs), torch.from_numpy(act))
        states.append(model.normalize_obs(torch.from_numpy(obs[:, 0])))
        means.append(mean)
        log_stds.append(log_std)
    return torch.cat(states), torch.cat(means), torch.cat(log_stds)


def refit_gaussian_prior(model: SpirlSkillModel, train_eps: Sequence[Episode],
                         val_eps: Sequence[Episode], pretrain: PretrainConfig,
                         spirl: SpirlConfig) -> dict[str, float]:
    """Fit ``model.prior`` alone to the frozen encoder's posteriors (KL(q || p), the joint
    objective's prior term); return the mean KL on every train and validation window before
    and after, and the validation posteriors' KL to N(0, I).

    Deterministic given the model and the configs; only the prior's parameters change.
    """
    sets = {"train": window_posteriors(model, train_eps),
            "val": window_posteriors(model, val_eps)}

    @torch.no_grad()
    def prior_kl() -> dict[str, float]:
        return {name: float(gaussian_kl(m, ls, *model.prior(x)).mean())
                for name, (x, m, ls) in sets.items()}

    x_val, m_val, ls_val = sets["val"]
    report = {"val_kl_to_standard_normal": float(kl_to_standard_normal(m_val, ls_val).mean()),
              **{f"{name}_prior_kl_before": v for name, v in prior_kl().items()}}
    if spirl.prior_refit_steps <= 0:
        return report
    x, mean, log_std = sets["train"]
    prior = model.prior
    prior.train()
    opt = torch.optim.Adam(prior.parameters(), lr=spirl.prior_refit_lr)
    rng = np.random.default_rng(pretrain.seed + 5)
    with torch.enable_grad():
        for _ in range(spirl.prior_refit_steps):
            idx = torch.from_numpy(rng.integers(0, len(x), size=pretrain.batch_size))
            loss = gaussian_kl(mean[idx], log_std[idx], *prior(x[idx])).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    prior.zero_grad(set_to_none=True)
    prior.eval()
    return report | {f"{name}_prior_kl_after": v for name, v in prior_kl().items()}
