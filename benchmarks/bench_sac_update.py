"""Cost of one discrete-SAC update (critics, policy + codebook, alpha, targets) by critic size.

    python benchmarks/bench_sac_update.py [--threads 1] [--batch 256]

Uses an untrained MiniKitchen-shaped skill model (D = 13, K = 16, Dz = 10, depth-6 tree);
prints one JSON line per critic shape with the median milliseconds per update.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from skilltree.models.skill_model import SkillModel, SkillModelConfig
from skilltree.rl.replay import ReplayBuffer
from skilltree.rl.sac import SkillSAC, TrainConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--updates", type=int, default=60)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = SkillModel(SkillModelConfig(obs_dim=13, act_dim=3)).eval()
    rng = np.random.default_rng(0)
    replay = ReplayBuffer(10_000, 13, seed=0)
    n = 4096
    replay.add(rng.normal(size=(n, 13)).astype(np.float32), rng.integers(0, 16, n),
               rng.random(n).astype(np.float32), rng.normal(size=(n, 13)).astype(np.float32),
               np.zeros(n, bool), np.zeros(n, bool), np.full(n, 10, np.int32))
    for hidden, layers in ((256, 5), (256, 3), (256, 2), (128, 3)):
        cfg = TrainConfig(critic_hidden=hidden, critic_layers=layers, batch_size=args.batch)
        agent = SkillSAC(model, cfg)
        times = []
        for i in range(args.updates):
            batch = replay.sample(args.batch)
            t0 = time.perf_counter()
            agent.update(batch)
            if i >= 10:
                times.append(time.perf_counter() - t0)
        print(json.dumps({"critic": f"{layers}x{hidden}", "batch": args.batch,
                          "threads": args.threads,
                          "ms_per_update": round(1000 * float(np.median(times)), 2)}))


if __name__ == "__main__":
    main()
