"""Table over seeds from finished `skilltree run` directories, plus KL(pi || prior).

    python benchmarks/aggregate_seeds.py runs/minikitchen-mkbl-seed0 runs/minikitchen-mkbl-seed1 ...

For every row of the runs' `results.json`: the mean +- std over seeds of the per-seed ACS
means (each over the run's evaluation episodes), the per-seed values and the mean leaf count.
KL(pi_h || prior) is measured on the states the trained policy visited in its distillation
roll-outs (`checkpoints/distill_rollouts.safetensors`), with the run's own skill model prior.
Prints Markdown.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from skilltree.distill import HighLevelDataset
from skilltree.io import read_json
from skilltree.models.skill_model import SkillModel
from skilltree.rl import losses
from skilltree.runs import RunDir


def policy_prior_kl(run: RunDir) -> float:
    model = SkillModel.load(run.checkpoints / "skill_model").eval()
    data = HighLevelDataset.load(run.checkpoints / "distill_rollouts.safetensors")
    with torch.no_grad():
        log_pi = torch.log(torch.from_numpy(data.policy_probs).clamp_min(1e-12))
        log_prior = model.prior_log_probs(torch.from_numpy(data.states).float()).double()
        return float(losses.kl_to_prior(log_pi, log_prior).mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("runs", nargs="+")
    args = parser.parse_args()
    runs = [RunDir(p) for p in args.runs]
    results = [read_json(r.file("results.json")) for r in runs]
    seeds = [res["seed"] for res in results]
    names = [row["name"] for row in results[0]["rows"]]
    print(f"ACS over seeds {seeds} ({results[0]['episodes']} episodes per seed and row)\n")
    print("| Method | ACS (mean ± std over seeds) | per seed | Leaves |")
    print("|---|---|---|---|")
    for name in names:
        rows = [next(r for r in res["rows"] if r["name"] == name) for res in results]
        acs = np.array([r["acs_mean"] for r in rows])
        leaves = [r["leaves"] for r in rows if r["leaves"] is not None]
        leaf = f"{np.mean(leaves):.0f}" if leaves else "-"
        per_seed = ", ".join(f"{a:.2f}" for a in acs)
        print(f"| {name} | {acs.mean():.2f} ± {acs.std():.2f} | {per_seed} | {leaf} |")
    kls = [policy_prior_kl(r) for r in runs]
    print("\nKL(pi_h || prior) on the policy's own roll-out states, per seed: "
          + ", ".join(f"{k:.2f}" for k in kls))
    for r in runs:
        train = read_json(r.file("train.json"))
        print(f"- {r.path.name}: selected policy of env step {train['selected_step']} "
              f"(soft/hard ACS there {train['eval']['soft']['acs_mean']:.2f}/"
              f"{train['eval']['hard']['acs_mean']:.2f}; final step "
              f"{train['eval_last']['soft']['acs_mean']:.2f}/"
              f"{train['eval_last']['hard']['acs_mean']:.2f})")


if __name__ == "__main__":
    main()
