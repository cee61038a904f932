"""The sweep report: results.json, results.md, table.json, the learning-curve figure and the
depth sweep's ACS-vs-leaves figure."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, replace
from typing import Any

from skilltree.errors import ArtifactError
from skilltree.io import read_json, write_json, write_text
from skilltree.runs import RunDir
from skilltree.sweep.config import SweepConfig
from skilltree.sweep.curves import (
    Curve,
    plot_depth_sweep,
    plot_learning_curves,
    read_curve,
    summarize_curves,
)
from skilltree.sweep.depths import DepthSummary, depth_summaries
from skilltree.sweep.efficiency import Efficiency, efficiency_markdown, sample_efficiency
from skilltree.sweep.methods import MethodSpec
from skilltree.sweep.plan import CELL_LOG, DONE_STAGE, FAILED_MARKER, Cell, CellOutcome
from skilltree.sweep.table import TableRow, aggregate_table, table_markdown
from skilltree.sweep.table_json import (
    build_table_json,
    cells_value,
    git_commit,
    machine_spec,
    table_json_markdown,
    write_table_json,
)

TABLE_JSON = "table.json"
"""The sweep's table as JSON (`skilltree.sweep.table_json`), beside results.md."""
DEPTH_FIGURE = "acs_vs_leaves"
"""The depth sweep's figure (`.png`, `.svg`), written when some cell has a depth sweep."""


def write_report(sweep: SweepConfig, cells: Sequence[Cell],
                 outcomes: Mapping[tuple[str, str, int], CellOutcome],
                 methods: Mapping[str, MethodSpec], wall_seconds: float) -> dict[str, Any]:
    """Aggregate every finished cell into results.json, table.json, results.md and the curve
    figure; a cell whose results.json has gone since it finished is reported as failed."""
    outcomes = dict(outcomes)
    finished, per_cell = [], []
    for c in cells:
        if c.key not in outcomes or outcomes[c.key].status == "failed":
            continue
        try:
            per_cell.append((c.env, c.method, c.seed, read_json(c.run_dir / "results.json")))
            finished.append(c)
        except ArtifactError as exc:  # deleted or corrupted since: report it, keep the rest
            outcomes[c.key] = replace(outcomes[c.key], status="failed", error=str(exc))
    rows = aggregate_table(per_cell)
    curves = []
    for env in dict.fromkeys(c.env for c in cells):
        for method in dict.fromkeys(c.method for c in cells):
            group = [c for c in finished if c.env == env and c.method == method]
            series = [read_curve(c.run_dir, methods[method]) for c in group]
            series = [s for s in series if len(s[0])]
            if not series:
                continue
            steps, mean, std = summarize_curves(series)
            curves.append(Curve(env, method, methods[method].curve_metric, steps.tolist(),
                                mean.tolist(), std.tolist(), len(series)))
    cell_records = []
    for c in cells:
        o = outcomes.get(c.key)
        cell_records.append({"env": c.env, "method": c.method, "seed": c.seed,
                             "status": "not run" if o is None else o.status,
                             "seconds": None if o is None else o.seconds,
                             "run_dir": str(c.run_dir), "fingerprint": c.fingerprint,
                             "error": None if o is None else o.error})
    status_counts = {s: sum(r["status"] == s for r in cell_records)
                     for s in ("done", "skipped", "failed", "not run")}
    compute = sum(r["seconds"] or 0.0 for r in cell_records if r["status"] in ("done", "skipped"))
    markers = [RunDir(c.run_dir).done_marker(DONE_STAGE) for c in finished]
    table = build_table_json([c.key for c in cells], per_cell, protocol=sweep.protocol,
                             commit=cells_value(markers, "commit", git_commit()),
                             machine=cells_value(markers, "machine", machine_spec()))
    depths = depth_summaries(table)
    efficiency = sample_efficiency(cells, {c.key for c in finished}, methods)
    figures = plot_learning_curves(curves, sweep.root / "learning_curves")
    if depths:
        figures += plot_depth_sweep(list(depths.values()), sweep.root / DEPTH_FIGURE)
    report = {
        "name": sweep.name, "sweep": sweep.to_dict(), "wall_time_s": wall_seconds,
        "cell_seconds_total": compute, "counts": status_counts, "cells": cell_records,
        "table": [r.to_dict() for r in rows], "curves": [asdict(c) for c in curves],
        "figures": [p.name for p in figures],
        "depth_sweep": [asdict(d) for d in depths.values()],
        "sample_efficiency": [e.to_dict() for e in efficiency],
    }
    write_json(sweep.root / "results.json", report)
    write_table_json(sweep.root / TABLE_JSON, table)
    write_text(sweep.root / "results.md", _report_markdown(sweep, rows, table, depths,
                                                           efficiency, cell_records,
                                                           status_counts, wall_seconds,
                                                           compute))
    return report


def _report_markdown(sweep: SweepConfig, rows: Sequence[TableRow], table: Mapping[str, Any],
                     depths: Mapping[str, DepthSummary], efficiency: Sequence[Efficiency],
                     cells: Sequence[dict],
                     counts: Mapping[str, int], wall: float, compute: float) -> str:
    lines = [f"# Sweep `{sweep.name}`", "",
             f"Environments: {', '.join(dict.fromkeys(c['env'] for c in cells))}; methods: "
             f"{', '.join(sweep.methods)}; seeds: {', '.join(map(str, sweep.seeds))}; "
             f"budget: {sweep.budget}; backend: {sweep.backend}.", "",
             f"Cells: {counts['done']} ran, {counts['skipped']} already finished, "
             f"{counts['failed']} failed, {counts['not run']} not run. Wall time of this sweep "
             f"invocation: {wall:.1f} s; cell time of all finished cells: {compute:.1f} s.", ""]
    smallest = {task: d.text() for task, d in depths.items()}
    lines.append(table_markdown(rows, expected_seeds=len(sweep.seeds), smallest=smallest)
                 if rows else "No finished cells yet.\n")
    lines += ["![learning curves](learning_curves.png)", ""]
    if efficiency:
        lines += [efficiency_markdown(efficiency)]
    if depths:
        lines += ["How small the explanation can be: the paper's DC+D at each depth of the "
                  "depth sweep, on the same roll-outs and start states as the table (mean over "
                  "seeds; `dc+d-depth<d>` below).", "",
                  f"![ACS vs leaves]({DEPTH_FIGURE}.png)", ""]
    lines += [
              f"## Per-seed table (`{TABLE_JSON}`)", "", table_json_markdown(table)]
    failed = [c for c in cells if c["status"] == "failed"]
    if failed:
        lines += ["## Failed cells", "", "Rerun the sweep to retry them; each run directory has "
                  f"`{FAILED_MARKER}` (with the traceback) and `{CELL_LOG}`.", ""]
        lines += [f"- {c['env']} / {c['method']} / seed {c['seed']}: {c['error']}"
                  for c in failed]
        lines.append("")
    return "\n".join(lines)
