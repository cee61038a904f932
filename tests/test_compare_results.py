"""`benchmarks/compare_results.py`: the row-by-row behaviour check across commits."""

from __future__ import annotations

import json

from tests.benchmark_scripts import load_benchmark

compare_results = load_benchmark("compare_results")


def row(name: str, acs: float, leaves: int | None = None) -> dict:
    return {"name": name, "acs_mean": acs, "leaves": leaves}


def test_rows_are_matched_by_name_and_compared_exactly(tmp_path, capsys):
    old = {"rows": [row("SkillTree", 3.5), row("D", 3.9, 56)], "seed": 0}
    same_plus = {"rows": [row("D", 3.9, 56), row("SkillTree", 3.5), row("D (ours)", 3.9, 56)],
                 "seed": 0, "depth_sweep": {}}
    assert compare_results.compare(old, same_plus) == [
        "added in NEW: row 'D (ours)'", "added in NEW: key 'depth_sweep'"]
    changed = {"rows": [row("SkillTree", 3.5), row("D", 3.71, 57)], "seed": 1}
    assert compare_results.compare(old, changed) == [
        "changed: row 'D': acs_mean 3.9 -> 3.71, leaves 56 -> 57", "changed: key 'seed'"]
    paths = []
    for name, data in (("old", old), ("plus", same_plus), ("changed", changed)):
        paths.append(tmp_path / f"{name}.json")
        paths[-1].write_text(json.dumps(data))
    assert compare_results.main([str(paths[0]), str(paths[1])]) == 0
    assert "2 of 2 rows of OLD identical in NEW" in capsys.readouterr().out
    assert compare_results.main([str(paths[0]), str(paths[2])]) == 1
    assert "1 of 2 rows of OLD identical in NEW" in capsys.readouterr().out
    missing = {"rows": [row("SkillTree", 3.5)], "seed": 0}
    assert compare_results.compare(old, missing) == ["missing in NEW: row 'D'"]
