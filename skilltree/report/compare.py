"""A report comparing several runs (e.g. a sweep's cells): their ACS rows side by side, their
learning curves overlaid, one group per (environment, task).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from html import escape
from pathlib import Path

from skilltree.errors import SkillTreeError
from skilltree.io import write_text
from skilltree.report.html import acs_cell, acs_value, legend, page, relative_link
from skilltree.report.run_data import RunData, load_run
from skilltree.report.run_report import REPORT_NAME
from skilltree.report.svg import LINE_COLORS, Series, line_chart


def run_labels(paths: Sequence[Path]) -> list[str]:
    """Short unique names: each run's path below the runs' common folder."""
    resolved = [p.resolve() for p in paths]
    if len(resolved) == 1:
        return [resolved[0].name]
    common = Path(os.path.commonpath(resolved))
    return [p.relative_to(common).as_posix() or p.name for p in resolved]


def _groups(runs: Sequence[RunData]) -> list[tuple[str, list[str], list[int]]]:
    """(env, tasks, indices of the runs) for each distinct environment and task, in run order."""
    groups: dict[tuple[str, tuple[str, ...]], list[int]] = {}
    for i, run in enumerate(runs):
        groups.setdefault((run.env, tuple(run.tasks)), []).append(i)
    return [(env, list(tasks), idx) for (env, tasks), idx in groups.items()]


def _run_link(run: RunData, label: str, out_path: Path) -> str:
    report = run.path / REPORT_NAME
    target = report if report.exists() else run.path
    return f'<a href="{escape(relative_link(target, out_path))}">{escape(label)}</a>'


def _side_by_side(runs: Sequence[RunData], idx: Sequence[int], tasks: Sequence[str],
                  out_path: Path) -> str:
    labels = dict(zip(idx, run_labels([runs[i].path for i in idx]), strict=True))
    names: list[str] = []
    for i in idx:
        names += [str(r["name"]) for r in runs[i].results["rows"] if str(r["name"]) not in names]
    out = ['<div class="scroll"><table class="compare"><thead><tr><th class="text">Policy</th>']
    out += [f'<th class="text" data-run="{escape(labels[i])}">'
            f"{_run_link(runs[i], labels[i], out_path)}</th>" for i in idx]
    out.append("</tr></thead><tbody>")
    scale = max(len(tasks), 1)
    for name in names:
        cells = []
        best = max((acs_value(r) for i in idx for r in runs[i].results["rows"]
                    if str(r["name"]) == name), default=0.0)
        for i in idx:
            row = next((r for r in runs[i].results["rows"] if str(r["name"]) == name), None)
            if row is None:
                cells.append('<td class="empty">—</td>')
                continue
            cell = acs_cell(row, scale)
            if best > 0 and acs_value(row) == best and len(idx) > 1:
                cell = cell.replace('class="acs"', 'class="acs best-cell"', 1)
            cells.append(cell)
        out.append(f'<tr data-row="{escape(name)}"><th scope="row">{escape(name)}</th>'
                   + "".join(cells) + "</tr>")
    out.append("</tbody></table></div>")
    return "".join(out)


def _overlaid_curves(runs: Sequence[RunData], idx: Sequence[int], tasks: Sequence[str]
                     ) -> str:
    lines, metrics = [], set()
    labels = dict(zip(idx, run_labels([runs[i].path for i in idx]), strict=True))
    for j, i in enumerate(idx):
        curve = runs[i].primary_curve()
        if curve is None:
            continue
        metric, steps, values = curve
        metrics.add(metric)
        lines.append(Series(labels[i], steps, values, LINE_COLORS[j % len(LINE_COLORS)]))
    if not lines:
        return '<p class="note">No run of this group logged an evaluation curve.</p>'
    return (line_chart(lines, "environment steps", "evaluation ACS", y_max=len(tasks) or None,
                       width=900, height=340)
            + legend(lines) + f'<p class="note">Per run: {escape(", ".join(sorted(metrics)))} '
            "from its metrics.csv (SkillTree: the soft tree with skills sampled; baselines: "
            "their policy).</p>")


def write_comparison(run_dirs: Sequence[str | os.PathLike[str]],
                     out_path: str | os.PathLike[str]) -> Path:
    """Write one page comparing finished runs: an index of the runs, then per environment and
    task a table of every run's ACS rows side by side and their learning curves overlaid.

    Every run needs its results.json; a run directory without one raises `SkillTreeError`.
    """
    if not run_dirs:
        raise SkillTreeError("write_comparison: no run directories given")
    out = Path(out_path)
    runs = [load_run(p) for p in run_dirs]
    for run in runs:
        if run.results is None or not isinstance(run.results.get("rows"), list):
            raise SkillTreeError(f"{run.path / 'results.json'}: not found or has no 'rows'; run "
                                 "`skilltree evaluate` (or the baseline) first")
    labels = run_labels([r.path for r in runs])
    index = ['<div class="scroll"><table><thead><tr><th class="text">Run</th><th class="text">'
             'Method</th><th class="text">Environment</th><th>Seed</th><th>Best ACS</th>'
             "</tr></thead><tbody>"]
    for run, label in zip(runs, labels, strict=True):
        best = max(run.results["rows"], key=acs_value, default=None)
        best_cell = (acs_cell(best, max(len(run.tasks), 1)).replace(
            "</span></td>", f" ({escape(str(best['name']))})</span></td>")
            if best is not None else "<td>-</td>")
        index.append(f'<tr><th scope="row">{_run_link(run, label, out)}</th><td class="text">'
                     f'{escape(run.method)}</td><td class="text">{escape(run.env)}</td>'
                     f'<td>{escape(str(run.results.get("seed", "")))}</td>{best_cell}</tr>')
    index.append("</tbody></table></div>")
    blocks = [("runs", f"{len(runs)} runs", "".join(index))]
    for g, (env, tasks, idx) in enumerate(_groups(runs)):
        task = " → ".join(tasks)
        body = (f'<p class="note">Task: {escape(task)}. ACS mean ± std over each run\'s '
                "evaluation episodes; the best run of each row is marked.</p>"
                + _side_by_side(runs, idx, tasks, out)
                + "<h3>Learning curves</h3>" + _overlaid_curves(runs, idx, tasks))
        blocks.append((f"group-{g}", f"{env}", body))
    header = (f"<h1>Comparison of {len(runs)} runs</h1><div class=\"meta\">"
              + " · ".join(f"<b>{escape(env)}</b> {len(idx)} run{'s' if len(idx) != 1 else ''}"
                           for env, _, idx in _groups(runs)) + "</div>")
    write_text(out, page(f"SkillTree comparison of {len(runs)} runs", header, blocks))
    return out
