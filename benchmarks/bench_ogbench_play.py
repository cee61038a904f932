"""Speed of the OGBench families and success rates of their shipped oracles.

    python benchmarks/bench_ogbench_play.py [--steps 2000] [--episodes 20] [--per-subtask 10]
        [--workers 1] [--families scene cube] [--json out.json]

Measures, per family (`scene` = CALVIN-like, `cube` = Office-like), on one process unless
--workers says otherwise:
- env steps/s with random actions (model construction excluded);
- play generation: trajectories and env steps per second of `generate_play_results` (first
  draws, redraw=False), with the share of valid trajectories and per-subtask success over the
  subtasks the generator drew;
- per-subtask oracle success: each subtask run alone `--per-subtask` times from a start where it
  is feasible (`SUBTASK_STARTS` / `subtask_start`), with the play data's noise and speeds.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections import defaultdict

import numpy as np

from skilltree.envs.cube import SUBTASKS as CUBE_SUBTASKS
from skilltree.envs.cube import CubeTaskEnv, subtask_start
from skilltree.envs.ogbench_play import generate_play_results, run_play_episode
from skilltree.envs.scene import SUBTASK_STARTS, SceneTaskEnv
from skilltree.envs.scene import SUBTASKS as SCENE_SUBTASKS


def env_speed(family: str, steps: int) -> float:
    env = SceneTaskEnv(()) if family == "scene" else CubeTaskEnv(())
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    start = time.perf_counter()
    for t in range(steps):
        _, _, _, truncated, _ = env.step(rng.uniform(-1, 1, 5))
        if truncated:
            env.reset(seed=t)
    rate = steps / (time.perf_counter() - start)
    env.close()
    return rate


def play_stats(family: str, episodes: int, workers: int) -> dict:
    start = time.perf_counter()
    results = generate_play_results(family, episodes, seed=0, workers=workers, redraw=False)
    seconds = time.perf_counter() - start
    steps = sum(r.episode.length for r in results)
    tried, done = defaultdict(int), defaultdict(int)
    for r in results:
        for name, ok in zip(r.chain, r.completed, strict=True):
            tried[name] += 1
            done[name] += ok
    return {
        "episodes": episodes, "seconds": seconds, "env_steps": steps,
        "steps_per_second": steps / seconds, "episodes_per_minute": 60 * episodes / seconds,
        "mean_length": steps / episodes,
        "valid_fraction": float(np.mean([r.valid for r in results])),
        "events_per_episode": float(np.mean([len(r.events) for r in results])),
        "faults": sum(r.fault is not None for r in results),
        "attempt_success": {n: [done[n], tried[n]] for n in sorted(tried)},
    }


def per_subtask(family: str, runs: int) -> dict:
    names = SCENE_SUBTASKS if family == "scene" else CUBE_SUBTASKS
    out = {}
    for name in names:
        start = SUBTASK_STARTS[name] if family == "scene" else subtask_start(name)
        results = [run_play_episode(family, seed=1000 + s, chain=(name,), start=start)
                   for s in range(runs)]
        out[name] = {
            "success": float(np.mean([r.completed[0] for r in results])),
            "mean_steps": float(np.mean([r.steps[0] for r in results])),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--per-subtask", type=int, default=10)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--families", nargs="+", default=["scene", "cube"])
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    report = {"machine": platform.processor() or platform.machine(), "args": vars(args)}
    for family in args.families:
        entry = {"env_steps_per_second": env_speed(family, args.steps),
                 "play": play_stats(family, args.episodes, args.workers)}
        if args.per_subtask > 0:
            entry["per_subtask"] = per_subtask(family, args.per_subtask)
        report[family] = entry
        play = entry["play"]
        print(f"{family}: env {entry['env_steps_per_second']:.0f} steps/s; play "
              f"{play['steps_per_second']:.0f} steps/s, {play['episodes_per_minute']:.1f} "
              f"trajectories/min, mean length {play['mean_length']:.0f}, valid "
              f"{play['valid_fraction']:.2f}, events/trajectory {play['events_per_episode']:.2f}")
        for name, stats in entry.get("per_subtask", {}).items():
            print(f"  {name:28s} success {stats['success']:.2f}  steps {stats['mean_steps']:.0f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
