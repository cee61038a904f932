"""Every baseline end to end at a tiny budget on MiniKitchen: artifacts, curves, reuse, skipping.

One module-scoped run of SkillTree's collect + pretrain and of the four baselines (in the order
spirl, vq-spirl, bc-sac, cart) is shared by the tests below.
"""

from __future__ import annotations

import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch

from skilltree import pipeline
from skilltree.baselines import (
    BASELINES,
    baseline_fingerprint,
    baseline_run_name,
    evaluate_baseline_run,
    run_baseline,
)
from skilltree.baselines.bc_sac import identity_decode
from skilltree.baselines.cart import CartPolicy
from skilltree.baselines.context import REUSABLE_STAGES, make_run
from skilltree.baselines.spirl import ContinuousSelector
from skilltree.config import build_config
from skilltree.distill import DistilledTree
from skilltree.envs.factory import make_env
from skilltree.errors import ArtifactError, SkillTreeError
from skilltree.io import read_json, write_json
from skilltree.rl.rollout import run_episodes
from skilltree.runs import RunDir, metric_series

OVERRIDES = {
    "pretrain": {"steps": 10, "num_threads": 1},
    "train": {"total_env_steps": 800, "eval_every": 400, "log_every": 200,
              "checkpoint_every": 400},
}
ROWS = {
    "spirl": ["SPiRL", "SPiRL (deterministic)"],
    "vq-spirl": ["VQ-SPiRL prior (reference)", "VQ-SPiRL", "VQ-SPiRL (greedy)",
                 "VQ-SPiRL D (ours: distilled)", "VQ-SPiRL DC+D (ours: distilled)"],
    "bc-sac": ["BC (before SAC)", "BC+SAC", "BC+SAC (deterministic)"],
    "cart": ["CART"],
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("baselines")
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(root / "datasets"))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    cfg = replace(build_config("minikitchen-mkbl", "tiny", OVERRIDES), runs_root=root / "runs",
                  progress=False)
    pipeline.run_collect(cfg)
    pipeline.run_pretrain(cfg)  # SkillTree's Stage 1: VQ-SPiRL must reuse these skills
    out, markers = {}, {}
    for name in BASELINES:
        if name == "cart":
            markers["spirl_train"] = read_json(_dir(cfg, "spirl").file("train.done.json"))
        out[name] = run_baseline(cfg, name)
    markers["spirl_train_after"] = read_json(_dir(cfg, "spirl").file("train.done.json"))
    yield cfg, out, markers
    torch.set_num_threads(threads)
    mp.undo()


def _dir(cfg, name: str) -> RunDir:
    return RunDir(cfg.runs_root / baseline_run_name(cfg, name))


@pytest.mark.parametrize("name", BASELINES)
def test_results_json_rows_and_markdown(runs, name) -> None:
    cfg, out, _ = runs
    run_dir = _dir(cfg, name)
    results = read_json(run_dir.file("results.json"))
    assert results["method"] == name and results["env"] == "MiniKitchen-MKBL-v0"
    assert [r["name"] for r in results["rows"]] == ROWS[name]
    for row in results["rows"]:
        if row.get("unavailable"):  # a distilled tree the paper's threshold left no data for
            assert row["name"] == "VQ-SPiRL DC+D (ours: distilled)" and row["acs_mean"] is None
            continue
        assert set(row) == {"name", "acs_mean", "acs_std", "leaves", "success", "length_mean",
                            "episodes", "out_of_order"}
        assert row["episodes"] == cfg.evaluate.episodes
        assert 0.0 <= row["acs_mean"] <= 4.0
        assert list(row["success"]) == list(cfg.preset.tasks)
        assert list(row["out_of_order"]) == list(cfg.preset.tasks)
        assert all(0.0 <= v <= 1.0 for v in row["out_of_order"].values())
    assert out[name]["rows"] == results["rows"] and out[name]["skipped"] is False
    table = run_dir.file("results.md").read_text()
    assert all(f"| {r} |" in table for r in ROWS[name])
    for f in ("config.json", "baseline.json", "metrics.csv", "evaluate.done.json"):
        assert run_dir.file(f).exists(), f


@pytest.mark.parametrize("name", BASELINES)
def test_evaluate_baseline_run_recomputes_the_stored_rows_and_writes_nothing(runs, name) -> None:
    cfg, _, _ = runs
    run_dir = _dir(cfg, name)

    def snapshot():
        return {p: p.stat().st_mtime_ns for p in run_dir.path.rglob("*")}

    before = snapshot()
    rows = evaluate_baseline_run(run_dir.path)
    assert [r.to_dict() for r in rows] == read_json(run_dir.file("results.json"))["rows"]
    assert snapshot() == before


def test_evaluate_baseline_run_names_what_is_wrong(runs, tmp_path) -> None:
    cfg, _, _ = runs
    with pytest.raises(ArtifactError, match=r"baseline\.json: not found"):
        evaluate_baseline_run(cfg.run_dir_path)  # the SkillTree run, not a baseline's
    fake = tmp_path / "fake"
    shutil.copytree(_dir(cfg, "spirl").path, fake)
    meta = read_json(fake / "baseline.json")
    write_json(fake / "baseline.json", {**meta, "method": "dqn"})
    with pytest.raises(ArtifactError, match=r"baseline\.json: field 'method' is 'dqn'"):
        evaluate_baseline_run(fake)
    write_json(fake / "baseline.json", meta)
    (fake / "train.done.json").unlink()
    with pytest.raises(ArtifactError, match="has not finished its 'train' stage"):
        evaluate_baseline_run(fake)


@pytest.mark.parametrize("name", ["spirl", "vq-spirl", "bc-sac"])
def test_rl_baselines_log_eval_acs_over_the_same_env_step_budget(runs, name) -> None:
    cfg, _, _ = runs
    run_dir = _dir(cfg, name)
    steps, values = metric_series(run_dir.file("metrics.csv"), "train", "eval/acs_mean")
    assert steps == [0, 400, 800]
    assert all(0.0 <= v <= 4.0 for v in values)
    train = read_json(run_dir.file("train.json"))
    assert train["env_steps"] == cfg.train.total_env_steps
    assert train["updates"] > 0
    # keep_best (the default, as in Stage 2): a trained evaluation is selected, not step 0's
    assert train["selected_step"] in (400, 800)
    assert train["eval"][""]["acs_mean"] == values[steps.index(train["selected_step"])]
    if name == "bc-sac":  # flat: one transition per env step
        assert train["transitions"] == train["env_steps"]
    else:  # one transition per h = 10 env steps (an episode is 280 = 28 x 10)
        assert train["transitions"] * 10 == train["env_steps"]
    det = "eval_greedy/acs_mean" if name == "vq-spirl" else "eval_deterministic/acs_mean"
    assert metric_series(run_dir.file("metrics.csv"), "train", det)[0] == [0, 400, 800]


def test_vq_spirl_reuses_the_skilltree_skill_model(runs) -> None:
    cfg, out, _ = runs
    assert out["vq-spirl"]["reports"]["skills_from"] == str(cfg.run_dir_path)
    vq_dir = _dir(cfg, "vq-spirl")
    assert not (vq_dir.checkpoints / "skill_model.json").exists()
    prior = read_json(vq_dir.file("prior.json"))
    assert 0.0 <= prior["val_acc"] <= 1.0 and prior["codes_in_labels"] >= 2


def test_vq_spirl_policy_is_distilled_by_the_papers_trees(runs) -> None:
    cfg, _, _ = runs
    vq_dir = _dir(cfg, "vq-spirl")
    distill = read_json(vq_dir.file("distill.json"))
    assert set(distill["trees"]) == {"D", "DC+D"}
    d = distill["trees"]["D"]
    assert d["criterion"] == "gini" and d["paper"] is True and d["dc_threshold_used"] is None
    rows = {r["name"]: r for r in read_json(vq_dir.file("results.json"))["rows"]}
    tree = DistilledTree.load(vq_dir.checkpoints / "vq_spirl_d.json")
    assert rows["VQ-SPiRL D (ours: distilled)"]["leaves"] == tree.n_leaves <= 2 ** 6
    dcd, row = distill["trees"]["DC+D"], rows["VQ-SPiRL DC+D (ours: distilled)"]
    if dcd.get("unavailable"):  # too few roll-outs passed the paper's threshold: n/a, not lowered
        assert row["acs_mean"] is None and row["unavailable"] == dcd["unavailable"]
        assert not (vq_dir.checkpoints / "vq_spirl_dcd.json").exists()
    else:
        assert dcd["dc_threshold_used"] == cfg.distill.dc_threshold
        assert row["leaves"] == DistilledTree.load(vq_dir.checkpoints / "vq_spirl_dcd.json"
                                                   ).n_leaves


def test_cart_reuses_the_spirl_run_reports_leaves_and_acts_within_bounds(runs) -> None:
    cfg, out, markers = runs
    assert markers["spirl_train"] == markers["spirl_train_after"]  # not retrained
    cart_dir = _dir(cfg, "cart")
    report = read_json(cart_dir.file("cart.json"))
    assert report["teacher_run_dir"] == str(_dir(cfg, "spirl").path)
    assert report["teacher_trajectories"] == 8
    row = out["cart"]["rows"][0]
    assert row["leaves"] == report["n_leaves"] and 1 < row["leaves"] <= 1024
    steps, _ = metric_series(cart_dir.file("metrics.csv"), "train", "eval/acs_mean")
    assert steps == [report["teacher_env_steps"] + report["imitation_env_steps"]]

    cart = CartPolicy.load(cart_dir.checkpoints / "cart.json")
    executed = []

    def recording_decode(obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        executed.append(action.numpy().copy())
        return identity_decode(obs, action)

    env = make_env(cfg.preset, 4, 123)
    select = ContinuousSelector(cart.predict, 4, 3)
    episodes = run_episodes(env, recording_decode, select.table, select, 4, horizon=1, seed=5)
    acts = np.concatenate(executed)
    assert len(episodes) == 4 and acts.shape[1] == 3 and len(acts) >= 280
    assert acts.min() >= -1.0 and acts.max() <= 1.0
    assert np.unique(acts, axis=0).shape[0] > 1  # it reacts to the state


def test_a_finished_baseline_is_skipped_and_names_are_checked(runs) -> None:
    cfg, out, _ = runs
    again = run_baseline(cfg, "bc-sac")
    assert again["skipped"] is True and again["rows"] == out["bc-sac"]["rows"]
    with pytest.raises(SkillTreeError, match="unknown baseline"):
        run_baseline(cfg, "dqn")


def _cli_args(cfg) -> list[str]:
    return ["--budget", "tiny", "--runs-root", str(cfg.runs_root), "--no-progress",
            "--pretrain.steps", "10", "--pretrain.num-threads", "1",
            "--train.total-env-steps", "800", "--train.eval-every", "400",
            "--train.log-every", "200", "--train.checkpoint-every", "400"]


def test_cli_baseline_and_run_method_reach_the_same_baseline_run(runs, capsys) -> None:
    from skilltree.cli import main

    cfg, out, _ = runs
    results = _dir(cfg, "bc-sac").file("results.json")
    mtime = results.stat().st_mtime_ns
    assert main(["baseline", "bc-sac", *_cli_args(cfg)]) == 0
    assert main(["run", "--method", "bc-sac", *_cli_args(cfg)]) == 0
    captured = capsys.readouterr()
    text = captured.out + captured.err
    assert text.count("bc-sac: already done") == 2 and "BC+SAC" in text
    assert results.stat().st_mtime_ns == mtime  # same configuration: found, not retrained
    assert main(["baseline", *_cli_args(cfg)]) == 2
    captured = capsys.readouterr()
    assert "usage: skilltree baseline NAME" in captured.out + captured.err


def test_play_data_stages_are_reused_from_another_task_under_the_same_fingerprint(runs) -> None:
    cfg, _, _ = runs
    other = replace(build_config("minikitchen-mlsh", "tiny", OVERRIDES), runs_root=cfg.runs_root,
                    progress=False)
    assert other.dataset_ref() == cfg.dataset_ref()
    for name, stage in (("spirl", "spirl_pretrain"), ("bc-sac", "bc")):
        source = _dir(cfg, name)
        run = make_run(other, other.baselines, name)
        assert run.run_dir.path != source.path and not run.done(stage)
        assert run.reuse(stage) and run.done(stage)
        for f in REUSABLE_STAGES[stage]:
            assert run.run_dir.file(f).read_bytes() == source.file(f).read_bytes()
        assert read_json(run.run_dir.done_marker(stage))["reused_from"] == str(source.path)
    # another Stage-1 budget is another fingerprint: nothing to reuse
    changed = replace(other, pretrain=replace(other.pretrain, steps=11), run_name="x")
    assert not make_run(changed, changed.baselines, "spirl").reuse("spirl_pretrain")
    # the task's RL stage is never shared
    assert baseline_fingerprint(other, "spirl") != baseline_fingerprint(cfg, "spirl")
