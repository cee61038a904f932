"""Batched MiniKitchen throughput on one core (target: >= 20,000 env steps/s with 64 envs).

Run: `.venv/bin/python benchmarks/bench_env.py [--num-envs 64] [--steps 2000]`; prints one JSON
line. Thread pools are pinned to one thread before NumPy loads so the figure is per core.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from skilltree.envs.minikitchen import MKBL, BatchedMiniKitchen, MiniKitchenEnv  # noqa: E402


def bench_batched(num_envs: int, steps: int, seed: int = 0) -> float:
    """Env steps per second with random actions and masked resets of finished episodes."""
    env = BatchedMiniKitchen(num_envs, tasks=MKBL, seed=seed)
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, num_envs, 3)).astype(np.float32)
    env.reset(seed=seed)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        ended = terminated | truncated
        if ended.any():
            env.reset(mask=ended)
    return num_envs * steps / (time.perf_counter() - start)


def bench_single(steps: int, seed: int = 0) -> float:
    """Steps per second of the Gymnasium env (one episode at a time)."""
    env = MiniKitchenEnv(tasks=MKBL)
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, 3)).astype(np.float32)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=2000, help="batched steps")
    args = parser.parse_args()
    bench_batched(args.num_envs, 50)  # warm-up
    batched = bench_batched(args.num_envs, args.steps)
    single = bench_single(min(args.steps, 3000))
    print(
        json.dumps(
            {
                "benchmark": "minikitchen_env",
                "num_envs": args.num_envs,
                "batched_env_steps_per_s": round(batched),
                "single_env_steps_per_s": round(single),
                "target_env_steps_per_s": 20000,
                "meets_target": batched >= 20000,
            }
        )
    )


if __name__ == "__main__":
    main()
