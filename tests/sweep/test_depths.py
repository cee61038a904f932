"""The depth sweep across a sweep (mean over seeds, the smallest tree within 5%, the figure) and
n/a rows in the aggregated tables, on hand-made numbers and a fake-method sweep."""

from __future__ import annotations

import json
from dataclasses import dataclass

import pytest

from skilltree.config import Config
from skilltree.evaluate import PolicyResult
from skilltree.io import write_json
from skilltree.runs import RunDir
from skilltree.sweep import (
    TABLE_JSON,
    MethodSpec,
    SweepConfig,
    aggregate_table,
    build_table_json,
    read_table_json,
    run_sweep,
    table_json_markdown,
    table_markdown,
    write_table_json,
)
from skilltree.sweep.curves import plot_depth_sweep
from skilltree.sweep.depths import depth_summaries
from skilltree.sweep.table_json import policy_key

REASON = "0 of 8 roll-outs completed more than 2 subtasks"
SOFT = {0: 3.0, 1: 3.6, 2: 2.4}
DEPTHS = {  # depth -> seed -> (ACS, leaves); seed 2 has no depth-3 tree
    1: {0: (1.0, 2), 1: (1.2, 2), 2: (1.0, 2)},
    2: {0: (3.0, 4), 1: (3.2, 3), 2: (3.0, 4)},
    3: {0: (3.2, 7), 1: (3.4, 8), 2: (None, None)},
}
"""Over seeds 0 and 1 (the ones with every depth): SkillTree 3.30, so 95% is 3.135; depth 2
averages 3.10 (short), depth 3 3.30: the smallest within 5% is depth 3. Counting seed 2 as
well would make it depth 2 (3.067 against 95% of 3.0)."""


def _row(name: str, acs: float, leaves: int | None) -> dict:
    return PolicyResult(name, acs, 0.5, leaves, {"a": 1.0}, 50.0, 10).to_dict()


def _cell(seed: int) -> dict:
    rows = [_row("SkillTree", SOFT[seed], 16)]
    rows.append(_row("SkillTree DC+D", SOFT[seed] - 0.1, 50) if seed != 2
                else PolicyResult.not_available("SkillTree DC+D", REASON).to_dict())
    rows.append(_row("SkillTree DC+D (ours: best criterion, threshold fallback)", 2.0, 40))
    depth_rows = []
    for d, by_seed in DEPTHS.items():
        acs, leaves = by_seed[seed]
        depth_rows.append({"name": f"SkillTree DC+D depth {d}", "depth": d, "leaves": leaves,
                           "acs_mean": acs, "acs_std": 0.1, "fidelity": 0.5, "episodes": 10,
                           "unavailable": None if acs is not None else REASON})
    return {"rows": rows, "depth_sweep": {"rows": depth_rows}}


def _table() -> dict:
    planned = [("env-x", "skilltree", s) for s in SOFT]
    results = [("env-x", "skilltree", s, _cell(s)) for s in SOFT]
    return build_table_json(planned, results, protocol="p", commit="c", machine="m")


def test_depth_rows_and_our_rows_get_their_own_methods_and_na_is_null():
    t = _table()["tasks"]["env-x"]
    assert list(t) == ["skilltree", "dc+d", "dc+d-best", "dc+d-depth1", "dc+d-depth2",
                       "dc+d-depth3"]
    assert t["dc+d"]["acs"] == [pytest.approx(2.9), pytest.approx(3.5), None]  # n/a on seed 2
    assert t["dc+d-depth3"] == {"seeds": [0, 1, 2], "acs": [3.2, 3.4, None],
                                "leaves": [7.0, 8.0, None]}
    assert [policy_key(n) for n in ("SkillTree D (ours: best criterion)",
                                    "SkillTree DC+D (ours: best criterion, threshold fallback)",
                                    "SkillTree DC+D depth 4", "SkillTree DC+D+DAgger",
                                    "SkillTree D (ours: gini criterion)",
                                    "SkillTree DC+D (ours: entropy criterion, threshold fallback)")
            ] == ["d-best", "dc+d-best", "dc+d-depth4", "dc+d-dagger", "d-gini", "dc+d-entropy"]


def test_the_smallest_tree_within_5_percent_uses_the_seeds_that_have_every_depth():
    (s,) = depth_summaries(_table()).values()
    assert s.seeds == [0, 1] and s.depths == [1, 2, 3]
    assert s.acs == pytest.approx([1.1, 3.1, 3.3]) and s.leaves == [2.0, 3.5, 7.5]
    assert s.reference_acs == pytest.approx(3.3) and s.smallest == 3
    assert s.text() == "depth 3 (7.5 leaves, ACS 3.30; skilltree 3.30, 2 seeds)"
    # With seed 2's depth-3 tree present, all three seeds count and depth 2 is within 5%.
    table = _table()
    table["tasks"]["env-x"]["dc+d-depth3"]["acs"][2] = 3.0
    (s3,) = depth_summaries(table).values()
    assert s3.seeds == [0, 1, 2] and s3.smallest == 2
    # No seed with every depth: said, not guessed.
    for entry in table["tasks"]["env-x"].values():
        if entry is not table["tasks"]["env-x"]["skilltree"]:
            entry["acs"] = [None, None, None]
    (none,) = depth_summaries(table).values()
    assert none.smallest is None and none.text().startswith("n/a (no seed has")
    assert depth_summaries({"tasks": {"e": {"skilltree": {"seeds": [0], "acs": [1.0],
                                                         "leaves": None}}}}) == {}


def test_table_json_round_trips_into_the_markdown_with_the_new_rows_and_column(tmp_path):
    path = tmp_path / TABLE_JSON
    write_table_json(path, _table())
    md = table_json_markdown(read_table_json(path))
    assert md == table_json_markdown(_table())
    head = next(line for line in md.splitlines() if line.startswith("| Method"))
    assert head.endswith("| Seeds | Smallest tree within 5% of `skilltree` |")
    assert ("| `dc+d` | 3.20 ± 0.30 | 2.90, 3.50, missing | 50 | 2 of 3 | depth 3 (7.5 leaves, "
            "ACS 3.30; skilltree 3.30, 2 seeds) |") in md
    assert "| `dc+d-best` | 2.00 ± 0.00 | 2.00, 2.00, 2.00 | 40 | 3 |  |" in md
    assert "| `dc+d-depth3` | 3.30 ± 0.10 | 3.20, 3.40, missing | 7.5 | 2 of 3 |  |" in md


def test_aggregated_table_keeps_na_rows_and_puts_the_column_beside_the_papers_dcd():
    results = [("env-x", "skilltree", s, _cell(s)) for s in SOFT]
    na = PolicyResult.not_available("SkillTree D", "too few").to_dict()
    results.append(("env-x", "skilltree", 3, {"rows": [_row("SkillTree", 1.0, 16), na]}))
    rows = {r.policy: r for r in aggregate_table(results)}
    dcd = rows["SkillTree DC+D"]
    assert dcd.seeds == (0, 1) and dcd.not_available == {2: REASON}
    assert dcd.acs_mean == pytest.approx(3.2)
    only_na = rows["SkillTree D"]
    assert only_na.acs_mean is None and only_na.seeds == () and only_na.not_available == {
        3: "too few"}
    smallest = {"env-x": "depth 3 (...)"}
    md = table_markdown(list(rows.values()), expected_seeds=4, smallest=smallest)
    lines = md.splitlines()
    head = next(line for line in lines if line.startswith("| Method"))
    assert "| Leaves | Seeds | Smallest tree within 5% of SkillTree | a |" in head
    # Pooled std over both seeds' episodes: sqrt(0.5^2 + 0.3^2) = 0.58.
    assert ("| skilltree | SkillTree DC+D | 3.20 ± 0.30 | 2.90, 3.50, n/a | 0.58 | 50 | 2 of 4 | "
            "depth 3 (...) | 1.00 | n/a |") in lines
    assert ("| skilltree | SkillTree D | n/a (too few) | n/a | - | - | 0 of 4 |  | - | n/a |"
            in lines)
    assert f"n/a: SkillTree DC+D seed 2 ({REASON})." in lines
    assert "Smallest tree" not in table_markdown(list(rows.values()))  # no depth sweep given


def test_the_depth_figure_is_written(tmp_path):
    written = plot_depth_sweep(list(depth_summaries(_table()).values()), tmp_path / "f")
    assert [p.name for p in written] == ["f.png", "f.svg"]
    assert all(p.stat().st_size > 1000 for p in written)


@dataclass(frozen=True)
class DepthCells:
    """Writes `_cell(seed)` as the cell's results.json."""

    def __call__(self, cfg: Config) -> None:
        write_json(RunDir(cfg.run_dir_path).create().file("results.json"), _cell(cfg.seed))


def test_a_sweep_writes_the_depth_rows_the_column_and_the_figure(tmp_path):
    sweep = SweepConfig(name="s", envs=("minikitchen-mkbl",), methods=("skilltree",),
                        seeds=(0, 1, 2), budget="tiny", runs_root=tmp_path / "runs", workers=1,
                        progress=False)
    report = run_sweep(sweep, {"skilltree": MethodSpec(run=DepthCells(), suffix="")})
    root = tmp_path / "runs" / "s"
    table = read_table_json(root / TABLE_JSON)
    assert {"dc+d-depth1", "dc+d-depth2", "dc+d-depth3"} <= set(table["tasks"]["minikitchen-mkbl"])
    assert report["figures"] == ["learning_curves.png", "learning_curves.svg",
                                 "acs_vs_leaves.png", "acs_vs_leaves.svg"]
    assert (root / "acs_vs_leaves.png").exists()
    (summary,) = report["depth_sweep"]
    assert summary["smallest"] == 3 and summary["seeds"] == [0, 1]
    md = (root / "results.md").read_text()
    assert "![ACS vs leaves](acs_vs_leaves.png)" in md
    assert "| skilltree | SkillTree DC+D | 3.20 ± 0.30 | 2.90, 3.50, n/a |" in md
    assert md.count("depth 3 (7.5 leaves, ACS 3.30; skilltree 3.30, 2 seeds)") == 2
    assert json.loads((root / "results.json").read_text())["depth_sweep"][0]["smallest"] == 3
