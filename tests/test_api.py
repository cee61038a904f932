"""The Python API over a finished run: act, explain, skills, results and evaluate."""

from __future__ import annotations

import json

import numpy as np
import pytest

import skilltree
from skilltree.envs.factory import make_env
from skilltree.errors import ArtifactError, SkillTreeError
from skilltree.evaluate import evaluate_policy
from skilltree.pipeline.stages import run_policies
from skilltree.tensorfiles import load_tensors

DETERMINISTIC = {"greedy": "SkillTree (greedy)", "hard": "SkillTree (hard)",
                 "d": "SkillTree D", "d-best": "SkillTree D (ours: best criterion)",
                 "dc+d-best": "SkillTree DC+D (ours: best criterion, threshold fallback)",
                 "dc+d+dagger": "SkillTree DC+D+DAgger"}
"""The tiny run's deterministic policies; its paper DC+D is n/a (no roll-out completes more
than 2 subtasks), which `test_an_unavailable_tree_says_why` checks."""


@pytest.fixture(scope="module")
def run(tiny_run):
    return skilltree.load(tiny_run[2])


def test_act_equals_the_evaluated_policies_choices_on_the_states_they_visited(run) -> None:
    """Record every (states, skills) call of the evaluation's own selectors; `act` must agree."""
    cfg, model = run.config, run.skill_model
    seed = cfg.evaluate.start_seed(cfg.seed)
    rows = run_policies(cfg, model, run.tree, run._policy[1], run.distilled, seed)
    by_name = {name: (select, cb) for name, select, cb, _ in rows}
    for key, name in DETERMINISTIC.items():
        select, codebook = by_name[name]
        calls: list[tuple[np.ndarray, np.ndarray]] = []

        def logged(obs, select=select, calls=calls):
            out = select(obs)
            calls.append((obs.copy(), np.asarray(out).copy()))
            return out

        # The evaluation's own episodes, cut at 60 steps: the states are its first ones.
        env = make_env(cfg.preset, cfg.evaluate.num_envs, seed, max_episode_steps=60)
        evaluate_policy(name, logged, env, model.decode, codebook, cfg.preset.tasks, 4, seed,
                        model.config.horizon)
        assert calls
        for obs, chosen in calls:
            np.testing.assert_array_equal(run.act(obs, policy=key), chosen)
        assert run.act(calls[0][0][0], policy=key) == int(calls[0][1][0])  # one state -> int


def test_explain_follows_sklearns_decision_path(run) -> None:
    states = load_tensors(run.path / "checkpoints" / "distill_rollouts.safetensors",
                          as_numpy=True)["states"][:25]
    tree = run.distilled["DC+D+DAgger"]
    for s in states:
        exp = run.explain(s, policy="dc+d+dagger")
        visited = set(tree.decision_path(s.reshape(1, -1)).indices.tolist())
        assert {step.node for step in exp.steps} | {exp.leaf} == visited
        assert exp.skill == run.act(s, policy="dc+d+dagger")
        assert len(exp.text) == len(exp.steps) + 1 and f"leaf {exp.leaf}" in exp.text[-1]
    soft = run.explain(states[0], policy="hard")
    assert soft.steps == [] and soft.soft_path is not None
    assert soft.skill == run.act(states[0], policy="hard")


def test_skills_and_results_read_the_run(run) -> None:
    info = json.loads((run.path / "explain.json").read_text())
    skills = run.skills
    assert [s.description for s in skills] == info["skill_descriptions"]
    assert set(skills[0].success) == set(info["subtasks"])
    stored = json.loads((run.path / "results.json").read_text())
    results = run.results
    assert [r.name for r in results.rows] == [r["name"] for r in stored["rows"]]
    assert results.row("dc+d-best").acs_mean == stored["rows"][-2]["acs_mean"]
    frame = results.to_frame()
    assert list(frame.index) == [r["name"] for r in stored["rows"]]


def test_evaluate_reproduces_the_run_and_takes_another_task(run) -> None:
    again = run.evaluate()
    assert [r.to_dict() for r in again.rows] == [r.to_dict() for r in run.results.rows]
    other = run.evaluate(episodes=2, tasks=("kettle", "microwave"))
    assert other.tasks == ("kettle", "microwave") and other.episodes == 2
    assert all(set(r.success) == {"kettle", "microwave"} for r in other.rows
               if r.unavailable is None)
    assert other.row("dc+d").unavailable == run.results.row("dc+d").unavailable


def test_bad_calls_fail_with_one_line(run, tmp_path) -> None:
    with pytest.raises(ArtifactError, match="a skilltree run directory"):
        skilltree.load(tmp_path)
    with pytest.raises(SkillTreeError, match="states must have shape"):
        run.act(np.zeros(5))
    with pytest.raises(SkillTreeError, match="unknown policy"):
        run.act(np.zeros(run.skill_model.config.obs_dim), policy="best")


def test_an_unavailable_tree_says_why(run) -> None:
    """The paper's DC+D of the tiny run was not fitted: the API names the reason, never
    another tree."""
    assert "DC+D" not in run.distilled and "D" in run.distilled
    row = run.results.row("dc+d")
    assert row.acs_mean is None and "not lowered" in row.unavailable
    state = np.zeros(run.skill_model.config.obs_dim)
    with pytest.raises(SkillTreeError, match="no DC\\+D tree: 0 of 8 roll-outs"):
        run.explain(state, policy="dc+d")
    with pytest.raises(SkillTreeError, match="not lowered"):
        run.act(state, policy="dc+d")


def test_our_trees_are_named_after_the_criterion_the_run_used(tiny_datasets, tmp_path) -> None:
    """Re-distilled with `--distill.criterion gini`, our rows say gini, and the `d-best` and
    `dc+d-best` keys still reach them."""
    import shutil

    from skilltree.cli import main

    runs = tmp_path / "runs"
    shutil.copytree(tiny_datasets[2], runs / tiny_datasets[2].name)
    flags = ["--budget", "tiny", "--runs-root", str(runs), "--no-progress",
             "--distill.criterion", "gini"]
    assert main(["distill", *flags]) == 0 and main(["evaluate", *flags]) == 0
    gini = skilltree.load(runs / tiny_datasets[2].name)
    names = [r.name for r in gini.results.rows]
    assert "SkillTree DC+D (ours: gini criterion, threshold fallback)" in names
    assert not any("best criterion" in n for n in names)
    assert gini.results.row("dc+d-best").name.startswith("SkillTree DC+D (ours: gini")
    tree = gini.distilled["DC+D (ours: gini criterion, threshold fallback)"]
    assert tree.estimator.criterion == "gini"
    states = load_tensors(gini.path / "checkpoints" / "distill_rollouts.safetensors",
                          as_numpy=True)["states"][:5]
    np.testing.assert_array_equal(gini.act(states, policy="dc+d-best"), tree.predict(states))
