"""Roll-outs of a trained tree policy that record every high-level decision (distillation's
data, and DAgger's, where another actor acts and the policy only labels)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from skilltree.config import Config
from skilltree.distill import HighLevelDataset
from skilltree.envs.factory import make_env
from skilltree.rl.rollout import HierarchicalCollector, sample_categorical


@torch.no_grad()
def rollout_high_level(cfg: Config, model: Any, tree: Any, codebook: torch.Tensor,
                       episodes: int, seed: int, actor: Callable[[np.ndarray], np.ndarray] | None
                       = None):
    """Roll out the tree policy (skills sampled, as in training); record every decision.

    Returns a `HighLevelDataset`: state, a skill sampled from the policy and pi_h(.|s) at each
    high-level step, and the subtasks each trajectory completed (in order). The policy's sample
    is what runs, unless `actor` (raw states -> skills, e.g. a distilled CART's `predict`) is
    given: then `actor` acts and the policy only labels the states it visits (DAgger).
    """
    env = make_env(cfg.preset, cfg.evaluate.num_envs, seed, workers=cfg.evaluate.env_workers)
    rng = np.random.default_rng(seed + 1)
    last: dict[str, np.ndarray] = {}

    def select(obs: np.ndarray) -> np.ndarray:
        probs = tree.probs(model.normalize_obs(torch.as_tensor(obs, dtype=torch.float32)))
        probs = probs.numpy().astype(np.float64)
        last["probs"], last["skill"] = probs, sample_categorical(probs, rng)
        return last["skill"] if actor is None else actor(obs)

    collector = HierarchicalCollector(env, model.decode, model.config.horizon, seed=seed,
                                      auto_reset=False)
    states, labels, probs, completed = [], [], [], []
    while len(completed) < episodes:
        collector.reset()
        cur = [([], [], []) for _ in range(env.num_envs)]
        while collector.alive.any():
            live = np.flatnonzero(collector.alive)
            obs0 = collector.obs.copy()
            _, ended = collector.step(select, codebook)
            for i in live:
                cur[i][0].append(obs0[i])
                cur[i][1].append(last["skill"][i])
                cur[i][2].append(last["probs"][i])
            ended_idx = [i for i in live if not collector.alive[i]]
            for i, ep in zip(ended_idx, ended, strict=True):
                if len(completed) < episodes:
                    states.append(np.stack(cur[i][0]))
                    labels.append(np.array(cur[i][1], dtype=np.int64))
                    probs.append(np.stack(cur[i][2]))
                    completed.append(ep.num_completed)
    return HighLevelDataset.from_trajectories(states, labels, completed, probs)
