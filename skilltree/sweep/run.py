"""`run_sweep`: plan, skip finished cells, prepare shared inputs, run the rest, report."""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rich.console import Console

from skilltree.io import write_json
from skilltree.progress import progress_bar
from skilltree.runs import RunDir
from skilltree.sweep.backends import OnDone, run_local, run_ray
from skilltree.sweep.config import SweepConfig
from skilltree.sweep.methods import METHODS, MethodSpec
from skilltree.sweep.plan import (
    FAILED_MARKER,
    Cell,
    CellOutcome,
    is_cell_done,
    plan_cells,
    skipped_outcome,
)
from skilltree.sweep.report import write_report


def _prepare_inputs(cells: Sequence[Cell], methods: Mapping[str, MethodSpec],
                    on_failed: OnDone) -> list[Cell]:
    """Run each method's `prepare` once per dataset; cells whose inputs failed are dropped."""
    ready, results = [], {}
    for cell in cells:
        prepare = methods[cell.method].prepare
        if prepare is None:
            ready.append(cell)
            continue
        key = (id(prepare), cell.env, cell.config.dataset_ref())
        if key not in results:
            try:
                prepare(cell.config)
                results[key] = None
            except Exception as exc:
                results[key] = f"{type(exc).__name__}: {exc}".splitlines()[0]
        if results[key] is None:
            ready.append(cell)
        else:
            error = f"preparing inputs failed: {results[key]}"
            write_json(RunDir(cell.run_dir).create().file(FAILED_MARKER),
                       {"env": cell.env, "method": cell.method, "seed": cell.seed,
                        "error": error})
            on_failed(CellOutcome(cell.env, cell.method, cell.seed, "failed", 0.0,
                                  str(cell.run_dir), error))
    return ready


def run_sweep(sweep: SweepConfig, methods: Mapping[str, MethodSpec] | None = None
              ) -> dict[str, Any]:
    """Run every unfinished cell, then aggregate all finished ones; return the root results."""
    return run_sweeps([sweep], methods)[0]


def run_sweeps(sweeps: Sequence[SweepConfig], methods: Mapping[str, MethodSpec] | None = None
               ) -> list[dict[str, Any]]:
    """`run_sweep` for several sweeps at once (a search's trials): their unfinished cells share
    one pool, sized and placed by the first sweep's backend settings, so no worker idles while
    another trial has work; then each sweep is reported on its own."""
    started = time.perf_counter()
    methods = METHODS if methods is None else methods
    plans = [plan_cells(sweep, methods) for sweep in sweeps]
    outcomes: list[dict[tuple[str, str, int], CellOutcome]] = [{} for _ in sweeps]
    owner: dict[Path, int] = {}
    todo = []
    for i, (sweep, cells) in enumerate(zip(sweeps, plans, strict=True)):
        sweep.root.mkdir(parents=True, exist_ok=True)
        write_json(sweep.root / "sweep.json", sweep.to_dict())
        for cell in cells:
            owner[cell.run_dir] = i
            if is_cell_done(cell):
                outcomes[i][cell.key] = skipped_outcome(cell)
            elif not sweep.aggregate_only:
                todo.append(cell)
    if todo:
        _run_cells(sweeps[0], todo, methods, outcomes, owner)
    wall = time.perf_counter() - started
    reports = []
    for sweep, cells, done in zip(sweeps, plans, outcomes, strict=True):
        report = write_report(sweep, cells, done, methods, wall)
        _print_summary(sweep, report)
        reports.append(report)
    return reports


def _run_cells(sweep: SweepConfig, todo: Sequence[Cell], methods: Mapping[str, MethodSpec],
               outcomes: list[dict[tuple[str, str, int], CellOutcome]],
               owner: Mapping[Path, int]) -> None:
    """Prepare inputs and run `todo` on `sweep`'s backend, filing each outcome under its sweep."""
    counts = {"done": 0, "failed": 0}
    with progress_bar("sweep", total=len(todo), enabled=sweep.progress) as bar:

        def on_done(outcome: CellOutcome) -> None:
            outcomes[owner[Path(outcome.run_dir)]][
                (outcome.env, outcome.method, outcome.seed)] = outcome
            counts[outcome.status] += 1
            bar.update(advance=1, info=f"done {counts['done']}  failed {counts['failed']}"
                       + (f"  last failure: {outcome.method}/seed{outcome.seed}"
                          if counts["failed"] else ""))

        ready = _prepare_inputs(todo, methods, on_done)
        workers = max(1, min(sweep.workers or os.cpu_count() or 1, len(ready) or 1))
        if ready and sweep.backend == "ray":
            run_ray(ready, on_done, address=sweep.ray_address,
                    num_cpus=sweep.workers or os.cpu_count(),
                    cpus_per_cell=sweep.ray_cpus_per_cell)
        elif ready:
            run_local(ready, workers, on_done, start_method=sweep.start_method)


def _print_summary(sweep: SweepConfig, report: Mapping[str, Any]) -> None:
    console = Console()
    n = report["counts"]
    console.print(f"sweep {sweep.name}: {n['done']} ran, {n['skipped']} already finished, "
                  f"{n['failed']} failed, {n['not run']} not run in {report['wall_time_s']:.1f} s"
                  f" -> {sweep.root / 'results.md'}", markup=False)
    for c in report["cells"]:
        if c["status"] == "failed":
            console.print(f"  failed: {c['env']}/{c['method']}/seed{c['seed']}: {c['error']} "
                          f"(see {Path(c['run_dir']) / FAILED_MARKER})", markup=False,
                          soft_wrap=True)
