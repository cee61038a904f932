"""Kill-and-resume: a `skilltree` process SIGKILLed at a random moment of a random stage and
resumed with --resume gives the uninterrupted run's results and artifacts, byte for byte
(benchmarks/faults.py has the many-kill version over whole runs)."""

from __future__ import annotations

import contextlib
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from skilltree.cli import parse_config
from skilltree.pipeline import run_stage
from skilltree.runs import RunDir
from tests.benchmark_scripts import load_benchmark

faults = load_benchmark("faults")

MICRO = ["--pretrain.num-skills", "4", "--pretrain.prior-depth", "2",
         "--train.total-env-steps", "800", "--train.eval-every", "400",
         "--train.checkpoint-every", "400", "--distill.episodes", "4",
         "--distill.dagger-episodes", "2", "--evaluate.episodes", "2",
         "--evaluate.num-envs", "2", "--explain.label-windows", "100",
         "--explain.max-path-states", "1"]
"""The tiny budget cut further, so a reference and a killed and resumed run fit a test."""


def _compared(run: RunDir, stage: str) -> dict:
    return faults.artifact_sums(run.path, (stage,))[stage]


def test_a_stage_killed_at_a_random_moment_resumes_to_the_same_artifacts(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    rng = random.Random()
    stage = rng.choice(("pretrain", "train", "distill", "evaluate"))
    args = ["--budget", "tiny", "--run-name", "faults", "--no-progress", *MICRO]
    ref_cfg = parse_config("run", ["--runs-root", str(tmp_path / "ref"), *args])
    kill_cfg = parse_config("run", ["--runs-root", str(tmp_path / "killed"), *args])
    before = faults.STAGES[: faults.STAGES.index(stage)]
    for s in before:
        run_stage(ref_cfg, s)
    shutil.copytree(ref_cfg.run_dir_path, kill_cfg.run_dir_path)  # the same inputs
    t0 = time.perf_counter()
    run_stage(ref_cfg, stage)  # the uninterrupted reference
    delay = rng.random() * (time.perf_counter() - t0)

    killed = RunDir(kill_cfg.run_dir_path)
    proc = subprocess.Popen([sys.executable, "-m", "skilltree.cli", stage, "--runs-root",
                             str(tmp_path / "killed"), *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True,
                            env={**os.environ, "MPLBACKEND": "Agg"})
    while proc.poll() is None and not killed.lock_path.read_text().strip():
        time.sleep(0.01)  # the stage begins once the command holds the lock
    time.sleep(delay)
    landed = proc.poll() is None
    with contextlib.suppress(ProcessLookupError):  # a stage that ended first left no group
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    run_stage(replace(kill_cfg, resume=True), stage)
    why = f"{stage} killed {delay:.2f} s in (landed: {landed})"
    assert _compared(killed, stage) == _compared(RunDir(ref_cfg.run_dir_path), stage), why
    assert _compared(killed, stage), why  # the comparison had artifacts to compare
    if stage == "evaluate":
        assert killed.file("results.json").read_bytes() == \
            RunDir(ref_cfg.run_dir_path).file("results.json").read_bytes()


def _kill_whole_run(tmp_path: Path, extra: list[str]) -> None:
    rng = random.Random()
    target = rng.choice(faults.STAGES)
    ref = faults.reference_run("tiny", tmp_path, extra)
    out = faults.kill_round("tiny", tmp_path, "killed", [target], ref, rng, extra)
    why = f"killed in {target}: {out}"
    assert out["exit"] == 0, why
    assert out["results_equal"] and out["artifacts_equal"], why
    run = RunDir(tmp_path / "killed" / "runs" / "faults")
    assert all(run.done_marker(s).exists() and not run.damaged(s) for s in faults.STAGES)
    assert run.lock_path.read_text() == ""  # the last process released it


@pytest.mark.slow
def test_skilltree_run_killed_in_a_random_stage_resumes_to_the_same_results(tmp_path):
    _kill_whole_run(tmp_path, MICRO)


@pytest.mark.slow
def test_the_same_at_the_tiny_budget(tmp_path):
    _kill_whole_run(tmp_path, [])
