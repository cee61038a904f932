"""Sweeps: cell planning, resuming (finished cells are not rerun), failures that are recorded and
not fatal, Table 1 aggregation against hand-computed numbers, learning curves, and Ray.

The methods here are fast fakes that write the same files a real method does (results.json rows
of `PolicyResult.to_dict()`, a metrics.csv through `MetricsLogger`) and count their own runs in
their run directory, since they run in worker processes.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from skilltree.config import Config
from skilltree.errors import SkillTreeError
from skilltree.evaluate import PolicyResult
from skilltree.io import write_json
from skilltree.runs import MetricsLogger, RunDir
from skilltree.sweep import (
    METHODS,
    MethodSpec,
    SweepConfig,
    aggregate_table,
    cell_fingerprint,
    parse_overrides,
    plan_cells,
    run_sweep,
    summarize_curves,
    table_markdown,
)
from skilltree.sweep.plan import next_ready
from skilltree.sweep.table_json import cells_value, git_commit, machine_spec

CURVE_STEPS = (0, 1000, 2000)


@dataclass(frozen=True)
class FakeMethod:
    """ACS = offset + seed; eval/acs_mean = offset + seed + step / 1000 at CURVE_STEPS."""

    offset: float
    fail_seed: int | None = None
    crash_seed: int | None = None

    def __call__(self, cfg: Config) -> None:
        run_dir = RunDir(cfg.run_dir_path).create()
        with run_dir.file("calls.txt").open("a") as fh:
            fh.write(f"{os.getpid()} {int(cfg.resume)}\n")
        if cfg.seed == self.fail_seed:
            raise ValueError(f"seed {cfg.seed} diverged")
        if cfg.seed == self.crash_seed:
            os._exit(3)  # a worker that dies without a Python exception
        print("fake method output goes to sweep.log")
        with MetricsLogger(run_dir, "rl", tensorboard=False) as log:
            for step in CURVE_STEPS:
                log.log(step, {"acs_mean": self.offset + cfg.seed + step / 1000}, prefix="eval/")
        acs = self.offset + cfg.seed
        row = PolicyResult(name="Fake", acs_mean=acs, acs_std=0.5, leaves=8,
                           success={"a": 1.0, "b": acs / 10}, length_mean=100.0,
                           episodes=cfg.evaluate.episodes)
        write_json(run_dir.file("results.json"), {"rows": [row.to_dict()], "tasks": ["a", "b"]})


def fake_methods(**kw) -> dict[str, MethodSpec]:
    return {"fake-a": MethodSpec(run=FakeMethod(1.0, **kw)),
            "fake-b": MethodSpec(run=FakeMethod(2.0, **kw))}


def calls(root: Path) -> dict[str, int]:
    """Runs of each cell so far, keyed env/method/seed."""
    return {str(p.parent.relative_to(root)): len(p.read_text().splitlines())
            for p in sorted(root.rglob("calls.txt"))}


def attempts(run_dir: Path) -> list[tuple[int, bool]]:
    """(worker pid, resume flag) of each run of one cell."""
    return [(int(p), r == "1") for p, r in
            (line.split() for line in (run_dir / "calls.txt").read_text().splitlines())]


def sweep_config(tmp_path: Path, **kw) -> SweepConfig:
    base = dict(name="s", envs=("minikitchen-mkbl",), methods=("fake-a", "fake-b"), seeds=(0, 1),
                budget="tiny", runs_root=tmp_path / "runs", workers=2, progress=False,
                overrides=("evaluate.episodes=4",))
    base.update(kw)
    return SweepConfig(**base)


# -- planning -----------------------------------------------------------------------------------
def test_plan_cells_layout_overrides_and_errors(tmp_path):
    sweep = sweep_config(tmp_path, envs=("minikitchen", "minikitchen-mlsh"), seeds=(3, 7),
                         overrides=("evaluate.episodes=5", "train.delta=2.5"))
    cells = plan_cells(sweep, fake_methods())
    assert len(cells) == 2 * 2 * 2
    first = cells[0]
    assert first.run_dir == tmp_path / "runs" / "s" / "minikitchen-mkbl" / "fake-a" / "seed3"
    assert cells[-1].run_dir == tmp_path / "runs" / "s" / "minikitchen-mlsh" / "fake-b" / "seed7"
    assert [c.seed for c in cells[:2]] == [3, 7] and first.config.seed == 3
    assert first.config.evaluate.episodes == 5 and first.config.train.delta == 2.5
    assert first.config.budget == "tiny" and first.config.progress is False
    # Same config elsewhere -> same fingerprint; another method or override -> another one.
    moved = plan_cells(sweep_config(tmp_path / "elsewhere", envs=("minikitchen",), seeds=(3,),
                                    overrides=sweep.overrides), fake_methods())[0]
    assert moved.fingerprint == first.fingerprint
    assert cells[2].fingerprint != first.fingerprint  # fake-b
    assert cell_fingerprint("fake-a", first.config) == first.fingerprint
    other = plan_cells(sweep_config(tmp_path, seeds=(3,), overrides=("evaluate.episodes=6",)),
                       fake_methods())[0]
    assert other.fingerprint != first.fingerprint

    assert parse_overrides(["a.b=2", "a.c=x", "d=[1, 2]"]) == {"a": {"b": 2, "c": "x"},
                                                                 "d": [1, 2]}
    with pytest.raises(SkillTreeError, match="unknown method 'nope'"):
        plan_cells(sweep_config(tmp_path, methods=("nope",)), fake_methods())
    with pytest.raises(SkillTreeError, match="may not set seed"):
        plan_cells(sweep_config(tmp_path, overrides=("seed=3",)), fake_methods())
    with pytest.raises(SkillTreeError, match="unknown field 'deltaa'"):
        plan_cells(sweep_config(tmp_path, overrides=("train.deltaa=1",)), fake_methods())
    with pytest.raises(SkillTreeError, match="pretrain.decoder_features: 'kettel_x' matches none"):
        plan_cells(sweep_config(tmp_path, overrides=('pretrain.decoder_features=["kettel_x"]',)),
                   fake_methods())
    # every cell's configuration is checked before any cell runs: the test states are reserved
    with pytest.raises(SkillTreeError, match=r"minikitchen-mkbl/fake-a/seed3: invalid .*"
                                             r"evaluate.split=test is reserved"):
        plan_cells(sweep_config(tmp_path, seeds=(3,), overrides=("evaluate.split=test",)),
                   fake_methods())
    assert len(plan_cells(sweep_config(tmp_path, seeds=(100,), overrides=(
        "evaluate.split=test",)), fake_methods())) == 2
    assert {"skilltree", "spirl", "vq-spirl", "bc-sac", "cart"} <= set(METHODS)


def test_method_seeds_give_one_method_a_subset_of_the_seeds(tmp_path):
    sweep = sweep_config(tmp_path, seeds=(100, 101, 102, 103), method_seeds=("fake-b=102,100",),
                         overrides=("evaluate.split=test",))
    cells = plan_cells(sweep, fake_methods())
    assert [(c.method, c.seed) for c in cells] == [
        ("fake-a", 100), ("fake-a", 101), ("fake-a", 102), ("fake-a", 103),
        ("fake-b", 100), ("fake-b", 102)]
    for bad, why in ((("fake-b=100,104",), r"seeds \[104\] are not in --seeds"),
                     (("nope=100",), "'nope' is not among the sweep's methods"),
                     (("fake-b",), "expected METHOD=SEED"),
                     (("fake-b=1x",), "expected METHOD=SEED"),
                     (("fake-b=100", "fake-b=101"), "given twice")):
        with pytest.raises(SkillTreeError, match=why):
            plan_cells(sweep_config(tmp_path, seeds=(100, 101, 102, 103), method_seeds=bad,
                                    overrides=("evaluate.split=test",)), fake_methods())


def test_needs_hold_for_a_method_in_its_own_folder(tmp_path):
    # fake-a runs in <env>/fake-a/seed<k> (suffix None), fake-b beside the SkillTree runs: the
    # dependency is by sweep, env, method and seed, not by folder
    methods = {"fake-a": MethodSpec(run=FakeMethod(1.0)),
               "fake-b": MethodSpec(run=FakeMethod(2.0), suffix="-b", needs=("fake-a",))}
    queue = plan_cells(sweep_config(tmp_path, seeds=(0, 1)), methods)
    first = next_ready(queue, [])
    assert (first.method, first.seed) == ("fake-a", 0)
    second = next_ready(queue, [first])
    assert (second.method, second.seed) == ("fake-a", 1)
    assert next_ready(queue, [first, second]) is None  # both fake-b cells wait


def test_a_sweep_over_a_custom_task_shares_stage_1_across_the_sweep(tmp_path):
    sweep = sweep_config(tmp_path, envs=("minikitchen",), seeds=(0,),
                         tasks=("kettle", "light switch"))
    cells = plan_cells(sweep, fake_methods())
    assert {c.env for c in cells} == {"minikitchen-kettle+light_switch"}
    assert cells[0].run_dir.parent.parent.name == "minikitchen-kettle+light_switch"
    assert all(c.config.preset.tasks == ("kettle", "light switch") for c in cells)
    assert all(c.config.skill_cache == sweep.root for c in cells)
    plain = plan_cells(sweep_config(tmp_path, seeds=(0,)), fake_methods())[0]
    assert plain.env == "minikitchen-mkbl" and plain.config.preset.tasks[0] == "microwave"
    with pytest.raises(SkillTreeError, match="same preset twice"):  # one task, one family
        plan_cells(sweep_config(tmp_path, envs=("minikitchen", "minikitchen-mlsh"),
                                tasks=("kettle", "light switch", "microwave")), fake_methods())


def test_baseline_fingerprints_ignore_the_sections_they_never_read(tmp_path):
    # A change to SkillTree's distillation must not restart an interrupted baseline cell (and
    # lose its RL checkpoints); a change to a section the baseline reads must.
    def fingerprints(*overrides):
        sweep = sweep_config(tmp_path, methods=("skilltree", "bc-sac", "vq-spirl"), seeds=(0,),
                             overrides=overrides)
        return {c.method: c.fingerprint for c in plan_cells(sweep)}

    base = fingerprints()
    distill = fingerprints("distill.dagger_rounds=0", "explain.episodes_per_skill=3")
    train = fingerprints("train.delta=2.5")
    assert distill["skilltree"] != base["skilltree"]
    assert distill["bc-sac"] == base["bc-sac"]
    assert distill["vq-spirl"] != base["vq-spirl"]  # it distils its own policy with `distill`
    explain = fingerprints("explain.episodes_per_skill=3")
    assert explain["vq-spirl"] == base["vq-spirl"] and explain["bc-sac"] == base["bc-sac"]
    assert train["bc-sac"] != base["bc-sac"] and train["skilltree"] != base["skilltree"]


# -- running, resuming, failing -------------------------------------------------------------------
@dataclass(frozen=True)
class ReusingMethod:
    """Writes results like FakeMethod; with `reads`, first checks that the run it reuses (the
    same run directory with that suffix) has finished, as VQ-SPiRL and CART need."""

    reads: str | None = None
    delay: float = 0.0

    def __call__(self, cfg: Config) -> None:
        import time

        time.sleep(self.delay)
        base = cfg.run_dir_path
        if self.reads is not None:
            source = base.with_name(base.name + self.reads) / "results.json"
            if not source.exists():
                raise RuntimeError(f"{source} is not there yet")
        mine = base.with_name(base.name + ("-late" if self.reads is not None else ""))
        FakeMethod(1.0)(replace_run_dir(cfg, mine))


def replace_run_dir(cfg: Config, path: Path) -> Config:
    from dataclasses import replace

    return replace(cfg, runs_root=path.parent, run_name=path.name)


def test_shared_run_layout_threads_and_dependencies(tmp_path):
    methods = {"early": MethodSpec(run=ReusingMethod(delay=1.0), suffix=""),
               "late": MethodSpec(run=ReusingMethod(reads=""), suffix="-late",
                                  needs=("early", "absent"))}
    sweep = sweep_config(tmp_path, methods=("late", "early"), seeds=(0, 1), threads_per_cell=3)
    cells = plan_cells(sweep, methods)
    folder = tmp_path / "runs" / "s" / "minikitchen-mkbl"
    assert [c.run_dir for c in cells] == [folder / "seed0-late", folder / "seed1-late",
                                          folder / "seed0", folder / "seed1"]
    assert cells[0].needs == ("early",) and cells[2].needs == ()  # absent from the sweep
    cfg = cells[0].config
    assert cfg.pretrain.num_threads == cfg.train.num_threads == cfg.baselines.num_threads == 3
    # "late" is listed first and both workers are free, yet it waits for "early" of its seed.
    report = run_sweep(sweep, methods)
    assert report["counts"]["done"] == 4, report["cells"]
    assert (folder / "seed1-late" / "results.json").exists()
    assert plan_cells(sweep_config(tmp_path, methods=("late",)), methods)[0].needs == ()


def test_sweep_runs_each_cell_once_and_skips_finished_cells(tmp_path):
    prepared = []
    methods = fake_methods()
    methods["fake-a"] = MethodSpec(run=methods["fake-a"].run, prepare=prepared.append)
    root = tmp_path / "runs" / "s" / "minikitchen-mkbl"
    report = run_sweep(sweep_config(tmp_path), methods)
    assert report["counts"] == {"done": 4, "skipped": 0, "failed": 0, "not run": 0}
    assert calls(root) == {"fake-a/seed0": 1, "fake-a/seed1": 1, "fake-b/seed0": 1,
                           "fake-b/seed1": 1}
    assert len(prepared) == 1  # once per dataset, in the driver, not once per cell
    # Each cell ran in a worker process (not the test's) and its output went to its sweep.log.
    pids = {pid for p in root.rglob("calls.txt") for pid, _ in attempts(p.parent)}
    assert os.getpid() not in pids
    assert "fake method output" in (root / "fake-a" / "seed0" / "sweep.log").read_text()
    # Each cell records the commit it ran at, and the table reports the cells' commit.
    commit = json.loads((root / "fake-a" / "seed0" / "sweep.done.json").read_text())["commit"]
    marker = json.loads((root / "fake-a" / "seed0" / "sweep.done.json").read_text())
    assert commit == git_commit() and marker["machine"] == machine_spec()
    table = json.loads((tmp_path / "runs" / "s" / "table.json").read_text())
    assert (table["commit"], table["machine"]) == (commit, marker["machine"])

    again = run_sweep(sweep_config(tmp_path), methods)
    assert again["counts"] == {"done": 0, "skipped": 4, "failed": 0, "not run": 0}
    assert all(n == 1 for n in calls(root).values())
    assert len(prepared) == 1
    assert again["table"] == report["table"]  # skipped cells still enter the table

    # One more seed: only its two cells run.
    more = run_sweep(sweep_config(tmp_path, seeds=(0, 1, 2)), methods)
    assert more["counts"]["done"] == 2 and more["counts"]["skipped"] == 4
    assert calls(root)["fake-a/seed2"] == 1 and calls(root)["fake-a/seed0"] == 1
    # A changed configuration invalidates the finished cells.
    changed = run_sweep(sweep_config(tmp_path, overrides=("evaluate.episodes=6",)), methods)
    assert changed["counts"]["done"] == 4
    assert calls(root)["fake-a/seed0"] == 2 and calls(root)["fake-a/seed2"] == 1
    # ... and is not resumed from checkpoints made under the old configuration.
    assert [r for _, r in attempts(root / "fake-a" / "seed0")] == [False, False]


def test_failed_cells_are_recorded_not_fatal_and_retried(tmp_path):
    methods = {"fake-a": MethodSpec(run=FakeMethod(1.0, fail_seed=1, crash_seed=2))}
    sweep = sweep_config(tmp_path, methods=("fake-a",), seeds=(0, 1, 2, 3), workers=1)
    report = run_sweep(sweep, methods)
    status = {c["seed"]: (c["status"], c["error"]) for c in report["cells"]}
    assert status[0] == ("done", None) and status[3] == ("done", None)
    assert status[1] == ("failed", "ValueError: seed 1 diverged")
    assert status[2][0] == "failed" and "worker process died" in status[2][1]
    cell1 = tmp_path / "runs" / "s" / "minikitchen-mkbl" / "fake-a" / "seed1"
    marker = json.loads((cell1 / "sweep.failed.json").read_text())
    assert "Traceback" in marker["traceback"] and "diverged" in marker["traceback"]
    md = (tmp_path / "runs" / "s" / "results.md").read_text()
    assert "## Failed cells" in md and "seed 1: ValueError: seed 1 diverged" in md
    (row,) = report["table"]
    assert row["seeds"] == [0, 3] and row["acs_mean"] == pytest.approx(2.5)  # (1 + 4) / 2
    assert "| 2 of 4 |" in md

    # A rerun retries only the failed cells (and they fail the same way again).
    again = run_sweep(sweep, methods)
    assert again["counts"] == {"done": 0, "skipped": 2, "failed": 2, "not run": 0}
    counts = calls(tmp_path / "runs" / "s" / "minikitchen-mkbl" / "fake-a")
    assert counts == {"seed0": 1, "seed1": 2, "seed2": 2, "seed3": 1}
    # The retry resumes (same configuration as the failed attempt); the first attempt did not.
    assert [r for _, r in attempts(cell1)] == [False, True]


# -- aggregation --------------------------------------------------------------------------------
def _row(name, mean, std, episodes, leaves, success):
    return PolicyResult(name, mean, std, leaves, success, 50.0, episodes).to_dict()


def test_aggregate_table_matches_hand_computed_means_and_stds():
    # Episode ACS per seed: seed 0: five 1s, five 3s (mean 2, std 1); seed 1: five 2s, five 4s
    # (mean 3, std 1); seed 2: ten 4s (mean 4, std 0). DC+D exists for seeds 0 and 1 only.
    episodes = {0: [1] * 5 + [3] * 5, 1: [2] * 5 + [4] * 5, 2: [4] * 10}
    results = []
    for seed, acs in episodes.items():
        acs = np.array(acs, dtype=float)
        rows = [_row("SkillTree", acs.mean(), acs.std(), 10, 16, {"a": 0.5 + 0.1 * seed})]
        if seed < 2:
            rows.append(_row("SkillTree DC+D", 3.0 - seed, 0.0, 10, 60 + 4 * seed, {"a": 1.0}))
        results.append(("env-x", "skilltree", seed, {"rows": rows}))
    results.append(("env-x", "spirl", 0, {"rows": [_row("SPiRL", 1.0, 0.0, 10, None, {})]}))

    table = aggregate_table(results)
    assert [(r.method, r.policy) for r in table] == [
        ("skilltree", "SkillTree"), ("skilltree", "SkillTree DC+D"), ("spirl", "SPiRL")]
    st, dcd, spirl = table
    # Mean over seeds (2 + 3 + 4) / 3 = 3; population std over seeds sqrt(((-1)^2+0+1^2)/3).
    assert st.seeds == (0, 1, 2) and st.episodes == 30
    assert st.acs_mean == pytest.approx(3.0)
    assert st.acs_std_seeds == pytest.approx(np.sqrt(2 / 3))
    # Pooled over all 30 episodes: sum (x - 3)^2 = 5*4 + 5*0 + 5*1 + 5*1 + 10*1 = 40 -> 40/30.
    assert st.acs_std_episodes == pytest.approx(np.sqrt(40 / 30))
    assert st.acs_std_episodes == pytest.approx(np.concatenate(list(episodes.values())).std())
    assert st.leaves == 16 and st.success == {"a": pytest.approx(0.6)}
    assert dcd.seeds == (0, 1) and dcd.acs_mean == pytest.approx(2.5)
    assert dcd.acs_std_seeds == pytest.approx(0.5) and dcd.acs_std_episodes == pytest.approx(0.5)
    assert dcd.leaves == pytest.approx(62.0)
    assert spirl.leaves is None and spirl.acs_std_seeds == 0.0

    md = table_markdown(table, expected_seeds=3)
    assert st.acs_per_seed == pytest.approx((2.0, 3.0, 4.0))
    assert dcd.acs_per_seed == pytest.approx((3.0, 2.0))
    assert "| skilltree | SkillTree | 3.00 ± 0.82 | 2.00, 3.00, 4.00 | 1.15 | 16 | 3 | 0.60 |" in md
    assert ("| skilltree | SkillTree DC+D | 2.50 ± 0.50 | 3.00, 2.00 | 0.50 | 62 | 2 of 3 | 1.00 |"
            in md)
    assert "| spirl | SPiRL | 1.00 ± 0.00 | 1.00 | 0.00 | - | 1 of 3 | - |" in md


def test_summarize_curves_interpolates_onto_the_shared_step_range():
    a = ([0, 100, 200], [0.0, 1.0, 2.0])
    b = ([0, 200], [2.0, 4.0])
    c = ([150, 50], [1.0, 1.0])  # unsorted on purpose
    steps, mean, std = summarize_curves([a, b, c])
    # Overlap [50, 150]; grid = union of steps inside it. a: .5, 1, 1.5; b: 2.5, 3, 3.5; c: 1.
    assert steps.tolist() == [50, 100, 150]
    assert mean == pytest.approx([4 / 3, 5 / 3, 2.0])
    assert std == pytest.approx([np.std([0.5, 2.5, 1]), np.std([1, 3, 1]), np.std([1.5, 3.5, 1])])
    # Disjoint ranges: the whole union, each seed held at its end values outside its range:
    # step 0: (1 + 5) / 2; 10: (2 + 5) / 2; 20: (2 + 5) / 2; 30: (2 + 7) / 2.
    s2, m2, _ = summarize_curves([([0, 10], [1.0, 2.0]), ([20, 30], [5.0, 7.0])])
    assert s2.tolist() == [0, 10, 20, 30] and m2 == pytest.approx([3.0, 3.5, 3.5, 4.5])


def test_sweep_writes_table_curves_and_figure(tmp_path):
    report = run_sweep(sweep_config(tmp_path, seeds=(0, 1, 2)), fake_methods())
    root = tmp_path / "runs" / "s"
    # Table: fake-a ACS per seed 1, 2, 3 -> 2 +- sqrt(2/3); fake-b 2, 3, 4 -> 3 +- same.
    by_method = {r["method"]: r for r in report["table"]}
    assert by_method["fake-a"]["acs_mean"] == pytest.approx(2.0)
    assert by_method["fake-b"]["acs_mean"] == pytest.approx(3.0)
    assert by_method["fake-a"]["acs_std_seeds"] == pytest.approx(np.sqrt(2 / 3))
    assert by_method["fake-a"]["acs_std_episodes"] == pytest.approx(np.sqrt(0.25 + 2 / 3))
    # Curves: fake-a at step s = mean over seeds of (1 + seed + s/1000) = 2 + s/1000.
    curves = {c["method"]: c for c in report["curves"]}
    assert curves["fake-a"]["steps"] == list(CURVE_STEPS)
    assert curves["fake-a"]["mean"] == pytest.approx([2.0, 3.0, 4.0])
    assert curves["fake-b"]["mean"] == pytest.approx([3.0, 4.0, 5.0])
    assert curves["fake-a"]["std"] == pytest.approx([np.sqrt(2 / 3)] * 3)
    # Sample efficiency: the first step at which 1 + seed + s/1000 (fake-a) reaches 3.0.
    eff = {e["method"]: e for e in report["sample_efficiency"]}
    assert eff["fake-a"]["steps"] == [2000, 1000, 0] and eff["fake-b"]["steps"] == [1000, 0, 0]
    png, svg = root / "learning_curves.png", root / "learning_curves.svg"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert "<svg" in svg.read_text()
    on_disk = json.loads((root / "results.json").read_text())
    assert on_disk["wall_time_s"] > 0 and on_disk["figures"] == ["learning_curves.png",
                                                                  "learning_curves.svg"]
    md = (root / "results.md").read_text()
    assert "### minikitchen-mkbl" in md and "| fake-b | Fake | 3.00 ± 0.82 |" in md
    assert "Wall time of this sweep invocation" in md
    assert "| minikitchen-mkbl | fake-a | 1k (3 of 3 seeds) |" in md

    # aggregate_only runs nothing and leaves the cells not yet run out of the table.
    only = run_sweep(sweep_config(tmp_path, seeds=(0, 1, 2, 3), aggregate_only=True),
                     fake_methods())
    assert only["counts"] == {"done": 0, "skipped": 6, "failed": 0, "not run": 2}
    assert not (root / "minikitchen-mkbl" / "fake-a" / "seed3").exists()


# -- Ray ----------------------------------------------------------------------------------------
def test_ray_backend_runs_cells_in_dependency_order(tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")  # no network here; skip its reporting
    # Ray workers import functions by module name; this test module is not importable there.
    ray.cloudpickle.register_pickle_by_value(sys.modules[FakeMethod.__module__])
    methods = fake_methods() | {
        "early": MethodSpec(run=ReusingMethod(delay=1.0), suffix=""),
        "late": MethodSpec(run=ReusingMethod(reads=""), suffix="-late", needs=("early",))}
    try:  # "late" cells fail unless Ray starts them after "early" of their seed has finished
        sweep = sweep_config(tmp_path, methods=("fake-a", "late", "early"), backend="ray",
                             workers=2)
        report = run_sweep(sweep, methods)
    finally:
        ray.cloudpickle.unregister_pickle_by_value(sys.modules[FakeMethod.__module__])
    assert report["counts"] == {"done": 6, "skipped": 0, "failed": 0, "not run": 0}
    root = tmp_path / "runs" / "s" / "minikitchen-mkbl" / "fake-a"
    assert calls(root) == {"seed0": 1, "seed1": 1}
    pids = {pid for p in root.rglob("calls.txt") for pid, _ in attempts(p.parent)}
    assert os.getpid() not in pids
    (row,) = [r for r in report["table"] if r["method"] == "fake-a"]
    assert row["acs_mean"] == pytest.approx(1.5) and row["seeds"] == [0, 1]
    assert not ray.is_initialized()  # the sweep shut down the instance it started


# -- the real pipeline --------------------------------------------------------------------------
@pytest.mark.slow
def test_skilltree_tiny_sweep_end_to_end(tmp_path, monkeypatch):
    """Two seeds of the whole SkillTree pipeline at the tiny budget (~2 min on 2 cores)."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    sweep = SweepConfig(name="e2e", methods=("skilltree",), seeds=(0, 1), budget="tiny",
                        runs_root=tmp_path / "runs", workers=2, progress=False)
    report = run_sweep(sweep)
    assert report["counts"]["done"] == 2, report["cells"]
    policies = [r["policy"] for r in report["table"]]
    assert {"SkillTree", "SkillTree D", "SkillTree DC+D"} <= set(policies)
    # Every row accounts for both seeds: evaluated, or n/a with its reason (the tiny policy
    # completes no subtask, so no roll-out passes the paper's DC+D threshold).
    assert all(sorted([*r["seeds"], *r["not_available"]]) == [0, 1] for r in report["table"])
    (curve,) = report["curves"]
    assert curve["metric"] == "eval_soft/acs_mean" and curve["seeds"] == 2 and curve["steps"]
    again = run_sweep(sweep)
    assert again["counts"]["skipped"] == 2 and again["table"] == report["table"]


SMALLER = ("pretrain.num_skills=4", "pretrain.prior_depth=2", "train.total_env_steps=800",
           "distill.episodes=4", "distill.dagger_episodes=2", "explain.label_windows=100",
           "explain.max_path_states=1")
"""The tiny budget cut further: what a cell reads from another does not depend on sizes."""


def test_tiny_sweep_with_baselines_reuses_the_runs_it_shares(tmp_path, monkeypatch):
    """SkillTree and the four baselines in one (env, seed) run, as `skilltree baseline` lays
    them out: VQ-SPiRL reads SkillTree's skills and CART the SPiRL cell's agent (no own copy)."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    sweep = SweepConfig(name="bl", methods=("cart", "vq-spirl", "skilltree", "spirl", "bc-sac"),
                        seeds=(0,), budget="tiny", runs_root=tmp_path / "runs", workers=2,
                        progress=False, overrides=SMALLER)
    report = run_sweep(sweep)
    assert report["counts"]["done"] == 5, report["cells"]
    run = tmp_path / "runs" / "bl" / "minikitchen-mkbl"
    assert sorted(p.name for p in run.iterdir()) == [
        "seed0", "seed0-bc-sac", "seed0-cart", "seed0-spirl", "seed0-vq-spirl"]
    vq = json.loads((run / "seed0-vq-spirl" / "train.json").read_text())
    assert vq["skills_from"] == str(run / "seed0")
    assert not (run / "seed0-vq-spirl" / "checkpoints" / "skill_model.safetensors").exists()
    cart = json.loads((run / "seed0-cart" / "cart.json").read_text())
    assert cart["teacher_run_dir"] == str(run / "seed0-spirl")
    methods = {r["method"] for r in report["table"]}
    assert methods == {"skilltree", "spirl", "vq-spirl", "bc-sac", "cart"}


def test_cells_value_names_each_commit_the_finished_cells_ran_at(tmp_path):
    def marker(name, **fields):
        path = tmp_path / f"{name}.done.json"
        path.write_text(json.dumps({"stage": "sweep", **fields}))
        return path

    a1, a2 = marker("a1", commit="a" * 40), marker("a2", commit="a" * 40)
    assert cells_value([a1, a2], "commit", "now") == "a" * 40
    old, b = marker("old"), marker("b", commit="b" * 40)
    assert cells_value([a1, a2, b, old], "commit", "now") == (
        f"{'a' * 40} (2 cells), {'b' * 40} (1 cell), unrecorded (1 cell)")
    assert cells_value([], "commit", "now") == "now"


def test_aggregate_table_averages_out_of_order_over_the_seeds_that_recorded_it():
    def row(seed, early):
        return PolicyResult("SkillTree", 1.0, 0.0, 16, {"a": 1.0, "b": 0.0}, 50.0, 10,
                            out_of_order=early).to_dict()

    results = [("env-x", "skilltree", 0, {"rows": [row(0, {"a": 0.0, "b": 1.0})]}),
               ("env-x", "skilltree", 1, {"rows": [row(1, {"a": 0.0, "b": 0.5})]}),
               ("env-x", "skilltree", 2, {"rows": [row(2, {})]}),  # written before the field
               ("env-x", "spirl", 0, {"rows": [_row("SPiRL", 1.0, 0.0, 10, None, {})]})]
    st, spirl = aggregate_table(results)
    assert st.out_of_order == {"a": 0.0, "b": pytest.approx(0.75)}
    assert spirl.out_of_order is None
    md = table_markdown([st, spirl])
    assert "| 1.00 | 0.00 | b 0.75 |" in md
    assert md.splitlines()[5].endswith("| n/a |")  # SPiRL's row


def test_out_of_order_cell_hides_rates_that_round_to_zero():
    row = PolicyResult("SkillTree", 1.0, 0.0, 16, {"a": 1.0}, 50.0, 10,
                       out_of_order={"a": 0.004, "b": 0.006}).to_dict()
    (st,) = aggregate_table([("env-x", "skilltree", 0, {"rows": [row]})])
    assert table_markdown([st]).splitlines()[4].endswith("| b 0.01 |")
