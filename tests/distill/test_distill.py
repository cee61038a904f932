"""Stage 3 distillation core: data cleaning, constant features, held-out fidelity, DAgger, JSON
I/O."""

from __future__ import annotations

import json

import numpy as np
import pytest
from sklearn.tree import DecisionTreeClassifier, export_text

from skilltree.distill import (
    DistillConfig,
    DistilledTree,
    HighLevelDataset,
    constant_features,
    dc_filter,
    distill_with_dagger,
    effective_dc_threshold,
    fit_distilled_tree,
)
from skilltree.errors import ArtifactError, DatasetError, SkillTreeError
from tests.distill.rollouts import NAMES6, SKILLS4
from tests.distill.rollouts import random_dataset as _random_dataset

GRID = np.array([0.1, 0.2, 0.3, 0.4, 0.6, 0.7, 0.8, 0.9])
"""f0 values every trajectory visits twice, so train and held-out see the same values."""


def test_from_trajectories_stacks_and_numbers_trajectories():
    s = [np.zeros((2, 3)), np.ones((3, 3))]
    data = HighLevelDataset.from_trajectories(s, [np.array([0, 1]), np.array([2, 2, 0])], [1, 4])
    assert data.states.shape == (5, 3)
    np.testing.assert_array_equal(data.trajectory_ids, [0, 0, 1, 1, 1])
    np.testing.assert_array_equal(data.labels, [0, 1, 2, 2, 0])
    np.testing.assert_array_equal(data.completed, [1, 4])
    assert data.policy_probs is None
    np.testing.assert_array_equal(data.most_likely(), data.labels)  # no probs: labels are greedy
    assert not data.states.flags.writeable


def test_dataset_validation_messages():
    with pytest.raises(DatasetError, match="labels must be"):
        HighLevelDataset(np.zeros((3, 2)), np.zeros(2, int), np.zeros(3, int), np.zeros(1, int))
    with pytest.raises(DatasetError, match="trajectory ids must lie in 0..0"):
        HighLevelDataset(np.zeros((2, 2)), np.zeros(2, int), np.array([0, 1]), np.zeros(1, int))
    with pytest.raises(DatasetError, match="state 1 is not finite"):
        HighLevelDataset(
            np.array([[0.0, 1.0], [np.nan, 0.0]]), np.zeros(2, int), np.zeros(2, int), [3]
        )
    with pytest.raises(DatasetError, match=">= K = 2"):
        HighLevelDataset(np.zeros((1, 2)), [2], [0], [3], policy_probs=np.full((1, 2), 0.5))


def test_dc_filter_keeps_exactly_trajectories_above_threshold():
    completed = [0, 3, 2, 5, 3, 1]
    # Trajectory i has i + 1 states whose only feature is i, so kept states are identifiable.
    states = [np.full((i + 1, 1), float(i)) for i in range(6)]
    labels = [np.full(i + 1, i % 2) for i in range(6)]
    data = HighLevelDataset.from_trajectories(states, labels, completed)

    kept = dc_filter(data, 2)
    np.testing.assert_array_equal(kept.completed, [3, 5, 3])  # trajectories 1, 3, 4; not 2 (== 2)
    np.testing.assert_array_equal(kept.states[:, 0], [1, 1, 3, 3, 3, 3, 4, 4, 4, 4, 4])
    np.testing.assert_array_equal(kept.trajectory_ids, [0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 2])
    np.testing.assert_array_equal(kept.labels, [1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0])

    np.testing.assert_array_equal(dc_filter(data, 1).completed, [3, 2, 5, 3])  # Office's value
    assert dc_filter(data, None) is data
    assert dc_filter(data, 5).n_states == 0


def test_constant_features_hand_case():
    states = np.array(
        [
            [1.0, 0.0, 7.0, 2.0, 3.0],
            [1.0, 0.5, 7.0, 2.0, 3.0],
            [1.0, 0.0, 7.0, 2.0 + 1e-6, 3.0 + 1e-9],  # 1e-9 is below float32 resolution at 3
        ]
    )
    names = ["a", "b", "goal", "small", "tiny"]
    assert constant_features(states, names) == ["a", "goal", "tiny"]
    with pytest.raises(SkillTreeError, match="do not match 3 names"):
        constant_features(states, ["a", "b", "c"])


def test_constant_features_are_dropped_and_never_split_on():
    data = _random_dataset()
    tree, report = fit_distilled_tree(data, NAMES6, SKILLS4, DistillConfig(dc_threshold=None))
    assert report["constant_features"] == ["goal_x"]
    assert tree.used_feature_names == ["microwave", "kettle", "burner", "light", "slide"]
    np.testing.assert_array_equal(tree.used_columns, [0, 1, 2, 4, 5])
    split_features = tree.estimator.tree_.feature[tree.estimator.tree_.children_left != -1]
    assert split_features.size > 0
    assert "goal_x" not in {tree.used_feature_names[f] for f in split_features}
    # The goal dimension has no influence on the decision, whatever value it takes at test time.
    probe = np.random.default_rng(1).random((200, 6))
    moved = probe.copy()
    moved[:, 3] = -50.0
    np.testing.assert_array_equal(tree.predict(probe), tree.predict(moved))


def test_feature_constant_only_in_training_trajectories_is_dropped():
    # Feature 1 varies only in held-out trajectories: the fit never sees it vary.
    cfg = DistillConfig(dc_threshold=None, heldout_fraction=0.2, seed=3)
    n_traj = 10
    # The documented split: held-out = the first round(0.2 * 10) = 2 ids of the seed's permutation.
    held_ids = set(np.random.default_rng(cfg.seed).permutation(n_traj)[:2].tolist())
    states, labels = [], []
    for i in range(n_traj):
        s = np.zeros((16, 2))
        s[:, 0] = np.tile(GRID, 2)
        s[:, 1] = np.linspace(-1, 1, 16) if i in held_ids else 0.25
        states.append(s)
        labels.append((s[:, 0] > 0.5).astype(int))
    data = HighLevelDataset.from_trajectories(states, labels, [0] * n_traj)
    tree, report = fit_distilled_tree(data, ["x", "varies_held_out"], ["low", "high"], cfg)
    assert report["constant_features"] == ["varies_held_out"]
    assert report["fidelity"] == 1.0


def _inverted_heldout_dataset(cfg: DistillConfig, n_traj: int, invert: set[int] | None = None):
    """Train trajectories label x > 0.5 as skill 1; held-out ones in `invert` get the opposite.

    The held-out ids come from the documented split: the same permutation fit uses.
    """
    order = np.random.default_rng(cfg.seed).permutation(n_traj)
    n_held = max(1, int(round(cfg.heldout_fraction * n_traj)))
    held = order[:n_held].tolist()
    invert = set(held) if invert is None else invert
    states, labels = [], []
    for i in range(n_traj):
        x = np.tile(GRID, 2)[:, None]
        y = (x[:, 0] > 0.5).astype(int)
        labels.append(1 - y if i in invert else y)
        states.append(x)
    return HighLevelDataset.from_trajectories(states, labels, [3] * n_traj), held


def test_fidelity_is_measured_on_heldout_trajectories_only():
    cfg = DistillConfig(dc_threshold=None, heldout_fraction=0.2, seed=7)
    data, held = _inverted_heldout_dataset(cfg, n_traj=10)
    tree, report = fit_distilled_tree(data, ["x"], ["low", "high"], cfg)
    assert report["n_heldout_trajectories"] == 2 and report["n_train_trajectories"] == 8
    assert report["n_heldout_states"] == 32 and report["n_train_states"] == 128
    assert report["train_agreement"] == 1.0
    assert report["fidelity"] == 0.0  # 1.0 if measured on training data, 0.8 on everything
    # Invert only one of the two held-out trajectories: exactly half the held-out states agree.
    data, held = _inverted_heldout_dataset(cfg, n_traj=10, invert={held[0]})
    _, report = fit_distilled_tree(data, ["x"], ["low", "high"], cfg)
    assert report["fidelity"] == 0.5
    assert report["fidelity_majority_baseline"] == 0.5  # half the grid is above 0.5


def test_fidelity_reference_is_the_most_likely_skill_even_with_sampled_labels():
    # One feature on a grid; the policy's argmax is x > 0.5 but one sampled label in four at
    # x = 0.1 is skill 1. Each grid value is its own leaf region, whose majority stays correct.
    n_traj, states, labels, probs = 10, [], [], []
    for _ in range(n_traj):
        x = np.tile(GRID, 4)
        argmax = (x > 0.5).astype(int)
        sampled = argmax.copy()
        sampled[0] = 1  # the first visit of x = 0.1 in each trajectory sampled the other skill
        p = np.where(argmax[:, None] == np.arange(2), 0.7, 0.3)
        states.append(x[:, None])
        labels.append(sampled)
        probs.append(p)
    data = HighLevelDataset.from_trajectories(states, labels, [3] * n_traj, probs)
    cfg = DistillConfig(dc_threshold=None, labels="sampled", seed=0)
    tree, report = fit_distilled_tree(data, ["x"], ["low", "high"], cfg)
    assert report["fidelity_reference"] == "argmax policy_probs"
    assert report["fidelity"] == 1.0
    assert report["train_agreement"] == pytest.approx(1 - 8 / (8 * 32))  # 8 train flips, 1 each
    assert report["train_fidelity"] == 1.0
    tree_ml, report_ml = fit_distilled_tree(
        data, ["x"], ["low", "high"], DistillConfig(dc_threshold=None, labels="most_likely")
    )
    assert report_ml["train_agreement"] == 1.0 and report_ml["fidelity"] == 1.0


def test_dc_threshold_applies_before_the_split_and_empty_result_is_an_error():
    data = _random_dataset(n_traj=40)
    expected = int(np.sum(data.completed > 2))
    _, report = fit_distilled_tree(data, NAMES6, SKILLS4, DistillConfig())
    assert report["n_trajectories"] == 40
    assert report["n_trajectories_kept"] == expected
    assert report["n_train_trajectories"] + report["n_heldout_trajectories"] == expected
    assert report["n_heldout_trajectories"] == round(0.2 * expected)
    with pytest.raises(DatasetError, match="kept no trajectory"):
        fit_distilled_tree(data, NAMES6, SKILLS4, DistillConfig(dc_threshold=99))


def test_fit_respects_depth_and_is_deterministic():
    data = _random_dataset(n_traj=80)
    cfg = DistillConfig(dc_threshold=None, max_depth=4, seed=5)
    a, report = fit_distilled_tree(data, NAMES6, SKILLS4, cfg)
    b, _ = fit_distilled_tree(data, NAMES6, SKILLS4, cfg)
    assert a.depth <= 4 and a.n_leaves <= 16
    assert report["depth"] == a.depth and report["n_leaves"] == a.n_leaves
    assert a.to_json() == b.to_json()
    assert (
        0.0 <= report["fidelity"] <= 1.0
        and report["fidelity"] > report["fidelity_majority_baseline"]
    )


@pytest.mark.parametrize("seed", [0, 1])  # gini fits seed 0's data better, entropy seed 1's
def test_best_criterion_keeps_the_tree_that_fits_its_training_targets_better(seed):
    data = _random_dataset(seed=seed, n_traj=80)
    single = {c: fit_distilled_tree(data, NAMES6, SKILLS4, DistillConfig(
        dc_threshold=None, max_depth=2, criterion=c)) for c in ("gini", "entropy")}
    agreement = {c: r["train_agreement"] for c, (_, r) in single.items()}
    assert agreement["gini"] != agreement["entropy"]
    winner = max(agreement, key=agreement.__getitem__)
    tree, report = fit_distilled_tree(data, NAMES6, SKILLS4,
                                      DistillConfig(dc_threshold=None, max_depth=2))
    assert report["criterion"] == winner == tree.estimator.criterion
    assert report["criterion_train_agreement"] == agreement
    assert report["train_agreement"] == agreement[winner]
    assert tree.to_json() == single[winner][0].to_json()
    assert report["fidelity"] == single[winner][1]["fidelity"]
    assert single["gini"][1]["criterion_train_agreement"] == {"gini": agreement["gini"]}


def test_best_criterion_breaks_a_tie_toward_gini():
    states = [np.array([[0.1], [0.9]]), np.array([[0.2], [0.8]]), np.array([[0.3], [0.7]])]
    labels = [np.array([0, 1])] * 3
    data = HighLevelDataset.from_trajectories(states, labels, [3, 3, 3])
    _, report = fit_distilled_tree(data, ["x"], ["a", "b"],
                                   DistillConfig(dc_threshold=None, heldout_fraction=0.0))
    assert report["criterion_train_agreement"] == {"gini": 1.0, "entropy": 1.0}
    assert report["criterion"] == "gini"


def test_predict_takes_full_states_and_selects_used_columns():
    data = _random_dataset()
    tree, _ = fit_distilled_tree(data, NAMES6, SKILLS4, DistillConfig(dc_threshold=None))
    x = np.random.default_rng(2).random((300, 6))
    used = np.ascontiguousarray(x[:, [0, 1, 2, 4, 5]].astype(np.float32))
    expected = tree.estimator.predict(used, check_input=False)
    np.testing.assert_array_equal(tree.predict(x), expected)
    assert tree.act(x[0]) == int(expected[0])
    assert tree.predict(x).dtype == np.int64
    with pytest.raises(SkillTreeError, match="expected states with 6 features"):
        tree.predict(x[:, :5])


def test_estimator_is_a_sklearn_tree_with_the_callers_feature_names():
    data = _random_dataset()
    tree, _ = fit_distilled_tree(data, NAMES6, SKILLS4, DistillConfig(dc_threshold=None))
    assert isinstance(tree.estimator, DecisionTreeClassifier)
    assert list(tree.estimator.feature_names_in_) == tree.used_feature_names


def test_json_round_trip_gives_an_identical_sklearn_tree(tmp_path):
    data = _random_dataset(n_traj=80)
    tree, _ = fit_distilled_tree(data, NAMES6, SKILLS4, DistillConfig(dc_threshold=None))
    path = tmp_path / "tree.json"
    tree.save(path)
    assert "pickle" not in path.read_text()
    loaded = DistilledTree.load(path)

    assert isinstance(loaded.estimator, DecisionTreeClassifier)
    assert list(loaded.estimator.feature_names_in_) == tree.used_feature_names
    assert loaded.to_json() == tree.to_json()
    assert loaded.n_leaves == tree.n_leaves and loaded.depth == tree.depth
    x = np.random.default_rng(3).normal(0.5, 0.5, size=(5000, 6))
    np.testing.assert_array_equal(loaded.predict(x), tree.predict(x))
    np.testing.assert_array_equal(loaded.predict_proba(x), tree.predict_proba(x))
    np.testing.assert_array_equal(loaded.apply(x), tree.apply(x))
    assert (loaded.decision_path(x) != tree.decision_path(x)).nnz == 0
    names = tree.used_feature_names
    assert export_text(loaded.estimator, feature_names=names) == export_text(
        tree.estimator, feature_names=names
    )
    # sklearn's own validated predict path works on the rebuilt estimator too.
    with pytest.warns(UserWarning, match="feature names"):
        direct = loaded.estimator.predict(x[:, loaded.used_columns])
    np.testing.assert_array_equal(direct, tree.predict(x))


def test_load_rejects_corrupt_json(tmp_path):
    data = _random_dataset(n_traj=20)
    tree, _ = fit_distilled_tree(data, NAMES6, SKILLS4, DistillConfig(dc_threshold=None))
    d = tree.to_json()
    bad = dict(d, threshold=d["threshold"][:-1])
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    with pytest.raises(ArtifactError, match="threshold has shape"):
        DistilledTree.load(path)
    path.write_text(json.dumps(dict(d, format="something else")))
    with pytest.raises(ArtifactError, match="format"):
        DistilledTree.load(path)
    path.write_text("[1, 2]")
    with pytest.raises(ArtifactError, match="not a distilled tree"):
        DistilledTree.load(path)


def test_fit_input_errors():
    data = _random_dataset(n_traj=10)
    with pytest.raises(SkillTreeError, match="6 features but 5 feature names"):
        fit_distilled_tree(data, NAMES6[:5], SKILLS4, DistillConfig())
    with pytest.raises(SkillTreeError, match="only 3 skill names"):
        fit_distilled_tree(data, NAMES6, SKILLS4[:3], DistillConfig(dc_threshold=None))
    one = data.select_trajectories(np.array([0]))
    with pytest.raises(DatasetError, match="cannot be split"):
        fit_distilled_tree(one, NAMES6, SKILLS4, DistillConfig(dc_threshold=None))
    _, report = fit_distilled_tree(
        one, NAMES6, SKILLS4, DistillConfig(dc_threshold=None, heldout_fraction=0.0)
    )
    assert report["fidelity"] is None and report["n_heldout_states"] == 0


def test_config_rejects_bad_values_in_one_line():
    assert DistillConfig().max_depth == 6 and DistillConfig().dc_threshold == 2
    with pytest.raises(SkillTreeError, match="heldout_fraction must be in"):
        DistillConfig(heldout_fraction=1.0)
    with pytest.raises(SkillTreeError, match="labels must be most_likely or sampled"):
        DistillConfig(labels="argmax")
    with pytest.raises(
        SkillTreeError, match="max_depth must be >= 1, got 0; min_samples_leaf must be >= 1"
    ):
        DistillConfig(max_depth=0, min_samples_leaf=0)
    with pytest.raises(SkillTreeError, match="dagger_rounds must be >= 0, got -1; "
                                             "dagger_episodes must be >= 1, got 0"):
        DistillConfig(dagger_rounds=-1, dagger_episodes=0)


def test_concatenate_shifts_trajectory_ids_and_keeps_probs_only_if_all_have_them():
    a = HighLevelDataset.from_trajectories([np.zeros((2, 2)), np.ones((1, 2))],
                                           [np.array([0, 1]), np.array([1])], [3, 0],
                                           [np.full((2, 2), 0.5), np.full((1, 2), 0.5)])
    b = HighLevelDataset.from_trajectories([np.full((3, 2), 2.0)], [np.array([1, 1, 0])], [4],
                                           [np.tile([0.2, 0.8], (3, 1))])
    ab = HighLevelDataset.concatenate([a, b])
    np.testing.assert_array_equal(ab.trajectory_ids, [0, 0, 1, 2, 2, 2])
    np.testing.assert_array_equal(ab.completed, [3, 0, 4])
    np.testing.assert_array_equal(ab.labels, [0, 1, 1, 1, 1, 0])
    assert ab.policy_probs.shape == (6, 2)
    no_probs = HighLevelDataset.from_trajectories([np.zeros((1, 2))], [np.array([0])], [1])
    assert HighLevelDataset.concatenate([a, no_probs]).policy_probs is None
    with pytest.raises(DatasetError, match="no datasets"):
        HighLevelDataset.concatenate([])


def _region_dataset(lo: float, hi: float, n_traj: int, completed: int, seed: int
                    ) -> HighLevelDataset:
    """One feature x in [lo, hi); the "policy" picks skill 1 iff x > 0.5, skill 0 otherwise."""
    rng = np.random.default_rng(seed)
    states = [rng.uniform(lo, hi, (10, 1)) for _ in range(n_traj)]
    labels = [(s[:, 0] > 0.5).astype(np.int64) for s in states]
    return HighLevelDataset.from_trajectories(states, labels, [completed] * n_traj)


def test_extra_states_join_training_uncleaned_and_never_enter_fidelity():
    # The policy's own roll-outs only visit x < 0.5 (always skill 0): a plain fit is a single
    # leaf. Extra states at x > 0.5 labelled 1 come from failed roll-outs (completed 0) yet
    # must be fitted despite dc_threshold = 2, while fidelity stays on the policy's held-out
    # trajectories, where both trees are right.
    policy = _region_dataset(0.0, 0.5, 20, completed=3, seed=0)
    extra = _region_dataset(0.5, 1.0, 5, completed=0, seed=1)
    cfg = DistillConfig(dc_threshold=2, max_depth=3)
    plain, rep0 = fit_distilled_tree(policy, ["x"], ["a", "b"], cfg)
    tree, rep = fit_distilled_tree(policy, ["x"], ["a", "b"], cfg, extra=extra)
    probe = np.array([[0.2], [0.8]])
    np.testing.assert_array_equal(plain.predict(probe), [0, 0])
    np.testing.assert_array_equal(tree.predict(probe), [0, 1])
    assert rep["n_extra_states"] == 50 and rep0["n_extra_states"] == 0
    assert rep["n_train_states"] == rep0["n_train_states"] + 50
    assert rep["n_heldout_states"] == rep0["n_heldout_states"] == 40
    assert rep["fidelity"] == rep0["fidelity"] == 1.0
    with pytest.raises(SkillTreeError, match="extra states have 2 features but 1"):
        fit_distilled_tree(policy, ["x"], ["a", "b"], cfg,
                           extra=HighLevelDataset.from_trajectories(
                               [np.zeros((1, 2))], [np.array([0])], [0]))


def test_dagger_labels_the_trees_own_states_and_reports_each_acting_tree():
    # The tree acts: a state it maps to skill 0 stays at x < 0.5, skill 1 moves it to x > 0.5.
    # The policy's data never reaches x > 0.5, so only DAgger's roll-outs can teach skill 1 there.
    policy = _region_dataset(0.0, 0.5, 20, completed=3, seed=0)
    acting = []

    def rollout(tree: DistilledTree, r: int) -> HighLevelDataset:
        # Visited states cover [0, 1); "completed" counts the tree's right choices per episode.
        acting.append(tree)
        states = [np.random.default_rng(100 * r + i).uniform(0, 1, (10, 1)) for i in range(10)]
        labels = [(s[:, 0] > 0.5).astype(np.int64) for s in states]
        right = [int(np.sum(tree.predict(s) == lab)) for s, lab in zip(states, labels, strict=True)]
        return HighLevelDataset.from_trajectories(states, labels, right)

    cfg = DistillConfig(dc_threshold=2, max_depth=3, dagger_rounds=2)
    tree, rep = distill_with_dagger(policy, ["x"], ["a", "b"], cfg, rollout)
    # Two learning rounds, then the selection roll-out of the last refit (nothing added).
    assert len(acting) == 3 and [r["round"] for r in rep["dagger"]] == [1, 2, 3]
    plain, plain_report = fit_distilled_tree(policy, ["x"], ["a", "b"], cfg)
    probe = np.linspace(0.01, 0.99, 50)[:, None]
    np.testing.assert_array_equal(acting[0].predict(probe), plain.predict(probe))
    first, second, selection = rep["dagger"]
    # Round 1's tree (the plain fit, always skill 0) is right only where x <= 0.5.
    assert 0.3 < first["on_tree_fidelity"] < 0.7 and first["acting_tree_leaves"] == 1
    assert second["on_tree_fidelity"] > 0.95
    assert second["acting_tree_acs"] > first["acting_tree_acs"]
    assert first["states_added"] == second["states_added"] == 100
    assert selection["states_added"] == 0
    assert rep["n_extra_states"] == 200 and rep["dagger_rounds"] == 2
    assert rep["dagger_selected_round"] in (1, 2)  # both refits are right everywhere: ties
    np.testing.assert_array_equal(tree.predict(np.array([[0.2], [0.8]])), [0, 1])
    # A caller that already holds the plain fit passes it as `start`: nothing changes.
    again, rep_again = distill_with_dagger(policy, ["x"], ["a", "b"], cfg, rollout,
                                           start=(plain, plain_report))
    np.testing.assert_array_equal(again.predict(probe), tree.predict(probe))
    assert rep_again["dagger"] == rep["dagger"] and len(acting) == 6
    none, rep0 = distill_with_dagger(policy, ["x"], ["a", "b"],
                                     DistillConfig(dc_threshold=2, max_depth=3, dagger_rounds=0),
                                     rollout)
    assert rep0["dagger"] == [] and len(acting) == 6 and rep0["dagger_selected_round"] == 0
    np.testing.assert_array_equal(none.predict(probe), plain.predict(probe))


def test_dagger_keeps_the_round_whose_own_rollouts_scored_best():
    # Round r's roll-outs score the tree of round r-1; scores 1, 3, 2 for rounds 1-3 mean the
    # refit after round 1 (which acted in round 2) is kept, not the last refit (round 3's
    # selection roll-out). Each round visits another region, so the three trees differ.
    policy = _region_dataset(0.0, 0.5, 20, completed=3, seed=0)
    acting: list[DistilledTree] = []
    scores = {1: 1, 2: 3, 3: 2}

    def rollout(tree: DistilledTree, r: int) -> HighLevelDataset:
        acting.append(tree)
        lo = 0.5 + 0.15 * (r - 1)
        states = [np.random.default_rng(10 * r + i).uniform(lo, lo + 0.15, (10, 1))
                  for i in range(5)]
        labels = [np.full(10, r % 2, dtype=np.int64) for _ in states]
        return HighLevelDataset.from_trajectories(states, labels, [scores[r]] * 5)

    cfg = DistillConfig(dc_threshold=2, max_depth=4, dagger_rounds=2)
    tree, rep = distill_with_dagger(policy, ["x"], ["a", "b"], cfg, rollout)
    assert [r["acting_tree_acs"] for r in rep["dagger"]] == [1.0, 3.0, 2.0]
    assert rep["dagger_selected_round"] == 1 and rep["n_extra_states"] == 50
    probe = np.linspace(0.01, 0.99, 99)[:, None]
    np.testing.assert_array_equal(tree.predict(probe), acting[1].predict(probe))
    assert not np.array_equal(acting[1].predict(probe), acting[2].predict(probe))
    last, rep_last = distill_with_dagger(policy, ["x"], ["a", "b"],
                                         DistillConfig(dc_threshold=2, max_depth=4,
                                                       dagger_rounds=2, dagger_select=False),
                                         rollout)
    assert len(rep_last["dagger"]) == 2 and rep_last["dagger_selected_round"] == 2
    np.testing.assert_array_equal(last.predict(probe), acting[2].predict(probe))  # same fits
    assert rep_last["n_extra_states"] == 100


def test_effective_dc_threshold_lowers_until_enough_trajectories_pass():
    completed = np.array([3, 2, 2, 1, 1, 1, 1, 0, 0, 0])  # 10 roll-outs
    assert effective_dc_threshold(completed, 2, 0.1) == 2  # one of 10 > 2: exactly 10%
    assert effective_dc_threshold(completed, 2, 0.2) == 1  # > 1 keeps 3 >= 2
    assert effective_dc_threshold(completed, 2, 0.3) == 1
    assert effective_dc_threshold(completed, 2, 0.5) == 0  # > 0 keeps 7 >= 5
    assert effective_dc_threshold(completed, 2, 0.8) == -1  # every trajectory
    assert effective_dc_threshold(np.array([1, 1, 0]), 2, 0.0) == 0  # none > 2: keep the best
    with pytest.raises(SkillTreeError, match="dc_min_fraction must be in"):
        DistillConfig(dc_min_fraction=1.5)


def test_save_load_round_trip_and_decision_index(tmp_path):
    probs = np.full((5, 2), 0.5)
    data = HighLevelDataset(states=np.arange(10.0).reshape(5, 2), labels=[0, 1, 1, 0, 1],
                            trajectory_ids=[0, 0, 1, 1, 1], completed=[2, 3],
                            policy_probs=probs)
    data.save(tmp_path / "r.safetensors")
    back = HighLevelDataset.load(tmp_path / "r.safetensors")
    for name in ("states", "labels", "trajectory_ids", "completed", "policy_probs"):
        np.testing.assert_array_equal(getattr(back, name), getattr(data, name))
    assert back.decision_index().tolist() == [0, 1, 0, 1, 2]
    bare = HighLevelDataset(states=data.states, labels=data.labels,
                            trajectory_ids=data.trajectory_ids, completed=data.completed)
    bare.save(tmp_path / "b.safetensors")  # no policy_probs: none written, none read back
    assert HighLevelDataset.load(tmp_path / "b.safetensors").policy_probs is None
