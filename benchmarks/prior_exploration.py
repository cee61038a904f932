"""What the skill prior alone completes from reset: the exploration sparse-reward RL starts from.

    python benchmarks/prior_exploration.py RUN [RUN ...] [--episodes 50] [--json OUT.json]

Each RUN is a run directory with a finished Stage 1 (`skilltree pretrain`). Its tree prior
p(k | s) is rolled out on the run's task env (`cfg.preset`) from development start states
(`evaluate.split=development`, whatever the run's own split), a skill sampled every h steps as
the `Prior (reference)` row of a run's table samples it. Printed per run: ACS, and for each
subtask of the task the fraction of episodes that complete it in order (the first one is what
the RL's first reward waits on). Writes nothing into the runs.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from skilltree.config import config_from_dict  # noqa: E402
from skilltree.envs.factory import make_env  # noqa: E402
from skilltree.evaluate import evaluate_policy  # noqa: E402
from skilltree.io import read_json, write_json  # noqa: E402
from skilltree.pipeline.artifacts import skill_model  # noqa: E402
from skilltree.rl.rollout import tree_selector  # noqa: E402
from skilltree.runs import RunDir  # noqa: E402
from skilltree.threads import torch_threads  # noqa: E402


def prior_rollouts(run: Path, episodes: int, num_envs: int) -> dict[str, Any]:
    """The prior's evaluation row on development start states, with its wall time."""
    cfg = config_from_dict(read_json(run / "config.json"))
    ecfg = replace(cfg.evaluate, split="development", seed_offset=None)
    model = skill_model(RunDir(run))
    seed = ecfg.start_seed(cfg.seed)
    env = make_env(cfg.preset, num_envs, seed)
    select = tree_selector(model.prior, model.normalize_obs, "sample", np.random.default_rng(seed))
    start = time.perf_counter()
    with torch_threads(1):
        row = evaluate_policy("Prior (reference)", select, env, model.decode,
                              model.codebook.detach(), cfg.preset.tasks, episodes, seed,
                              model.config.horizon, model.prior.num_leaves)
    getattr(env, "close", lambda: None)()  # worker-backed envs own processes
    return {"run": str(run), "env_id": cfg.preset.env_id, "tasks": list(cfg.preset.tasks),
            "action_norm": model.config.action_norm, "start_seed": seed, **row.to_dict(),
            "wall_time_s": time.perf_counter() - start}


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    parser = argparse.ArgumentParser(prog="python benchmarks/prior_exploration.py")
    parser.add_argument("runs", nargs="+", type=Path, help="run directories with a Stage 1")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--num-envs", type=int, default=10)
    parser.add_argument("--json", type=Path, default=None, help="write the rows here")
    args = parser.parse_args(argv)
    rows = [prior_rollouts(r, args.episodes, args.num_envs) for r in args.runs]
    for r in rows:
        firsts = ", ".join(f"{t} {r['success'][t]:.0%}" for t in r["tasks"])
        print(f"{r['run']} ({r['env_id']}, action_norm {r['action_norm']}): ACS "
              f"{r['acs_mean']:.2f} over {r['episodes']} episodes; in order: {firsts} "
              f"({r['wall_time_s']:.0f} s)", flush=True)
    if args.json is not None:
        write_json(args.json, {"episodes": args.episodes, "rows": rows})
    else:
        print(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    main()
