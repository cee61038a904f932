"""`benchmarks/kl_curves.py`: the KL-to-prior and alpha read back from a run's files."""

from __future__ import annotations

import json
from pathlib import Path

from tests.benchmark_scripts import load_benchmark

kl_curves = load_benchmark("kl_curves")


def fake_run(root: Path) -> Path:
    root.mkdir()
    rows = ["stage,step,name,value,wall_time"]
    for step, kl, alpha in ((2000, 0.1, 0.09), (48000, 0.5, 0.05), (52000, 0.7, 0.04),
                            (101000, 1.4, 0.02)):
        rows += [f"train,{step},charts/kl,{kl},0", f"train,{step},charts/alpha,{alpha},0",
                 f"pretrain,{step},charts/kl,9.9,0"]  # another stage's scalar of the same name
    (root / "metrics.csv").write_text("\n".join(rows) + "\n")
    (root / "config.json").write_text(json.dumps(
        {"train": {"policy_lr": 3e-3, "router_lr": None, "alpha_init": 0.1, "delta": 1.5}}))
    (root / "results.json").write_text(json.dumps({"rows": [
        {"name": "Prior (reference)", "acs_mean": 0.9, "success": {}},
        {"name": "SkillTree", "acs_mean": 3.0, "success": {"light switch": 0.0}}]}))
    return root


def test_values_are_the_logged_points_nearest_to_each_step(tmp_path) -> None:
    c = kl_curves.run_curves(str(fake_run(tmp_path / "run")), [50_000, 100_000])
    assert c["kl"] == {"50000": 0.5, "100000": 1.4}  # 48k is nearer to 50k than 52k is
    assert c["alpha"] == {"50000": 0.05, "100000": 0.02}
    assert c["policy"] == {"name": "SkillTree", "acs": 3.0, "success": {"light switch": 0.0}}
    row = kl_curves.markdown([c], [50_000, 100_000]).splitlines()[2]
    assert row.endswith("| 0.003 | 0.1 | 1.5 | SkillTree 3.00 | 0.50 / 1.40 | 0.050 / 0.020 |")


def test_a_run_with_nothing_logged_shows_dashes(tmp_path) -> None:
    run = fake_run(tmp_path / "run")
    (run / "metrics.csv").write_text("stage,step,name,value,wall_time\n")
    c = kl_curves.run_curves(str(run), [50_000])
    assert c["kl"] == {"50000": None}
    assert kl_curves.markdown([c], [50_000]).splitlines()[2].endswith("| - | - |")
