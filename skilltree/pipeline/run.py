"""The stage table, and `run_all`: every stage in order, skipping finished ones."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rich.console import Console

from skilltree.config import Config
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
    """Run one stage. Roll-outs run small batches where a second torch thread only adds
    contention, so a stage runs single-threaded except where its config sets a count."""
    with torch_threads(1):
        return STAGES[stage](cfg)


def run_all(cfg: Config) -> dict[str, Any]:
    """All stages in order; a stage already finished here under the same config is skipped."""
    run_dir = prepare(cfg)
    timings: dict[str, float] = {}
    for stage in STAGES:
        if run_dir.is_done(stage, cfg.stage_fingerprint(stage)):
            console.print(f"[bold]{stage}[/bold]: already done in {run_dir.path}, skipped")
            continue
        console.rule(f"{stage}")
        t0 = time.perf_counter()
        run_stage(cfg, stage)
        timings[stage] = time.perf_counter() - t0
    results_md = run_dir.file("results.md")
    if results_md.exists():
        console.rule("results")
        console.print(results_md.read_text())
    console.print(f"run directory: {run_dir.path}  (stage seconds: "
                  + ", ".join(f"{k} {v:.0f}" for k, v in timings.items()) + ")")
    write_json(run_dir.file("run_timings.json"), timings)
    return {"run_dir": str(run_dir.path), "timings": timings}
