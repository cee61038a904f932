"""Measure the scripted Franka Kitchen demonstrator over generated play trajectories.

Prints per-subtask success inside chains, steps per subtask, trajectory lengths (and those of
4-subtask chains, against the 280-step episode), simulator faults and the generation time, then
one JSON line with the same figures.

    python benchmarks/bench_kitchen_demo.py --episodes 50 --workers 2 [--demonstrator feedback]
        [--out results.json]
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from skilltree.envs.franka import (  # noqa: E402
    DEFAULT_NOISE,
    DEMONSTRATORS,
    generate_kitchen_play_results,
)
from skilltree.envs.kitchen import SUBTASKS  # noqa: E402
from skilltree.io import write_json  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--noise", type=float, default=DEFAULT_NOISE)
    parser.add_argument("--demonstrator", choices=DEMONSTRATORS, default="plan")
    parser.add_argument("--out", type=str, default=None, help="also write the figures as JSON")
    args = parser.parse_args()

    start = time.perf_counter()
    results = generate_kitchen_play_results(  # first draws only: what the expert achieves
        args.episodes, args.seed, workers=args.workers, noise=args.noise,
        demonstrator=args.demonstrator,
    )
    seconds = time.perf_counter() - start

    attempts = [
        (name, ok, steps)
        for r in results
        for name, ok, steps in zip(r.chain, r.completed, r.steps, strict=True)
    ]
    per_subtask = {}
    for name in SUBTASKS:
        ok = np.array([a[1] for a in attempts if a[0] == name], dtype=bool)
        steps = np.array([a[2] for a in attempts if a[0] == name])
        per_subtask[name] = {
            "attempts": int(ok.size),
            "successes": int(ok.sum()),
            "success_rate": float(ok.mean()) if ok.size else None,
            "mean_steps": float(steps.mean()) if ok.size else None,
            "max_steps": int(steps.max()) if ok.size else None,
        }
    lengths = np.array([r.episode.length for r in results])
    four = np.array([r.episode.length for r in results if len(r.chain) == 4])
    all_steps = np.array([st for r in results for st in r.steps])
    total_steps = int(lengths.sum())
    summary = {
        "episodes": len(results),
        "seed": args.seed,
        "workers": args.workers,
        "noise": args.noise,
        "demonstrator": args.demonstrator,
        "generation_seconds": round(seconds, 2),
        "env_steps": total_steps,
        "steps_per_second": round(total_steps / seconds, 1),
        "episode_length_mean": float(lengths.mean()),
        "episode_length_max": int(lengths.max()),
        "four_subtask_chains": int(four.size),
        "four_subtask_length_mean": float(four.mean()) if four.size else None,
        "four_subtask_length_max": int(four.max()) if four.size else None,
        "four_subtask_within_280": float(np.mean(four <= 280)) if four.size else None,
        "steps_per_subtask_mean": float(all_steps.mean()),
        "subtask_success_rate": float(np.mean([a[1] for a in attempts])),
        "valid_trajectories": float(np.mean([r.valid for r in results])),
        "faults": [r.fault for r in results if r.fault],
        "per_subtask": per_subtask,
    }

    print(f"{len(results)} play trajectories in {seconds:.1f} s ({args.workers} workers, "
          f"{summary['steps_per_second']} env steps/s)")
    print(f"{'subtask':15s} {'success':>9s} {'mean steps':>11s} {'max':>5s}")
    for name, row in per_subtask.items():
        if row["attempts"]:
            print(f"{name:15s} {row['successes']:>3d}/{row['attempts']:<4d} "
                  f"{row['mean_steps']:>11.1f} {row['max_steps']:>5d}")
    print(f"trajectory length mean {lengths.mean():.0f}, max {lengths.max()}; 4-subtask chains: "
          f"{four.size}, mean {summary['four_subtask_length_mean']}, "
          f"within 280 steps {summary['four_subtask_within_280']}")
    print(json.dumps(summary))
    if args.out:
        write_json(args.out, summary)


if __name__ == "__main__":
    main()
