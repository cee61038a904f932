"""What the DC+D depth sweep adds to the evaluate stage of finished runs.

    python benchmarks/depth_sweep_cost.py runs/minikitchen-mkbl-seed0 [--repeat 2]

Times the evaluate stage's evaluation (`pipeline.stages.evaluate_all`) of each run twice on the
same start states, single-threaded as the stage runs: the table's rows alone, and the rows plus
the depth sweep's trees (the distill stage must have run with a non-empty
`distill.depth_sweep`). Both numbers are the best of `--repeat`; the difference is what the depth
sweep costs. Also prints how many distinct depth trees were evaluated (trees that decide alike
share one evaluation) and each depth's row.
Writes nothing. Prints Markdown.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from skilltree.config import config_from_dict
from skilltree.io import read_json
from skilltree.pipeline.stages import evaluate_all
from skilltree.runs import RunDir
from skilltree.threads import torch_threads


def best_time(run: RunDir, cfg, depth_sweep: bool, repeat: int) -> tuple[float, object]:
    best, ev = float("inf"), None
    for _ in range(repeat):
        started = time.perf_counter()
        with torch_threads(1):  # as the pipeline runs every stage
            ev = evaluate_all(cfg, run, depth_sweep=depth_sweep)
        best = min(best, time.perf_counter() - started)
    return best, ev


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="finished SkillTree run directories")
    parser.add_argument("--repeat", type=int, default=1, help="timings per variant (best kept)")
    args = parser.parse_args()
    print("| Run | Episodes per policy | Table rows (s) | + depth sweep (s) | Added (s) | "
          "Depth trees evaluated |")
    print("|---|---|---|---|---|---|")
    details = []
    for path in args.runs:
        run = RunDir(path)
        cfg = config_from_dict(read_json(run.file("config.json")))
        base, _ = best_time(run, cfg, False, args.repeat)
        full, ev = best_time(run, cfg, True, args.repeat)
        own = [d for d in ev.depths if d["unavailable"] is None and d["same_tree_as"] is None]
        print(f"| {path} | {cfg.evaluate.episodes} | {base:.1f} | {full:.1f} | "
              f"{full - base:.1f} | {len(own)} of {len(ev.depths)} |")
        details.append((path, ev.depths))
    for path, depths in details:
        print(f"\n{path}:\n")
        print("| Depth | Leaves | ACS | Fidelity | Same tree as |")
        print("|---|---|---|---|---|")
        for d in depths:
            acs = "n/a" if d["acs_mean"] is None else f"{d['acs_mean']:.2f} ± {d['acs_std']:.2f}"
            fid = "n/a" if d["fidelity"] is None else f"{100 * d['fidelity']:.1f}%"
            print(f"| {d['depth']} | {d['leaves']} | {acs} | {fid} | "
                  f"{d['same_tree_as'] or '-'} |")


if __name__ == "__main__":
    main()
