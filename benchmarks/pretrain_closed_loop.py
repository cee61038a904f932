"""Stage 1 on MiniKitchen play data, then the closed-loop check on fresh demonstrations.

    python benchmarks/pretrain_closed_loop.py RUN_DIR [--episodes N] [--steps N] [--resume]

The measurement behind the preset's pretraining budget and the reproduction rates in
docs/design.md; the user-facing entry point is `skilltree pretrain`. Writes
RUN_DIR/closed_loop.json (config, pretrain summary, closed-loop report) and prints both.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from skilltree.config import build_config
from skilltree.config.pretrain import PretrainConfig
from skilltree.envs.minikitchen import FEATURE_NAMES, SUBTASKS, generate_play_episodes
from skilltree.io import write_json
from skilltree.models.skill_model import SkillModel
from skilltree.pretrain import FINAL_MODEL_NAME, closed_loop_check, pretrain
from skilltree.runs import RunDir


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python benchmarks/pretrain_closed_loop.py")
    parser.add_argument("run_dir", type=Path)
    parser.add_argument(
        "--episodes",
        type=int,
        default=build_config(env="minikitchen").collect.episodes,
        help="play trajectories to learn from (default: the preset's)",
    )
    parser.add_argument("--data-seed", type=int, default=0)
    parser.add_argument(
        "--check-episodes",
        type=int,
        default=200,
        help="fresh demonstrations (seed data-seed + 1) for the closed-loop check",
    )
    parser.add_argument("--steps", type=int, default=PretrainConfig.steps)
    parser.add_argument("--encoder", choices=["lstm", "mlp"], default=PretrainConfig.encoder)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=PretrainConfig.num_threads)
    parser.add_argument("--resume", action="store_true")
    args = parser.parse_args(argv)

    config = PretrainConfig(
        steps=args.steps, encoder=args.encoder, seed=args.seed, num_threads=args.threads
    )
    run_dir = RunDir(args.run_dir)
    train = generate_play_episodes(args.episodes, seed=args.data_seed)
    summary = pretrain(config, train, FEATURE_NAMES, run_dir, resume=args.resume)
    model = SkillModel.load(run_dir.checkpoints / FINAL_MODEL_NAME)
    demos = generate_play_episodes(args.check_episodes, seed=args.data_seed + 1)
    check = closed_loop_check(model, demos, subtask_names=SUBTASKS)
    result = {"config": asdict(config), "pretrain": summary, "closed_loop": check}
    write_json(run_dir.file("closed_loop.json"), result)
    keys = ("wall_time_s", "steps", "val_recon", "val_codes_used", "val_perplexity",
            "val_prior_acc")
    print(json.dumps({k: summary[k] for k in keys}, indent=1))
    print(json.dumps(check, indent=1))
    return result


if __name__ == "__main__":
    main()
