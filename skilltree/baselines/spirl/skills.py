"""SPiRL's skill-learning loop, on Stage 1's windows, split, optimiser and schedule."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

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
    model.normalizer.fit(np.concatenate([ep.observations for ep in train_eps]))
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
    summary = {"steps": pretrain.steps, "wall_time_s": time.perf_counter() - start,
               "train_episodes": len(train_eps), "val_episodes": len(val_eps),
               **{f"val_{k}": v for k, v in last_val.items()}}
    return model, summary
