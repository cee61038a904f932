"""Franka Kitchen: Stage-2 training throughput against raw simulation of the same env steps.

    python benchmarks/bench_kitchen_rl.py [--env-steps 4000] [--num-envs 8] [--threads 1]

1. Raw: `BatchedKitchenEnv` (Kitchen-MKBL, 400-step horizon) stepped with random actions.
2. RL: `skilltree.rl.sac.train` with the Kitchen preset's train settings on the same env for the
   same number of env steps (its final evaluation excluded): the hierarchical collector runs the
   (untrained, same-size) skill decoder at every step and one discrete-SAC update runs per
   high-level transition.
   An untrained skill model costs exactly what a trained one does; only speed is measured here.

Prints one JSON line: env steps per second of both, the ratio (target <= 1.5), and the
extrapolated wall time per million env steps.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace

import numpy as np
import torch

from skilltree.config import build_config
from skilltree.envs.kitchen import BatchedKitchenEnv
from skilltree.models.skill_model import SkillModel, SkillModelConfig
from skilltree.rl.sac import train
from skilltree.runs import RunDir, read_metrics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--env-steps", type=int, default=4000)
    parser.add_argument("--num-envs", type=int, default=8)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg = build_config("kitchen-mkbl", "default")
    horizon = cfg.preset.max_episode_steps

    env = BatchedKitchenEnv(args.num_envs, tasks=cfg.preset.tasks, max_episode_steps=horizon,
                            seed=0)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    t0 = time.perf_counter()
    steps = 0
    while steps < args.env_steps:
        _, _, te, tr, _ = env.step(rng.uniform(-1, 1, (args.num_envs, env.act_dim)))
        steps += args.num_envs
        if (te | tr).any():
            env.reset(mask=te | tr)
    raw_sps = steps / (time.perf_counter() - t0)

    torch.manual_seed(0)
    model_cfg = SkillModelConfig.from_pretrain(cfg.pretrain, env.obs_dim, env.act_dim,
                                             env.feature_names)
    model = SkillModel(model_cfg).eval()
    model.set_normalization(np.zeros((2, env.obs_dim), np.float32) + np.array([[0.0], [1.0]]))
    tcfg = replace(cfg.train, total_env_steps=args.env_steps, num_envs=args.num_envs,
                   warmup_transitions=64, eval_every=10**12, checkpoint_every=10**12,
                   eval_episodes=args.num_envs,
                   num_threads=args.threads)

    def factory(n: int, seed: int) -> BatchedKitchenEnv:
        return BatchedKitchenEnv(n, tasks=cfg.preset.tasks, max_episode_steps=horizon, seed=seed)

    with tempfile.TemporaryDirectory() as tmp:
        out = train(tcfg, model, factory, tmp, progress=False)
        # `train` evaluates at step 0 and at the end; its `charts/env_steps_per_s`, timed from
        # after the first and logged at the last step before the second, is the training rate
        # (collection + updates) alone.
        rows = [r for r in read_metrics(RunDir(tmp).file("metrics.csv"))
                if r["name"] == "charts/env_steps_per_s"]
    rl_sps = float(rows[-1]["value"])
    print(json.dumps({
        "env_steps": out["env_steps"], "updates": out["updates"], "num_envs": args.num_envs,
        "threads": args.threads, "critic": f"{tcfg.critic_layers}x{tcfg.critic_hidden}",
        "raw_env_steps_per_s": round(raw_sps, 1),
        "rl_env_steps_per_s": round(rl_sps, 1),
        "ratio_rl_to_raw_time": round(raw_sps / rl_sps, 2),
        "hours_per_million_env_steps_rl": round(1e6 / rl_sps / 3600, 2),
    }))


if __name__ == "__main__":
    main()
