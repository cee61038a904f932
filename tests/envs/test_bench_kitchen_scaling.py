"""`benchmarks/bench_kitchen_scaling.py` runs on the Kitchen preset as it is configured today."""

from __future__ import annotations

import pytest

from tests.benchmark_scripts import load_benchmark


def test_stage_2_rate_runs_on_the_kitchen_preset():
    pytest.importorskip("gymnasium_robotics")
    bench = load_benchmark("bench_kitchen_scaling")
    cfg = bench.build_config("kitchen-mkbl", "default")
    # The preset's skill model standardises actions, so the untrained model needs both the
    # observation and the action statistics (the benchmark once failed here).
    assert cfg.pretrain.action_norm == "std"
    rate = bench.rl_rate(cfg, num_envs=2, env_steps=40, threads=1, workers=None)
    assert rate > 0
