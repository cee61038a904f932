"""The hyperparameter search: grid parsing, each method's own section, ranking on validation."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from skilltree.config import Config
from skilltree.errors import SkillTreeError
from skilltree.evaluate import PolicyResult
from skilltree.io import read_json, write_json
from skilltree.runs import RunDir
from skilltree.sweep import MethodSpec, SweepConfig, parse_grid, run_search
from skilltree.sweep.search import trial_overrides


def test_parse_grid_is_the_product_in_order_and_checks_names() -> None:
    trials = parse_grid(["policy_lr=3e-4,1e-3,3e-3", "alpha_init=0.1,1"])
    assert len(trials) == 6
    assert trials[0] == {"policy_lr": 3e-4, "alpha_init": 0.1}
    assert trials[1] == {"policy_lr": 3e-4, "alpha_init": 1}
    assert trials[-1] == {"policy_lr": 3e-3, "alpha_init": 1}
    with pytest.raises(SkillTreeError, match="'router_lr' is not a SAC setting"):
        parse_grid(["router_lr=1e-3"])
    with pytest.raises(SkillTreeError, match="expected NAME=V1,V2"):
        parse_grid(["policy_lr"])
    with pytest.raises(SkillTreeError, match="given twice"):
        parse_grid(["policy_lr=1", "policy_lr=2"])
    with pytest.raises(SkillTreeError, match="not a number or JSON"):
        parse_grid(["policy_lr=1e-3,fast"])


def test_each_method_gets_the_trial_in_its_own_section() -> None:
    out = trial_overrides({"policy_lr": 1e-3}, ("skilltree", "spirl", "vq-spirl", "bc-sac",
                                                "cart"))
    assert out == ("train.policy_lr=0.001", "train.router_lr=0.001",
                   "baselines.spirl.sac.policy_lr=0.001",
                   "baselines.vq_spirl.sac.policy_lr=0.001",
                   "baselines.bc_sac.sac.policy_lr=0.001")
    with pytest.raises(SkillTreeError, match="no known SAC section"):
        trial_overrides({"policy_lr": 1e-3}, ("mystery",))


@dataclass(frozen=True)
class ScoredByLearningRate:
    """Validation score peaks at policy_lr 1e-3 (its own section), +0.1 per seed; the TEST
    ACS in results.json peaks elsewhere, so a search that peeked at it would pick 3e-3."""

    def __call__(self, cfg: Config) -> None:
        run_dir = RunDir(cfg.run_dir_path).create()
        lr = cfg.train.policy_lr
        val = {1e-3: 3.0, 3e-4: 2.0, 3e-3: 1.0}[lr]
        val += 0.1 * cfg.seed + (0.5 if cfg.train.alpha_init == 1.0 else 0.0)
        write_json(run_dir.file("train.json"), {"eval": {"soft": {"acs_mean": val},
                                                         "hard": {"acs_mean": val - 1.0}}})
        test_acs = 4.0 if lr == 3e-3 else 0.0
        row = PolicyResult(name="Fake", acs_mean=test_acs, acs_std=0.0, leaves=8,
                           success={"a": 1.0}, length_mean=1.0, episodes=1)
        write_json(run_dir.file("results.json"), {"rows": [row.to_dict()], "tasks": ["a"]})


def test_search_ranks_trials_on_validation_per_method_and_resumes(tmp_path) -> None:
    methods = {"skilltree": MethodSpec(run=ScoredByLearningRate(), suffix="")}
    sweep = SweepConfig(name="search", methods=("skilltree",), seeds=(0, 1), budget="tiny",
                        runs_root=tmp_path, workers=1, progress=False,
                        grid=("policy_lr=3e-4,1e-3,3e-3", "alpha_init=0.1,1.0"))
    result = run_search(sweep, methods)
    rows = result["tasks"]["minikitchen-mkbl"]["skilltree"]
    assert [r["settings"] for r in rows][:2] == [{"policy_lr": 3e-4, "alpha_init": 0.1},
                                                 {"policy_lr": 3e-4, "alpha_init": 1.0}]
    # mean over seeds 0 and 1 of the mean over modes: (val - 0.5) + 0.05
    assert [r["mean"] for r in rows] == pytest.approx([1.55, 2.05, 2.55, 3.05, 0.55, 1.05])
    assert [r["best"] for r in rows] == [False, False, False, True, False, False]
    assert rows[3]["seeds"] == [0, 1]
    assert read_json(tmp_path / "search" / "search.json") == result
    assert read_json(tmp_path / "search" / "best-minikitchen-mkbl.json") == {
        "train": {"policy_lr": 1e-3, "alpha_init": 1.0, "router_lr": 1e-3}}
    md = (tmp_path / "search" / "search.md").read_text()
    assert "| skilltree | 1.55 | 2.05 | 2.55 | **3.05** | 0.55 | 1.05 |" in md
    # every trial is an ordinary resumable sweep: nothing reruns
    trial = tmp_path / "search" / "trial3" / "minikitchen-mkbl" / "seed1"
    stamp = (trial / "train.json").stat().st_mtime_ns
    assert run_search(sweep, methods) == result
    assert (trial / "train.json").stat().st_mtime_ns == stamp


@dataclass(frozen=True)
class FailsAtTheLargestRate(ScoredByLearningRate):
    """ScoredByLearningRate, except that the policy_lr 3e-3 cell fails."""

    def __call__(self, cfg: Config) -> None:
        if cfg.train.policy_lr == 3e-3:
            raise RuntimeError("diverged")
        super().__call__(cfg)


def test_an_unfinished_search_picks_no_best_and_writes_no_override_file(tmp_path) -> None:
    sweep = SweepConfig(name="search", methods=("skilltree",), seeds=(0,), budget="tiny",
                        runs_root=tmp_path, workers=1, progress=False,
                        grid=("policy_lr=3e-4,1e-3,3e-3",))
    best_file = tmp_path / "search" / "best-minikitchen-mkbl.json"
    rows = run_search(sweep, {"skilltree": MethodSpec(run=FailsAtTheLargestRate(), suffix="")}
                      )["tasks"]["minikitchen-mkbl"]["skilltree"]
    assert [r["mean"] for r in rows] == [1.5, 2.5, None]  # mean of soft (val) and hard (val - 1)
    assert not any(r["best"] for r in rows) and not best_file.exists()
    md = (tmp_path / "search" / "search.md").read_text()
    assert "| skilltree | 1.50 | 2.50 | n/a |" in md  # nothing bold
    # the failed trial reruns and finishes: now the search has a best and its override file
    rows = run_search(sweep, {"skilltree": MethodSpec(run=ScoredByLearningRate(), suffix="")}
                      )["tasks"]["minikitchen-mkbl"]["skilltree"]
    assert [r["best"] for r in rows] == [False, True, False]
    assert read_json(best_file) == {"train": {"policy_lr": 1e-3, "router_lr": 1e-3}}


@dataclass(frozen=True)
class Staged:
    """A fake cell that records when it started and ended in the `events` folder. Trial 0's
    VQ-SPiRL cell waits (up to 20 s) for trial 1's SkillTree cell to start: it can only see it
    if both trials' cells share one pool."""

    events: str
    suffix: str = ""

    def __call__(self, cfg: Config) -> None:
        import time
        from pathlib import Path

        path = cfg.run_dir_path
        run_dir = RunDir(path.with_name(path.name + self.suffix)).create()
        trial, name = run_dir.path.parent.parent.name, run_dir.path.name
        events = Path(self.events)
        (events / f"{trial}-{name}.start").write_text(str(time.time()))
        (events / f"{trial}-{name}.reuse").write_text(str(cfg.skill_cache))
        if trial == "trial0" and name.endswith("-vq-spirl"):
            deadline = time.time() + 20.0
            while not (events / "trial1-seed0.start").exists() and time.time() < deadline:
                time.sleep(0.05)
        write_json(run_dir.file("train.json"), {"eval": {"soft": {"acs_mean": 1.0}}})
        row = PolicyResult(name="Fake", acs_mean=1.0, acs_std=0.0, leaves=8,
                           success={"a": 1.0}, length_mean=1.0, episodes=1)
        write_json(run_dir.file("results.json"), {"rows": [row.to_dict()], "tasks": ["a"]})
        (events / f"{trial}-{name}.end").write_text(str(time.time()))


def test_a_searchs_trials_share_one_pool_and_reuse_but_needs_stay_within_a_trial(tmp_path) -> None:
    events = tmp_path / "events"
    events.mkdir()
    methods = {"skilltree": MethodSpec(run=Staged(str(events)), suffix=""),
               "vq-spirl": MethodSpec(run=Staged(str(events), "-vq-spirl"), suffix="-vq-spirl",
                                      needs=("skilltree",))}
    sweep = SweepConfig(name="search", methods=("skilltree", "vq-spirl"), seeds=(0,), budget="tiny",
                        runs_root=tmp_path / "runs", workers=2, progress=False,
                        grid=("policy_lr=3e-4,1e-3",))
    run_search(sweep, methods)

    def at(name: str) -> float:
        return float((events / name).read_text())

    # trial 1's SkillTree cell ran while trial 0's VQ-SPiRL one still ran (one pool, 2 workers)
    assert at("trial1-seed0.start") < at("trial0-seed0-vq-spirl.end")
    for trial in ("trial0", "trial1"):  # each trial's VQ-SPiRL waited for its own SkillTree
        assert at(f"{trial}-seed0-vq-spirl.start") >= at(f"{trial}-seed0.end")
        # and every trial looks for reusable skills in the whole search, not only its own folder
        assert (events / f"{trial}-seed0.reuse").read_text() == str(tmp_path / "runs" / "search")
