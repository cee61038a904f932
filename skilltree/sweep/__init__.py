"""Multi-seed sweeps: methods x seeds x environments, the paper's Table 1 and learning curves.

A sweep plans one *cell* per (environment, method, seed), each with its own run directory, and
runs the cells in parallel: on a local process pool by default (one single-threaded worker per
core), or as Ray tasks (``backend="ray"``, a local Ray instance or ``ray_address``). SkillTree
and the built-in baselines share one run per (environment, seed), as `skilltree run` and
`skilltree baseline` do: SkillTree's cell is ``<runs_root>/<sweep name>/<env>/seed<k>`` and each
baseline's is beside it, ``seed<k>-<method>``, so VQ-SPiRL reuses SkillTree's skills and CART
imitates the SPiRL cell's agent instead of training their own; such a cell waits until the cell
it reuses has finished (`MethodSpec.needs`). Other registered methods run in
``<env>/<method>/seed<k>``. It is resumable at the cell level: a cell whose
``sweep.done.json`` marker holds the fingerprint of the same configuration and whose
``results.json`` exists is not run again, and the pipeline's own stage markers and checkpoints
resume a cell that was interrupted half-way. A cell that raises (or whose worker dies) is recorded
in ``sweep.failed.json`` and in the report; the sweep carries on with the others.

At the sweep root it writes ``results.json`` (every cell's status and seconds, the aggregated
table, the learning curves, the wall time), ``table.json`` (per task and method, the per-seed
ACS and leaves, in the one schema of `table_json`), ``results.md`` (Table 1 per environment:
ACS mean +- std over seeds, the pooled std over all episodes, leaves; and the table.json table)
and ``learning_curves.png`` / ``.svg`` (evaluation ACS against environment steps, mean +- std
over seeds, one line per method).

A *method* is a function ``run(cfg: Config) -> None`` that fills its cell's run directory
(``cfg.run_dir_path`` plus the method's `MethodSpec.suffix`) with a
``results.json`` in the pipeline's format (``rows`` of ``PolicyResult.to_dict()``) and logs its
evaluation ACS to ``metrics.csv``. SkillTree is ``pipeline.run_all``; the baselines call
``skilltree.baselines.runner.run_baseline``; `register_method` adds others.

Modules, in the order a sweep uses them: `config`, `methods`, `plan`, `worker`, `backends`,
`table`, `table_json`, `curves`, `report`, `run`; `search` runs one sweep per point of a
hyperparameter grid and ranks them on validation start states.
"""

from skilltree.sweep.backends import run_local, run_ray
from skilltree.sweep.config import SweepConfig
from skilltree.sweep.curves import Curve, plot_learning_curves, read_curve, summarize_curves
from skilltree.sweep.methods import METHODS, MethodSpec, prepare_dataset, register_method
from skilltree.sweep.plan import (
    Cell,
    CellOutcome,
    cell_fingerprint,
    is_cell_done,
    next_ready,
    parse_overrides,
    plan_cells,
    with_threads,
)
from skilltree.sweep.report import TABLE_JSON, write_report
from skilltree.sweep.run import run_sweep
from skilltree.sweep.search import parse_grid, run_search
from skilltree.sweep.table import TableRow, aggregate_table, table_markdown
from skilltree.sweep.table_json import (
    build_table_json,
    policy_key,
    read_table_json,
    table_json_markdown,
    write_table_json,
)
from skilltree.sweep.worker import execute_cell

__all__ = [
    "parse_grid",
    "run_search",
    "METHODS",
    "TABLE_JSON",
    "Cell",
    "CellOutcome",
    "Curve",
    "MethodSpec",
    "SweepConfig",
    "TableRow",
    "aggregate_table",
    "build_table_json",
    "cell_fingerprint",
    "execute_cell",
    "is_cell_done",
    "next_ready",
    "parse_overrides",
    "plan_cells",
    "plot_learning_curves",
    "policy_key",
    "prepare_dataset",
    "read_curve",
    "read_table_json",
    "register_method",
    "run_local",
    "run_ray",
    "run_sweep",
    "summarize_curves",
    "table_json_markdown",
    "table_markdown",
    "with_threads",
    "write_report",
    "write_table_json",
]
