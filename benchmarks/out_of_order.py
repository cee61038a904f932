"""Re-evaluate finished runs and report which task subtasks each policy completes out of order.

    python benchmarks/out_of_order.py runs/table1/minikitchen-mlsh/seed{0,1,2,3,4} \
        runs/table1/minikitchen-mlsh/seed{0,1,2,3,4}-vq-spirl

A subtask completed before its turn is never rewarded and caps the episode's ACS below it, so a
policy that stalls at k subtasks has either not learned subtask k+1 or already spent it (in
MiniKitchen, opening the hinge door also blocks the slide cabinet behind it). Runs written
before `PolicyResult.out_of_order` existed lack the rates; this recomputes them on the run's own
evaluation start states, writing nothing into the run. SkillTree run directories go through
`pipeline.evaluate_run` (every row of the run's table); VQ-SPiRL ones re-run its two policy
rows. The recomputed ACS is printed beside the stored one: on the same machine they are equal.
Prints Markdown.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from skilltree.config import config_from_dict
from skilltree.evaluate import PolicyResult, evaluate_policy, format_out_of_order
from skilltree.io import load_tensors, read_json
from skilltree.runs import RunDir


def _vq_spirl_rows(run: RunDir, cfg) -> list[PolicyResult]:
    from skilltree.baselines.vq_spirl import MLPSkillPrior
    from skilltree.models.skill_model import SkillModel
    from skilltree.pipeline import make_env
    from skilltree.pretrain import FINAL_MODEL_NAME
    from skilltree.rl.rollout import tree_selector

    source = RunDir(read_json(run.file("prior.json"))["skills_from"])
    model = SkillModel.load(source.checkpoints / FINAL_MODEL_NAME).eval()
    policy = MLPSkillPrior.load(run.checkpoints / "vq_spirl_policy")
    codebook = load_tensors(run.checkpoints / "vq_spirl_codebook.safetensors")["codebook"]
    seed = cfg.seed + cfg.evaluate.seed_offset
    env = make_env(cfg, cfg.evaluate.num_envs, seed)
    return [evaluate_policy(name, tree_selector(policy, model.normalize_obs, routing,
                                                np.random.default_rng(seed)),
                            env, model.decode, codebook, cfg.preset.tasks, cfg.evaluate.episodes,
                            seed, model.config.horizon)
            for name, routing in (("VQ-SPiRL", "sample"), ("VQ-SPiRL (greedy)", "argmax"))]


def run_rows(path: Path) -> list[PolicyResult]:
    run = RunDir(path)
    cfg = config_from_dict(read_json(run.file("config.json")))
    if run.file("prior.json").exists() and (run.checkpoints / "vq_spirl_policy.json").exists():
        return _vq_spirl_rows(run, cfg)
    from skilltree.pipeline import evaluate_run

    return evaluate_run(cfg, run)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="finished run directories")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print("| Run | Policy | ACS (stored) | ACS (now) | Completed out of order (episode fraction) |")
    print("|---|---|---|---|---|")
    for path in args.runs:
        stored = {r["name"]: r["acs_mean"]
                  for r in read_json(RunDir(path).file("results.json"))["rows"]}
        for row in run_rows(path):
            was = stored.get(row.name)
            print(f"| {path} | {row.name} | {'-' if was is None else f'{was:.2f}'} | "
                  f"{row.acs_mean:.2f} | {format_out_of_order(row.out_of_order)} |", flush=True)


if __name__ == "__main__":
    main()
