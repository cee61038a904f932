"""Sample efficiency from learning curves, against hand-computed steps."""

from __future__ import annotations

from skilltree.runs import MetricsLogger, RunDir
from skilltree.sweep import MethodSpec, SweepConfig, plan_cells
from skilltree.sweep.efficiency import (
    Efficiency,
    efficiency_markdown,
    sample_efficiency,
    steps_to_reach,
)


def test_steps_to_reach_is_the_first_step_in_step_order() -> None:
    assert steps_to_reach([0, 25_000, 50_000, 75_000], [0.0, 2.9, 3.0, 3.5], 3.0) == 50_000
    assert steps_to_reach([50_000, 0, 25_000], [3.2, 0.0, 3.1], 3.0) == 25_000  # unsorted
    assert steps_to_reach([0, 25_000], [1.0, 2.99], 3.0) is None
    assert steps_to_reach([], [], 3.0) is None


def test_efficiency_counts_seeds_that_never_reach_it() -> None:
    row = Efficiency("e", "m", 3.0, [0, 1, 2], [50_000, None, 100_000])
    assert (row.reached, row.mean_reached) == (2, 75_000.0)
    assert row.text() == "75k (2 of 3 seeds; 1 not reached)"
    assert Efficiency("e", "m", 3.0, [0], [None]).text() == "not reached (0 of 1 seeds)"
    md = efficiency_markdown([row])
    assert "| e | m | 75k (2 of 3 seeds; 1 not reached) |" in md


def test_sample_efficiency_reads_each_cells_validation_curve(tmp_path) -> None:
    spec = MethodSpec(run=print, curve_metric="eval/acs_mean", curve_stage="train")
    sweep = SweepConfig(name="s", methods=("m",), seeds=(0, 1), budget="tiny",
                        runs_root=tmp_path, progress=False)
    cells = plan_cells(sweep, {"m": spec})
    curves = {0: [(0, 0.0), (25_000, 3.0), (50_000, 2.0)], 1: [(0, 0.0), (25_000, 1.0)]}
    for cell in cells:
        with MetricsLogger(RunDir(cell.run_dir).create(), "train", tensorboard=False) as log:
            for step, acs in curves[cell.seed]:
                log.log(step, {"acs_mean": acs}, prefix="eval/")
    rows = sample_efficiency(cells, {c.key for c in cells}, {"m": spec})
    assert [(r.method, r.seeds, r.steps) for r in rows] == [("m", [0, 1], [25_000, None])]
    only_first = sample_efficiency(cells, {cells[0].key}, {"m": spec}, threshold=0.5)
    assert only_first[0].steps == [25_000]
