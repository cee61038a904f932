"""Re-evaluate finished runs and report which task subtasks each policy completes out of order.

    python benchmarks/out_of_order.py runs/table1/minikitchen-mlsh/seed{0,1,2,3,4} \
        runs/table1/minikitchen-mlsh/seed{0,1,2,3,4}-vq-spirl

A subtask completed before its turn is never rewarded and caps the episode's ACS below it, so a
policy that stalls at k subtasks has either not learned subtask k+1 or already spent it (in
MiniKitchen, opening the hinge door also blocks the slide cabinet behind it). Runs written
before `PolicyResult.out_of_order` existed lack the rates; this recomputes them on the run's own
evaluation start states, writing nothing into the run. SkillTree run directories go through
`pipeline.evaluate_run` and baseline ones through `baselines.runner.evaluate_baseline_run`
(every row of the run's table either way). The recomputed ACS is printed beside the stored
one: on the same machine they are equal. Prints Markdown.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from skilltree.config import config_from_dict
from skilltree.evaluate import PolicyResult, format_out_of_order
from skilltree.io import read_json
from skilltree.runs import RunDir


def run_rows(path: Path) -> list[PolicyResult]:
    run = RunDir(path)
    if run.file("baseline.json").exists():
        from skilltree.baselines.runner import evaluate_baseline_run

        return evaluate_baseline_run(path)
    from skilltree.pipeline import evaluate_run

    return evaluate_run(config_from_dict(read_json(run.file("config.json"))), run)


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
