"""Refit the distilled CARTs of finished runs with each split criterion; report fit and time.

    python benchmarks/distill_criteria.py runs/table1-v2/minikitchen-mlsh/seed{0,1,2,3,4}

Reads each run's saved distillation roll-outs (`checkpoints/distill_rollouts.safetensors`, the
states, policy probabilities and completion counts the distill stage recorded) and fits the D
and our DC+D (threshold fallback) trees as `fit_distilled_tree` does, once per criterion
(gini, entropy, and `best`, the default, which keeps the better fitting of the two). Per
tree: training agreement, held-out fidelity, leaves and the fit's wall time (best of 3). No
roll-outs, nothing written: this is the measurement behind `DistillConfig.criterion`'s default.
Prints Markdown.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

from skilltree.config import config_from_dict
from skilltree.distill import HighLevelDataset, effective_dc_threshold, fit_distilled_tree
from skilltree.io import read_json
from skilltree.runs import RunDir

CRITERIA = ("gini", "entropy", "best")


def rollouts(run: RunDir) -> HighLevelDataset:
    return HighLevelDataset.load(run.checkpoints / "distill_rollouts.safetensors")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="finished SkillTree run directories")
    args = parser.parse_args()
    print("| Run | Tree | Criterion | Train agreement | Held-out fidelity | Leaves | Fit (s) |")
    print("|---|---|---|---|---|---|---|")
    for path in args.runs:
        run = RunDir(path)
        cfg = config_from_dict(read_json(run.file("config.json")))
        data = rollouts(run)
        names = [f"x{i}" for i in range(data.states.shape[1])]
        skills = [f"skill {k}" for k in range(data.policy_probs.shape[1])]
        dc = cfg.distill.dc_threshold
        if dc is not None:  # our DC+D's threshold (lowered if too few pass; the paper's never is)
            dc = effective_dc_threshold(data.completed, dc, cfg.distill.dc_min_fraction)
        for tree, threshold in (("D", None), ("DC+D (ours: threshold fallback)", dc)):
            for criterion in CRITERIA:
                dcfg = replace(cfg.distill, seed=cfg.seed, dc_threshold=threshold,
                               criterion=criterion)
                seconds = []
                for _ in range(3):
                    start = time.perf_counter()
                    _, report = fit_distilled_tree(data, names, skills, dcfg)
                    seconds.append(time.perf_counter() - start)
                shown = (f"best ({report['criterion']})" if criterion == "best" else criterion)
                print(f"| {path} | {tree} | {shown} | {report['train_agreement']:.3f} | "
                      f"{report['fidelity']:.3f} | {report['n_leaves']} | {min(seconds):.2f} |",
                      flush=True)


if __name__ == "__main__":
    main()
