"""The stage table, and `run_all`: every stage in order, skipping finished ones."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rich.console import Console

from skilltree.config import Config
from skilltree.config.run import validate_config
from skilltree.io import write_json
from skilltree.pipeline.artifacts import prepare
from skilltree.pipeline.stages import (
    run_collect,
    run_distill,
    run_evaluate,
    run_explain,
    run_pretrain,
    run_train,
)
from skilltree.runs import RunDir
from skilltree.threads import torch_threads

console = Console()

STAGES: dict[str, Callable[[Config], dict[str, Any]]] = {
    "collect": run_collect,
    "pretrain": run_pretrain,
    "train": run_train,
    "distill": run_distill,
    "evaluate": run_evaluate,
    "explain": run_explain,
}
"""The pipeline's stages in order, by name (the CLI's stage commands)."""


def run_stage(cfg: Config, stage: str) -> dict[str, Any]:
    """Run one stage, holding the run directory's lock. Roll-outs run small batches where a
    second torch thread only adds contention, so a stage runs single-threaded except where its
    config sets a count."""
    validate_config(cfg)
    with RunDir(cfg.run_dir_path).lock(), torch_threads(1):
        return STAGES[stage](cfg)


def run_all(cfg: Config) -> dict[str, Any]:
    """All stages in order, holding the run directory's lock; a stage already finished here
    under the same config (its artifacts intact) is skipped, and every stage after one that
    ran runs too."""
    validate_config(cfg)
    with RunDir(cfg.run_dir_path).lock():
        return _run_all(cfg)


def _run_all(cfg: Config) -> dict[str, Any]:
    run_dir = prepare(cfg)
    timings: dict[str, float] = {}
    ran = False
    for stage in STAGES:
        fp = cfg.stage_fingerprint(stage)
        if not ran and run_dir.is_done(stage, fp):
            console.print(f"[bold]{stage}[/bold]: already done in {run_dir.path}, skipped")
            continue
        damaged = run_dir.damaged(stage) if run_dir.done_marker(stage).exists() else []
        if damaged:
            console.print(f"[yellow]{stage}: {'; '.join(damaged)}: running {stage} "
                          "again[/yellow]")
        console.rule(f"{stage}")
        t0 = time.perf_counter()
        run_stage(cfg, stage)
        timings[stage] = time.perf_counter() - t0
        ran = True
    results_md = run_dir.file("results.md")
    if results_md.exists():
        console.rule("results")
        console.print(results_md.read_text())
    console.print(f"run directory: {run_dir.path}  (stage seconds: "
                  + ", ".join(f"{k} {v:.0f}" for k, v in timings.items()) + ")")
    write_json(run_dir.file("run_timings.json"), timings)
    return {"run_dir": str(run_dir.path), "timings": timings}
