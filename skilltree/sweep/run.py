"""`run_sweep`: plan, skip finished cells, prepare shared inputs, run the rest, report."""

from __future__ import annotations

import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rich.console import Console

from skilltree.io import read_json, write_json
from skilltree.progress import progress_bar
from skilltree.runs import RunDir
from skilltree.sweep.backends import OnDone, run_local, run_ray
from skilltree.sweep.config import SweepConfig
from skilltree.sweep.methods import METHODS, MethodSpec
from skilltree.sweep.plan import (
    DONE_STAGE,
    FAILED_MARKER,
    Cell,
    CellOutcome,
    is_cell_done,
    plan_cells,
)
from skilltree.sweep.report import write_report


def _skipped_outcome(cell: Cell) -> CellOutcome:
    info = read_json(RunDir(cell.run_dir).done_marker(DONE_STAGE))
    return CellOutcome(cell.env, cell.method, cell.seed, "skipped",
                       float(info.get("seconds", 0.0)), str(cell.run_dir))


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
    started = time.perf_counter()
    methods = METHODS if methods is None else methods
    cells = plan_cells(sweep, methods)
    sweep.root.mkdir(parents=True, exist_ok=True)
    write_json(sweep.root / "sweep.json", sweep.to_dict())
    outcomes: dict[tuple[str, str, int], CellOutcome] = {}
    todo = []
    for cell in cells:
        if is_cell_done(cell):
            outcomes[cell.key] = _skipped_outcome(cell)
        elif not sweep.aggregate_only:
            todo.append(cell)
    if todo:
        counts = {"done": 0, "failed": 0}
        with progress_bar("sweep", total=len(todo), enabled=sweep.progress) as bar:

            def on_done(outcome: CellOutcome) -> None:
                outcomes[(outcome.env, outcome.method, outcome.seed)] = outcome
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
    wall = time.perf_counter() - started
    report = write_report(sweep, cells, outcomes, methods, wall)
    _print_summary(sweep, report)
    return report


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
