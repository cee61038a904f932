"""End to end: `skilltree run` at the tiny budget, stage-level resume, stale-artifact refusal."""

import json
import shutil
from pathlib import Path

import h5py
import pytest

from skilltree.cli import main
from skilltree.config import apply_overrides, build_config
from skilltree.distill import DistilledTree
from skilltree.envs.factory import make_env
from skilltree.errors import ArtifactError
from skilltree.evaluate import evaluate_policy, smallest_within
from skilltree.models.skill_model import SkillModel
from skilltree.pipeline import run_distill, run_evaluate, run_train, variants
from skilltree.rl.sac import load_trained_policy
from skilltree.runs import RunDir

EXPECTED = [
    "config.json", "dataset.json", "metrics.csv", "pretrain.json", "train.json", "distill.json",
    "results.json", "results.md", "explain.json",
    "checkpoints/skill_model.safetensors", "checkpoints/skill_model.json",
    "checkpoints/policy_tree.json", "checkpoints/policy_codebook.safetensors",
    "checkpoints/distilled_D.json", "checkpoints/distilled_D_best.json",
    "checkpoints/distilled_DCD_best.json", "checkpoints/distilled_DCD_dagger.json",
    "figures/tree_distilled_DCD_dagger.png", "figures/tree_distilled_DCD_best.png",
    "figures/tree_distilled_DCD_best.svg", "figures/tree_distilled_DCD_best.txt",
    "figures/tree_distilled_D.png", "figures/skill_subtask_matrix.png",
    "figures/skill_timeline.png", "figures/decision_paths.txt", "report.html",
]


def test_tiny_run_produces_every_artifact(tiny_run):
    _, _, run = tiny_run
    missing = [name for name in EXPECTED if not (run / name).exists()]
    assert not missing, missing
    assert (run / "tb").is_dir()


def test_results_table_is_well_formed(tiny_run):
    _, _, run = tiny_run
    results = json.loads((run / "results.json").read_text())
    names = [r["name"] for r in results["rows"]]
    assert names[1:4] == ["SkillTree", "SkillTree (greedy)", "SkillTree (hard)"]
    assert names[4:] == ["SkillTree D", "SkillTree DC+D", "SkillTree D (ours: best criterion)",
                         "SkillTree DC+D (ours: best criterion, threshold fallback)",
                         "SkillTree DC+D+DAgger"]
    for row in results["rows"]:
        if row["name"] == "SkillTree DC+D":
            continue  # n/a here: test_the_papers_dcd_is_na_with_its_reason_and_ours_falls_back
        assert 0.0 <= row["acs_mean"] <= 4.0 and row["acs_std"] >= 0.0
        assert row["episodes"] == 4 and "unavailable" not in row
        assert set(row["success"]) == set(results["tasks"])
        assert set(row["out_of_order"]) == set(results["tasks"])
    table = (run / "results.md").read_text().splitlines()
    header = next(line for line in table if line.startswith("| Method"))
    assert header.count("|") == len(results["tasks"]) + 6
    assert "Out of order" in header
    body = [line for line in table if line.startswith("| SkillTree")]
    assert len(body) == 8 and all(line.count("|") == header.count("|") for line in body)
    assert "±" in body[0]


def test_distill_report_has_the_dagger_rounds_and_the_timeline_explains_that_tree(tiny_run):
    _, _, run = tiny_run
    distill = json.loads((run / "distill.json").read_text())["variants"]
    ours = distill["DC+D (ours: best criterion, threshold fallback)"]
    assert "dagger" not in ours
    rounds = distill["DC+D+DAgger"]["dagger"]
    # The tiny budget's one round, then the selection roll-out of its refit; DAgger starts
    # from our DC+D.
    assert [r["round"] for r in rounds] == [1, 2]
    assert rounds[0]["acting_tree_leaves"] == ours["n_leaves"]
    assert rounds[0]["states_added"] > 0 and rounds[1]["states_added"] == 0
    kept = distill["DC+D+DAgger"]["dagger_selected_round"]
    assert kept == (1 if rounds[1]["acting_tree_acs"] >= rounds[0]["acting_tree_acs"] else 0)
    assert distill["DC+D+DAgger"]["n_extra_states"] == (rounds[0]["states_added"] if kept else 0)
    paths = (run / "figures" / "decision_paths.txt").read_text()
    assert paths.startswith("Decision paths of the DC+D+DAgger tree")


def test_second_run_skips_finished_stages(tiny_datasets, capsys):
    root, args, run = tiny_datasets
    before = {p: p.stat().st_mtime_ns for p in run.glob("checkpoints/*.json")}
    capsys.readouterr()
    assert main(args) == 0
    out = capsys.readouterr().out
    assert out.count("skipped") == 6
    assert before == {p: p.stat().st_mtime_ns for p in run.glob("checkpoints/*.json")}


def test_stage_refuses_artifacts_of_another_configuration(tiny_run):
    root, _, _ = tiny_run
    cfg = build_config("minikitchen-mkbl", "tiny")
    cfg = apply_overrides(cfg, {"runs_root": str(root / "runs"), "progress": False,
                                "pretrain": {"latent_dim": 6}})
    with pytest.raises(ArtifactError, match="different configuration"):
        run_train(cfg)


def test_stage_refuses_missing_input(tmp_path):
    cfg = apply_overrides(build_config("minikitchen-mkbl", "tiny"),
                          {"runs_root": str(tmp_path), "progress": False})
    with pytest.raises(ArtifactError, match="has not finished"):
        run_train(cfg)


def test_dagger_rounds_zero_fits_no_dagger_tree():
    cfg = build_config("minikitchen-mkbl", "tiny")
    names = ["D", "DC+D", "D (ours: best criterion)",
             "DC+D (ours: best criterion, threshold fallback)"]
    assert [name for name, _ in variants(cfg)] == [*names, "DC+D+DAgger"]
    no_dagger = apply_overrides(cfg, {"distill": {"dagger_rounds": 0}})
    assert [name for name, _ in variants(no_dagger)] == names


def test_a_custom_task_reuses_the_skills_of_another_task(tiny_datasets):
    """An order no preset has, on the same data and seed: Stage 1 is copied, not retrained.
    The stages up to the evaluation run one by one (`run` adds only the figures)."""
    root, _, first = tiny_datasets
    tasks = "kettle,light switch,slide cabinet"
    args = ["--budget", "tiny", "--tasks", tasks, "--runs-root", str(root / "runs"),
            "--no-progress"]
    for stage in ("collect", "pretrain", "train", "distill", "evaluate"):
        assert main([stage, *args]) == 0, stage
    run = root / "runs" / "minikitchen-kettle+light_switch+slide_cabinet-seed0-tiny"
    marker = json.loads((run / "pretrain.done.json").read_text())
    assert marker["reused_from"] == str(first)
    assert not (run / "checkpoints" / "pretrain").exists()  # no Stage-1 training happened
    metrics = (run / "metrics.csv").read_text().splitlines()
    assert not any(line.startswith("pretrain,") for line in metrics)
    same = (run / "checkpoints/skill_model.safetensors").read_bytes()
    assert same == (first / "checkpoints/skill_model.safetensors").read_bytes()
    report = json.loads((run / "pretrain.json").read_text())
    assert report == json.loads((first / "pretrain.json").read_text())  # copied as it was
    assert "closed_loop_remade" not in report
    results = json.loads((run / "results.json").read_text())
    assert results["tasks"] == ["kettle", "light switch", "slide cabinet"]
    assert results["env"] == "MiniKitchen-v0"
    assert all(set(row["success"]) == set(results["tasks"]) for row in results["rows"]
               if "unavailable" not in row)


def test_reused_skills_get_a_new_closed_loop_check_on_a_copy_of_the_data_with_reset_seeds(
        tiny_datasets, tmp_path, monkeypatch):
    """The same episodes, now recording reset seeds: the skills are copied (reset seeds do not
    change Stage 1), the copied closed-loop report is not (it restarted none exactly)."""
    root, _, first = tiny_datasets
    seeded = tmp_path / "seeded"
    shutil.copytree(root / "datasets", seeded)
    (data_file,) = seeded.rglob("main_data.hdf5")
    with h5py.File(data_file, "r+") as f:
        for i, name in enumerate(sorted(k for k in f if k.startswith("episode_"))):
            f[name].attrs["seed"] = 1000 + i
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(seeded))
    args = ["--budget", "tiny", "--tasks", "kettle,microwave", "--runs-root",
            str(root / "runs"), "--no-progress"]
    for stage in ("collect", "pretrain"):
        assert main([stage, *args]) == 0, stage
    run = root / "runs" / "minikitchen-kettle+microwave-seed0-tiny"
    source = Path(json.loads((run / "pretrain.done.json").read_text())["reused_from"])
    assert source.parent == first.parent  # the tiny run or another task's copy of it
    same = (run / "checkpoints/skill_model.safetensors").read_bytes()
    assert same == (first / "checkpoints/skill_model.safetensors").read_bytes()
    old = json.loads((source / "pretrain.json").read_text())
    new = json.loads((run / "pretrain.json").read_text())
    assert new["closed_loop_remade"] is True and "closed_loop_remade" not in old
    assert old["closed_loop"]["seeded_starts"] == 0
    assert new["closed_loop"]["seeded_starts"] == new["closed_loop"]["episodes"] > 0
    assert new["summary"] == old["summary"]
    assert RunDir(run).is_done("pretrain", build_config(
        "minikitchen-mkbl", "tiny").stage_fingerprint("pretrain"))  # marker covers the new file


def test_an_unknown_task_name_is_refused_before_any_work(tmp_path, capsys):
    args = ["run", "--budget", "tiny", "--tasks", "kettle,light swich",
            "--runs-root", str(tmp_path / "runs")]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "light swich" in err and "did you mean 'light switch'" in err
    assert not (tmp_path / "runs").exists()


def test_the_papers_dcd_is_na_with_its_reason_and_ours_falls_back(tiny_run):
    """The tiny policy completes no subtask: no roll-out passes the paper's threshold, so its
    DC+D (and the depth sweep) is n/a with the reason, while ours keeps every roll-out."""
    _, _, run = tiny_run
    distill = json.loads((run / "distill.json").read_text())
    paper = distill["variants"]["DC+D"]
    reason = ("0 of 8 roll-outs completed more than 2 subtasks (best 0); fitting and holding "
              "out needs 2; the paper's threshold is not lowered")
    assert paper["unavailable"] == reason and paper["checkpoint"] is None
    assert paper["dc_threshold_used"] == 2 and paper["criterion"] == "gini"
    assert not (run / "checkpoints" / "distilled_DCD.json").exists()
    ours = distill["variants"]["DC+D (ours: best criterion, threshold fallback)"]
    assert ours["dc_threshold_used"] == -1 and ours["n_trajectories_kept"] == 8
    assert [d["max_depth"] for d in distill["depth_sweep"]] == [1, 2, 3, 4, 5, 6]
    assert {d["unavailable"] for d in distill["depth_sweep"]} == {reason}
    results = json.loads((run / "results.json").read_text())
    row = next(r for r in results["rows"] if r["name"] == "SkillTree DC+D")
    assert row["acs_mean"] is None and row["unavailable"] == reason
    assert [d["depth"] for d in results["depth_sweep"]["rows"]] == [1, 2, 3, 4, 5, 6]
    assert results["depth_sweep"]["smallest_within"] is None
    md = (run / "results.md").read_text()
    assert f"| SkillTree DC+D | n/a ({reason}) |" in md
    assert f"Every depth n/a: {reason}." in md


def test_depth_sweep_is_scored_on_the_evaluate_stages_start_states(tiny_run, tmp_path):
    """A copy of the tiny run, distilled again without cleaning (so the paper's DC+D is fitted)
    at depths 1, 2 and 6: every depth is evaluated like the other rows, and a tree evaluated
    once for two rows gives what a fresh evaluation of it gives."""
    _, _, run = tiny_run
    copy = tmp_path / "runs" / run.name
    shutil.copytree(run, copy)
    cfg = apply_overrides(build_config("minikitchen-mkbl", "tiny"), {
        "runs_root": str(tmp_path / "runs"), "progress": False,
        "distill": {"dc_threshold": None, "depth_sweep": [1, 2, 6], "dagger_rounds": 0}})
    run_distill(cfg)
    results = run_evaluate(cfg)
    sweep = results["depth_sweep"]
    rows = {r["name"]: r for r in results["rows"]}
    assert [d["depth"] for d in sweep["rows"]] == [1, 2, 6]
    assert all(d["leaves"] <= 2 ** d["depth"] and d["unavailable"] is None
               for d in sweep["rows"])
    assert rows["SkillTree DC+D"]["leaves"] == sweep["rows"][-1]["leaves"]
    # No cleaning: DC+D is D's tree, and depth 6 is DC+D's; the first row holding it is D.
    assert results["same_tree"]["SkillTree DC+D"] == "SkillTree D"
    assert sweep["rows"][-1]["same_tree_as"] == "SkillTree D"
    assert sweep["rows"][0]["same_tree_as"] is None
    assert sweep["reference_acs"] == rows["SkillTree"]["acs_mean"]
    assert sweep["smallest_within"] == smallest_within(
        {d["depth"]: d["acs_mean"] for d in sweep["rows"]}, sweep["reference_acs"])
    # A fresh evaluation of the depth-1 tree on the evaluate stage's start states.
    tree = DistilledTree.load(copy / "checkpoints" / "distilled_DCD_depth1.json")
    model = SkillModel.load(copy / "checkpoints" / "skill_model")
    _, codebook = load_trained_policy(RunDir(copy))
    seed = cfg.evaluate.start_seed(cfg.seed)
    fresh = evaluate_policy("depth 1", tree.predict, make_env(cfg.preset, cfg.evaluate.num_envs,
                                                              seed),
                            model.decode, codebook, cfg.preset.tasks, cfg.evaluate.episodes,
                            seed, model.config.horizon, tree.n_leaves)
    first = sweep["rows"][0]
    assert (fresh.acs_mean, fresh.acs_std, fresh.leaves) == (first["acs_mean"],
                                                             first["acs_std"], first["leaves"])
    md = (copy / "results.md").read_text()
    assert "#### SkillTree DC+D at depths 1, 2, 6" in md
    assert "| Depth | Leaves | ACS | Held-out fidelity |" in md
    assert "Smallest tree within 5% of SkillTree's ACS" in md
    assert "the same tree as SkillTree D" in md
