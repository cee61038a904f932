"""table.json: built from per-cell results (missing seeds null, never 0), checked, round-tripped
through disk into the markdown table the sweep writes, and written by a real (fake-method) sweep.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

import pytest

from skilltree.config import Config
from skilltree.errors import ArtifactError
from skilltree.evaluate import PolicyResult
from skilltree.io import write_json
from skilltree.runs import RunDir
from skilltree.sweep import (
    TABLE_JSON,
    MethodSpec,
    SweepConfig,
    build_table_json,
    read_table_json,
    run_sweep,
    table_json_markdown,
    write_table_json,
)
from skilltree.sweep.table_json import check_table_json, git_commit, machine_spec, policy_key


def _row(name: str, acs: float, leaves: int | None) -> dict:
    return PolicyResult(name, acs, 0.5, leaves, {"a": 1.0}, 50.0, 10).to_dict()


def _table() -> dict:
    """skilltree seeds 0-2 planned, seed 2 never finished, DC+D missing from seed 1; spirl one
    seed; cart planned but never finished."""
    planned = [("env-x", m, s) for m in ("skilltree", "spirl", "cart") for s in (0, 1, 2)]
    results = [
        ("env-x", "skilltree", 0, {"rows": [_row("SkillTree", 2.0, 16),
                                            _row("SkillTree DC+D", 3.0, 60)]}),
        ("env-x", "skilltree", 1, {"rows": [_row("SkillTree", 3.5, 16)]}),
        ("env-x", "spirl", 0, {"rows": [_row("SPiRL", 1.25, None)]}),
    ]
    return build_table_json(planned, results, protocol="test", commit="abc", machine="m")


def test_missing_cells_and_rows_are_null_not_zero():
    tasks = _table()["tasks"]
    assert list(tasks) == ["env-x"]
    t = tasks["env-x"]
    assert list(t) == ["skilltree", "dc+d", "spirl", "cart"]
    assert t["skilltree"] == {"seeds": [0, 1, 2], "acs": [2.0, 3.5, None],
                              "leaves": [16.0, 16.0, None]}
    assert t["dc+d"] == {"seeds": [0, 1, 2], "acs": [3.0, None, None],
                         "leaves": [60.0, None, None]}
    assert t["spirl"] == {"seeds": [0, 1, 2], "acs": [1.25, None, None], "leaves": None}
    assert t["cart"] == {"seeds": [0, 1, 2], "acs": [None, None, None], "leaves": None}

    md = table_json_markdown(_table())
    assert "| `skilltree` | 2.75 ± 0.75 | 2.00, 3.50, missing | 16 | 2 of 3 |" in md
    assert "| `dc+d` | 3.00 ± 0.00 | 3.00, missing, missing | 60 | 1 of 3 |" in md
    assert "| `spirl` | 1.25 ± 0.00 | 1.25, missing, missing | - | 1 of 3 |" in md
    assert "| `cart` | missing | missing, missing, missing | - | 0 of 3 |" in md
    assert "0.00, " not in md  # nothing missing is shown as a zero


def test_round_trip_through_disk_gives_the_same_markdown(tmp_path):
    table = _table()
    path = tmp_path / "table.json"
    write_table_json(path, table)
    back = read_table_json(path)
    assert back == table
    assert table_json_markdown(back) == table_json_markdown(table)


def test_policy_keys_and_colliding_rows():
    assert [policy_key(n) for n in ("SkillTree", "SkillTree DC+D", "SkillTree D",
                                    "SkillTree DC+D+DAgger", "SkillTree (hard)", "VQ-SPiRL",
                                    "SPiRL", "CART", "BC+SAC")] == [
        "skilltree", "dc+d", "d", "dc+d-dagger", "skilltree-hard", "vq-spirl", "spirl", "cart",
        "bc-sac"]
    assert policy_key("My Policy (v2)") == "my-policy-v2"
    # Two methods reporting the same policy name: both rows kept, qualified by method.
    table = build_table_json(
        [("e", "a", 0), ("e", "b", 0)],
        [("e", "a", 0, {"rows": [_row("Fake", 1.0, 8)]}),
         ("e", "b", 0, {"rows": [_row("Fake", 2.0, 8)]})],
        protocol="p", commit="c", machine="m")
    assert {k: v["acs"] for k, v in table["tasks"]["e"].items()} == {"a/fake": [1.0],
                                                                     "b/fake": [2.0]}


@pytest.mark.parametrize("mutate, field", [
    (lambda t: t.pop("commit"), "commit"),
    (lambda t: t["tasks"]["env-x"]["skilltree"]["acs"].pop(), "tasks.env-x.skilltree.acs"),
    (lambda t: t["tasks"]["env-x"]["dc+d"].update(leaves=[1, "x", None]),
     "tasks.env-x.dc+d.leaves"),
    (lambda t: t["tasks"]["env-x"]["spirl"].update(seeds=[0.5, 1, 2]),
     "tasks.env-x.spirl.seeds"),
])
def test_malformed_tables_are_refused_naming_the_field(tmp_path, mutate, field):
    table = _table()
    mutate(table)
    with pytest.raises(ArtifactError, match=re.escape(field)):
        check_table_json(table, "t.json")
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(table))
    with pytest.raises(ArtifactError, match=re.escape(f"{path}: {field}")):
        read_table_json(path)


def test_machine_spec_and_commit(tmp_path):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nmodel name\t: Intel(R) Xeon(R)   CPU @ 2.20GHz\n"
                       "processor\t: 1\nmodel name\t: Intel(R) Xeon(R)   CPU @ 2.20GHz\n")
    spec = machine_spec(cpuinfo)
    assert re.fullmatch(r"\d+-core Intel\(R\) Xeon\(R\) CPU @ 2\.20GHz, .+", spec)
    assert machine_spec(tmp_path / "absent").split(", ")[0].endswith("-core unknown CPU")
    assert git_commit(tmp_path) == "unknown"  # not a git checkout
    assert re.fullmatch(r"[0-9a-f]{40}|unknown", git_commit())


@dataclass(frozen=True)
class TwoRows:
    """Writes 'SkillTree' (ACS seed + 0.25, 16 leaves) and, except for `no_dcd_seed`, 'SkillTree
    DC+D' (ACS seed + 0.5, 30 + seed leaves); `fail_seed` raises."""

    fail_seed: int
    no_dcd_seed: int

    def __call__(self, cfg: Config) -> None:
        if cfg.seed == self.fail_seed:
            raise ValueError("diverged")
        rows = [_row("SkillTree", cfg.seed + 0.25, 16)]
        if cfg.seed != self.no_dcd_seed:
            rows.append(_row("SkillTree DC+D", cfg.seed + 0.5, 30 + cfg.seed))
        write_json(RunDir(cfg.run_dir_path).create().file("results.json"), {"rows": rows})


def test_sweep_writes_table_json_from_its_cells(tmp_path):
    methods = {"skilltree": MethodSpec(run=TwoRows(fail_seed=1, no_dcd_seed=2), suffix="")}
    sweep = SweepConfig(name="s", envs=("minikitchen-mkbl",), methods=("skilltree",),
                        seeds=(0, 1, 2), budget="tiny", runs_root=tmp_path / "runs", workers=1,
                        progress=False, protocol="smoke")
    run_sweep(sweep, methods)
    root = tmp_path / "runs" / "s"
    table = read_table_json(root / TABLE_JSON)
    assert table["protocol"] == "smoke" and "-core " in table["machine"]
    entry = table["tasks"]["minikitchen-mkbl"]
    # Per-seed values are exactly the cells' results.json rows; the failed seed is null.
    for key, policy in (("skilltree", "SkillTree"), ("dc+d", "SkillTree DC+D")):
        want = []
        for seed in (0, 1, 2):
            path = root / "minikitchen-mkbl" / f"seed{seed}" / "results.json"
            rows = json.loads(path.read_text())["rows"] if path.exists() else []
            want.append(next((r["acs_mean"] for r in rows if r["name"] == policy), None))
        assert entry[key]["acs"] == want
    assert entry["skilltree"]["acs"] == [0.25, None, 2.25]
    assert entry["dc+d"] == {"seeds": [0, 1, 2], "acs": [0.5, None, None],
                             "leaves": [30.0, None, None]}
    md = (root / "results.md").read_text()
    assert table_json_markdown(table) in md
    assert "| `dc+d` | 0.50 ± 0.00 | 0.50, missing, missing | 30 | 1 of 3 |" in md
