"""`benchmarks/bench_kitchen_scaling.py` runs on the Kitchen preset as it is configured today."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest


def test_stage_2_rate_runs_on_the_kitchen_preset():
    pytest.importorskip("gymnasium_robotics")
    spec = importlib.util.spec_from_file_location(
        "bench_kitchen_scaling",
        Path(__file__).resolve().parents[2] / "benchmarks" / "bench_kitchen_scaling.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    cfg = bench.build_config("kitchen-mkbl", "default")
    # The preset's skill model standardises actions, so the untrained model needs both the
    # observation and the action statistics (the benchmark once failed here).
    assert cfg.pretrain.action_norm == "std"
    rate = bench.rl_rate(cfg, num_envs=2, env_steps=40, threads=1, workers=None)
    assert rate > 0
