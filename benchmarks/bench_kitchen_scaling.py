"""Franka Kitchen env throughput with the envs stepped in worker processes, and Stage 2's wall
time per env step against raw single-process simulation.

    python benchmarks/bench_kitchen_scaling.py [--env kitchen-mkbl] [--num-envs 16]
        [--workers 1 2 4 8 16] [--env-steps 3200] [--rl-env-steps 4000] [--threads 1]
        [--no-rl] [--out FILE.json]

1. Raw simulation: the preset's batched task env (`make_env`) stepped with uniform random
   actions in [-1, 1], ended episodes reset (masked) as the collector does. Once serial (the
   env in this process, `env_workers = 1`) and once per `--workers` value W as a `ParallelEnv`
   of W processes (W = 1: one worker process, the messaging cost alone). Construction and a
   short warm-up are not timed.
2. RL (unless `--no-rl`): `skilltree.rl.sac.train` with the preset's train settings on the same
   envs (serial, then each W) for `--rl-env-steps`, an untrained skill model of the preset's
   size (it costs what a trained one does), rate from the loop's own
   `charts/env_steps_per_s`. The loop's evaluations (at step 0 and at the end) are replaced by
   a constant score: they are not part of that rate and would dominate a short run.
   `rl_time_vs_raw_serial` is RL wall time per env step over the serial raw simulation's: the
   issue's target is <= 1.1 on 2 cores.

Prints one JSON object (also written to `--out`): machine, CPU count, the load averages before
and after each measurement, every rate, and for raw simulation the CPU milliseconds per env step
of this process and its workers together (Linux), which a machine shared with other jobs
distorts less than wall time. W larger than the number of envs is capped at one
env per worker.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from typing import Any

import numpy as np
import torch

from skilltree.config import build_config
from skilltree.envs.factory import env_builder, make_env
from skilltree.envs.parallel import ParallelEnv
from skilltree.io import write_json
from skilltree.models.skill_model import SkillModel, SkillModelConfig
from skilltree.rl import loop
from skilltree.rl.sac import train
from skilltree.runs import RunDir, read_metrics


def build(preset: Any, num_envs: int, seed: int, workers: int | None) -> Any:
    """The serial env (workers None) or a `ParallelEnv` of `workers` processes."""
    if workers is None:
        return make_env(preset, num_envs, seed)
    make, seeding = env_builder(preset, seed)
    return ParallelEnv(make, num_envs, workers, seed, seeding)


def cpu_seconds(env: Any) -> float:
    """CPU seconds used so far by this process and the env's worker processes (read from
    Linux's /proc; this process alone elsewhere)."""
    total = time.process_time()
    for pid in getattr(env, "pids", []):
        try:
            fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def raw_rate(env: Any, env_steps: int, seed: int = 0) -> tuple[float, float]:
    """(env steps per second, CPU milliseconds per env step) of random actions with masked
    resets, after 2 warm-up steps. CPU time adds up this process and the workers: on a
    machine shared with other jobs it shows the cost that wall time hides."""
    rng = np.random.default_rng(seed)
    n = env.num_envs
    env.reset(seed=seed)
    for _ in range(2):
        env.step(rng.uniform(-1, 1, (n, env.act_dim)).astype(np.float32))
    steps, start, cpu = 0, time.perf_counter(), cpu_seconds(env)
    while steps < env_steps:
        _, _, terminated, truncated, _ = env.step(
            rng.uniform(-1, 1, (n, env.act_dim)).astype(np.float32))
        steps += n
        ended = terminated | truncated
        if ended.any():
            env.reset(mask=ended)
    wall = time.perf_counter() - start
    return steps / wall, 1000 * (cpu_seconds(env) - cpu) / steps


def rl_rate(cfg: Any, num_envs: int, env_steps: int, threads: int, workers: int | None) -> float:
    """Stage 2's env steps per second (collection and updates, evaluations excluded)."""
    probe = make_env(cfg.preset, 1, 0)
    torch.manual_seed(0)
    model_cfg = SkillModelConfig.from_pretrain(cfg.pretrain, probe.obs_dim, probe.act_dim,
                                               probe.feature_names)
    getattr(probe, "close", lambda: None)()
    model = SkillModel(model_cfg).eval()
    unit = np.array([[0.0], [1.0]], np.float32)  # mean 0.5, std 0.5: any fixed statistics
    model.set_normalization(np.zeros((2, model_cfg.obs_dim), np.float32) + unit,
                            np.zeros((2, model_cfg.act_dim), np.float32) + unit)
    tcfg = replace(cfg.train, total_env_steps=env_steps, num_envs=num_envs,
                   warmup_transitions=64, eval_every=10**12, checkpoint_every=10**12,
                   log_every=10**12, eval_episodes=num_envs, num_threads=threads)
    with tempfile.TemporaryDirectory() as tmp, skipped_evaluations():
        train(tcfg, model, lambda n, s: build(cfg.preset, n, s, workers), tmp, progress=False)
        rows = [r for r in read_metrics(RunDir(tmp).file("metrics.csv"))
                if r["name"] == "charts/env_steps_per_s"]
    return float(rows[-1]["value"])


@contextmanager
def skipped_evaluations() -> Iterator[None]:
    """`train_online` without its evaluation episodes (a constant score in every mode)."""
    real = loop.evaluate_modes

    def constant(learner: Any, env: Any, episodes: int, seed: int) -> dict[str, Any]:
        return {suffix: {"acs_mean": 0.0} for suffix in learner.eval_modes}

    loop.evaluate_modes = constant
    try:
        yield
    finally:
        loop.evaluate_modes = real


def measured(fn: Any, *args: Any) -> dict[str, Any]:
    """`fn(*args)`'s rate (and CPU cost, where it returns one) with its wall time and the load
    averages before and after."""
    before = os.getloadavg()
    start = time.perf_counter()
    out = fn(*args)
    rate, cpu_ms = out if isinstance(out, tuple) else (out, None)
    row = {"env_steps_per_s": round(rate, 1), "seconds": round(time.perf_counter() - start, 1),
           "load_before": [round(x, 2) for x in before],
           "load_after": [round(x, 2) for x in os.getloadavg()]}
    if cpu_ms is not None:
        row["cpu_ms_per_env_step"] = round(cpu_ms, 2)
    return row


def commit() -> str | None:
    """The checked-out commit, `+dirty` when the working tree differs from it."""
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], capture_output=True, text=True, check=True,
                              cwd=os.path.dirname(os.path.abspath(__file__))).stdout.strip()
    try:
        head = git("rev-parse", "--short", "HEAD")
        return head + ("+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")
    except (OSError, subprocess.SubprocessError):
        return None


def cpu_model() -> str:
    """The CPU's model name (Linux's /proc/cpuinfo), else what `platform` knows."""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="kitchen-mkbl")
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--env-steps", type=int, default=3200, help="raw env steps per setting")
    parser.add_argument("--rl-env-steps", type=int, default=4000)
    parser.add_argument("--threads", type=int, default=1, help="torch threads of the learner")
    parser.add_argument("--no-rl", action="store_true")
    parser.add_argument("--out", default=None, help="also write the JSON here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg = build_config(args.env, "default")
    settings: list[tuple[str, int | None]] = [("serial", None)]
    settings += [(f"workers={w}", w) for w in args.workers]

    raw: dict[str, Any] = {}
    for name, workers in settings:
        env = build(cfg.preset, args.num_envs, 0, workers)
        try:
            raw[name] = measured(raw_rate, env, args.env_steps)
        finally:
            getattr(env, "close", lambda: None)()
        if workers is not None:
            raw[name]["workers"] = env.workers
        print(json.dumps({"raw": name, **raw[name]}), flush=True)
    serial = raw["serial"]["env_steps_per_s"]
    for name in raw:
        raw[name]["speedup_vs_serial"] = round(raw[name]["env_steps_per_s"] / serial, 2)

    rl: dict[str, Any] = {}
    if not args.no_rl:
        for name, workers in settings:
            rl[name] = measured(rl_rate, cfg, args.num_envs, args.rl_env_steps, args.threads,
                                workers)
            rl[name]["rl_time_vs_raw_serial"] = round(serial / rl[name]["env_steps_per_s"], 2)
            print(json.dumps({"rl": name, **rl[name]}), flush=True)

    report = {"env": args.env, "num_envs": args.num_envs, "env_steps": args.env_steps,
              "rl_env_steps": args.rl_env_steps, "threads": args.threads, "commit": commit(),
              "machine": cpu_model(),
              "cpu_count": os.cpu_count(), "raw": raw, "rl": rl}
    print(json.dumps(report, indent=1))
    if args.out:
        write_json(args.out, report)


if __name__ == "__main__":
    main()
