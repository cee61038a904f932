"""Held-out fidelity of a run's distilled trees by decision: the 1st, 2nd, ... high-level step.

    python benchmarks/fidelity_by_decision.py runs/table1-v3/minikitchen-mkbl/seed10{0,1,2,3,4}

A distilled tree's held-out fidelity (distill.json) averages over every decision of the held-out
roll-outs, most of them late in an episode; a task's first decisions are few but each one gates
every later subtask. This reads a finished run's distillation roll-outs
(`checkpoints/distill_rollouts.safetensors`) and trees, rebuilds each tree's held-out
trajectories exactly as `fit_distilled_tree` split them (its cleaning threshold, the run's seed
and `distill.heldout_fraction`), and reports the tree's agreement with the policy's most likely
skill at each decision index. No roll-outs, nothing written; prints Markdown.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from skilltree.distill import DistilledTree, HighLevelDataset, dc_filter
from skilltree.io import read_json
from skilltree.runs import RunDir

TREES = ("DC+D", "DC+D (ours: best criterion, threshold fallback)")
"""Default trees: the paper's DC+D and ours (names as in distill.json)."""


def by_decision(run: RunDir, tree_names: Sequence[str], decisions: int) -> dict[str, Any]:
    """{tree name: {"by_decision": [agreement at index 0..decisions-1 or None], "heldout":
    overall held-out agreement, "criterion", "n_heldout_trajectories"}} for one run."""
    data = HighLevelDataset.load(run.checkpoints / "distill_rollouts.safetensors")
    variants = read_json(run.file("distill.json"))["variants"]
    config = read_json(run.file("config.json"))
    seed, fraction = int(config["seed"]), float(config["distill"]["heldout_fraction"])
    out: dict[str, Any] = {}
    for name in tree_names:
        if name not in variants:
            raise SystemExit(f"{run.path}: distill.json has no tree {name!r}; it has "
                             f"{', '.join(variants)}")
        report = variants[name]
        cleaned = dc_filter(data, report["dc_threshold_used"])
        _, heldout = cleaned.split_by_trajectory(fraction, np.random.default_rng(seed))
        tree = DistilledTree.load(run.path / report["checkpoint"])
        agree = tree.predict(heldout.states) == heldout.most_likely()
        index = heldout.decision_index()
        out[name] = {
            "criterion": report["criterion"],
            "n_heldout_trajectories": heldout.n_trajectories,
            "heldout": float(agree.mean()),
            "by_decision": [float(agree[index == k].mean()) if np.any(index == k) else None
                            for k in range(decisions)],
        }
    return out


def markdown(results: dict[str, dict[str, Any]], decisions: int) -> str:
    head = " | ".join(f"{k + 1}" for k in range(decisions))
    lines = [f"| Run | Tree | criterion | held-out trajectories | decision {head} | all |",
             "|---|---|---|---|" + "---|" * decisions + "---|"]
    for run, trees in results.items():
        for name, r in trees.items():
            cells = " | ".join("-" if v is None else f"{v:.2f}" for v in r["by_decision"])
            lines.append(f"| {run} | {name} | {r['criterion']} | {r['n_heldout_trajectories']} | "
                         f"{cells} | {r['heldout']:.3f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="finished SkillTree run directories")
    parser.add_argument("--trees", nargs="+", default=list(TREES),
                        help="distilled trees by their distill.json name")
    parser.add_argument("--decisions", type=int, default=6, help="decision indices to report")
    args = parser.parse_args()
    results = {str(p): by_decision(RunDir(p), args.trees, args.decisions) for p in args.runs}
    print(markdown(results, args.decisions))


if __name__ == "__main__":
    main()
