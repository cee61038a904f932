"""The trees one set of roll-outs gives: the paper's D and DC+D exactly (gini, the threshold never
lowered, n/a with the reason when too few pass), ours beside them, and the depth sweep."""

from __future__ import annotations

import numpy as np
import pytest

from skilltree.cli import parse_config
from skilltree.distill import (
    DAGGER,
    OURS_D,
    OURS_DCD,
    PAPER_D,
    PAPER_DCD,
    DistillConfig,
    DistilledTree,
    HighLevelDataset,
    depth_trees,
    fit_depth_sweep,
    fit_distilled_tree,
    fit_trees,
    min_trajectories_to_split,
    ours_trees,
    paper_settings,
)
from skilltree.errors import SkillTreeError
from tests.distill.rollouts import NAMES6, SKILLS4, random_dataset

NAMES, SKILLS = NAMES6, SKILLS4


def _rollouts(completed, seed: int = 0) -> HighLevelDataset:
    """One trajectory per entry of `completed` (`random_dataset`'s policy)."""
    return random_dataset(seed=seed, completed=completed)


def _no_dagger(**kw) -> DistillConfig:
    return DistillConfig(dagger_rounds=0, **kw)


def _by_name(fitted):
    return {f.spec.name: f for f in fitted}


def test_the_papers_dcd_never_lowers_its_threshold_and_says_why_while_ours_falls_back():
    # 40 roll-outs; only one completed more than 2 subtasks, 9 more completed exactly 2.
    completed = [3] + [2] * 9 + [1] * 10 + [0] * 20
    data = _rollouts(completed)
    fitted = _by_name(fit_trees(data, NAMES, SKILLS, _no_dagger(dc_threshold=2)))
    assert list(fitted) == [PAPER_D.name, PAPER_DCD.name, OURS_D.name, OURS_DCD.name]
    paper = fitted[PAPER_DCD.name]
    assert paper.tree is None
    assert paper.unavailable == ("1 of 40 roll-outs completed more than 2 subtasks (best 3); "
                                 "fitting and holding out needs 2; the paper's threshold is not "
                                 "lowered")
    assert paper.report["dc_threshold_used"] == 2 and paper.report["n_trajectories_kept"] == 1
    assert paper.report["criterion"] == "gini" and paper.report["paper"] is True
    # Ours: fewer than 10% pass "> 2", so it keeps "> 1" (10 of 40) and is fitted.
    ours = fitted[OURS_DCD.name]
    assert ours.tree is not None and ours.unavailable is None
    assert ours.report["dc_threshold_used"] == 1 and ours.report["dc_threshold_configured"] == 2
    assert ours.report["n_trajectories_kept"] == 10 and ours.report["paper"] is False
    # The depth sweep uses the paper's settings: n/a at every depth, for the same reason.
    depths = fit_depth_sweep(data, NAMES, SKILLS, _no_dagger(dc_threshold=2))
    assert [f.spec.depth for f in depths] == [1, 2, 3, 4, 5, 6]
    assert all(f.tree is None and f.unavailable == paper.unavailable for f in depths)


def test_zero_passing_rollouts_leave_the_paper_row_na_and_ours_keeps_everything():
    data = _rollouts([1, 0, 1, 0, 2, 0, 1, 1])
    fitted = _by_name(fit_trees(data, NAMES, SKILLS, _no_dagger(dc_threshold=2)))
    assert fitted[PAPER_DCD.name].tree is None
    assert fitted[PAPER_DCD.name].unavailable.startswith("0 of 8 roll-outs completed more than 2")
    assert fitted[OURS_DCD.name].report["dc_threshold_used"] == 1  # 10% of 8 rounds up to 1
    assert fitted[PAPER_D.name].tree is not None


def test_the_papers_dcd_keeps_exactly_the_rollouts_above_the_presets_threshold():
    completed = [3, 4, 2, 3, 1, 3, 0, 4, 3, 2] * 4  # 24 of 40 complete more than 2
    data = _rollouts(completed)
    for threshold in (2, 1):  # Kitchen-like and Office-like presets
        fitted = _by_name(fit_trees(data, NAMES, SKILLS, _no_dagger(dc_threshold=threshold)))
        report = fitted[PAPER_DCD.name].report
        assert report["n_trajectories_kept"] == sum(c > threshold for c in completed)
        assert report["dc_threshold_used"] == threshold
        assert fitted[PAPER_D.name].report["n_trajectories_kept"] == 40


def test_the_papers_rows_use_gini_and_most_likely_labels_whatever_ours_are_set_to():
    data = _rollouts([3, 4, 2, 3, 1, 3, 0, 4, 3, 2] * 4, seed=1)
    cfg = _no_dagger(dc_threshold=2, criterion="entropy", labels="sampled", min_samples_leaf=7)
    fitted = _by_name(fit_trees(data, NAMES, SKILLS, cfg))
    for name, cleaned in ((PAPER_D.name, None), (PAPER_DCD.name, 2)):
        f = fitted[name]
        assert f.report["criterion"] == "gini" == f.tree.estimator.criterion
        assert f.report["labels"] == "most_likely" and f.tree.estimator.min_samples_leaf == 1
        direct, _ = fit_distilled_tree(data, NAMES, SKILLS, DistillConfig(dc_threshold=cleaned,
                                                                          criterion="gini"))
        assert f.tree.to_json() == direct.to_json()
    # Our rows are named after the criterion they were fitted with, not after the default.
    ours = ours_trees(cfg)
    assert [t.name for t in ours] == ["D (ours: entropy criterion)",
                                      "DC+D (ours: entropy criterion, threshold fallback)"]
    assert list(fitted) == [PAPER_D.name, PAPER_DCD.name, *(t.name for t in ours)]
    for name in (t.name for t in ours):
        f = fitted[name]
        assert f.report["criterion"] == "entropy" and f.report["labels"] == "sampled"
        assert f.tree.estimator.min_samples_leaf == 7
    # criterion="best" changes our trees only: the paper's are the same trees as above.
    best = _by_name(fit_trees(data, NAMES, SKILLS, _no_dagger(dc_threshold=2, criterion="best")))
    for name in (PAPER_D.name, PAPER_DCD.name):
        assert best[name].tree.to_json() == fitted[name].tree.to_json()
    assert set(best[OURS_D.name].report["criterion_train_agreement"]) == {"gini", "entropy"}
    assert ours_trees(DistillConfig()) == (OURS_D, OURS_DCD)
    # DAgger starts from our DC+D under its own name.
    dagger = _by_name(fit_trees(data, NAMES, SKILLS,
                                DistillConfig(dc_threshold=2, criterion="gini", dagger_rounds=1,
                                              dagger_episodes=4),
                                lambda tree, r: _rollouts([3, 2, 4, 3], seed=60 + r)))
    assert "DC+D (ours: gini criterion, threshold fallback)" in dagger
    assert dagger[DAGGER.name].tree is not None


def test_dagger_starts_from_our_dcd_and_is_na_when_it_is():
    data = _rollouts([3] + [2] * 9 + [0] * 10)
    calls = []

    def rollout(tree: DistilledTree, r: int) -> HighLevelDataset:
        calls.append(tree)
        return _rollouts([1] * 4, seed=50 + r)

    cfg = DistillConfig(dc_threshold=2, dagger_rounds=1, dagger_episodes=4)
    fitted = _by_name(fit_trees(data, NAMES, SKILLS, cfg, rollout))
    assert list(fitted)[-1] == DAGGER.name
    assert calls[0].to_json() == fitted[OURS_DCD.name].tree.to_json()  # round 1 acts with it
    assert fitted[DAGGER.name].report["dc_threshold_used"] == 1
    # One roll-out cannot be split to fit and hold out: ours is n/a too, and DAgger says so
    # instead of starting.
    lone = fit_trees(_rollouts([3]), NAMES, SKILLS, cfg, rollout)
    assert _by_name(lone)[DAGGER.name].unavailable == (
        f"its start tree, {OURS_DCD.name}, is n/a: 1 of 1 roll-outs completed more than 2 "
        "subtasks (best 3); fitting and holding out needs 2")
    with pytest.raises(SkillTreeError, match="no roll-out function"):
        fit_trees(data, NAMES, SKILLS, cfg)


def test_depth_sweep_fits_the_papers_dcd_at_each_depth_on_the_same_rollouts():
    data = _rollouts([3, 4, 2, 3, 1, 3, 0, 4, 3, 2] * 6, seed=2)
    cfg = _no_dagger(dc_threshold=2, criterion="best")
    depths = fit_depth_sweep(data, NAMES, SKILLS, cfg)
    assert [f.spec.depth for f in depths] == [1, 2, 3, 4, 5, 6]
    leaves = [f.tree.n_leaves for f in depths]
    assert all(n <= 2 ** f.spec.depth and f.tree.depth <= f.spec.depth
               for n, f in zip(leaves, depths, strict=True))
    assert leaves == sorted(leaves) and leaves[0] == 2 and leaves[-1] > leaves[2]
    assert {f.report["n_trajectories_kept"] for f in depths} == {36}  # the same cleaned set
    assert {f.report["criterion"] for f in depths} == {"gini"}
    assert all(f.report["fidelity"] is not None for f in depths)
    # The deepest is the paper's DC+D itself (same depth budget, data, criterion, seed).
    paper = _by_name(fit_trees(data, NAMES, SKILLS, cfg))[PAPER_DCD.name]
    assert depths[-1].tree.decision_signature() == paper.tree.decision_signature()
    assert depths[0].tree.decision_signature() != paper.tree.decision_signature()
    assert depth_trees(_no_dagger(depth_sweep=(3, 1))) == tuple(
        t for t in depth_trees(cfg) if t.depth in (1, 3))
    assert fit_depth_sweep(data, NAMES, SKILLS, _no_dagger(depth_sweep=())) == []


def test_decision_signature_ignores_how_a_tree_was_fitted_not_what_it_decides():
    # Two well separated regions: any depth budget >= 1 gives the same single split.
    states = [np.array([[0.1], [0.2], [0.8], [0.9]])] * 6
    labels = [np.array([0, 0, 1, 1])] * 6
    data = HighLevelDataset.from_trajectories(states, labels, [3] * 6)
    shallow, _ = fit_distilled_tree(data, ["x"], ["a", "b"],
                                    DistillConfig(dc_threshold=None, max_depth=1))
    deep, _ = fit_distilled_tree(data, ["x"], ["a", "b"],
                                 DistillConfig(dc_threshold=None, max_depth=6,
                                               criterion="entropy"))
    assert shallow.to_json() != deep.to_json()  # other params and impurities
    assert shallow.decision_signature() == deep.decision_signature()
    flipped = [np.array([1, 1, 0, 0])] * 6
    other, _ = fit_distilled_tree(HighLevelDataset.from_trajectories(states, flipped, [3] * 6),
                                  ["x"], ["a", "b"], DistillConfig(dc_threshold=None))
    assert other.decision_signature() != shallow.decision_signature()
    assert DistilledTree.from_json(deep.to_json()).decision_signature() == deep.decision_signature()


def test_min_trajectories_to_split_matches_the_split():
    assert [min_trajectories_to_split(f) for f in (0.0, 0.2, 0.5, 0.8)] == [1, 2, 2, 3]
    for f in (0.0, 0.2, 0.5, 0.8):
        need = min_trajectories_to_split(f)
        data = _rollouts([3] * need)
        train, held = data.split_by_trajectory(f, np.random.default_rng(0))
        assert train.n_trajectories >= 1
        if need > 1:
            with pytest.raises(Exception, match="cannot be split"):
                _rollouts([3] * (need - 1)).split_by_trajectory(f, np.random.default_rng(0))


def test_paper_settings_keep_depth_split_and_seed():
    cfg = DistillConfig(max_depth=5, heldout_fraction=0.3, seed=9, criterion="entropy",
                        labels="sampled", min_samples_leaf=4, dc_min_fraction=0.5)
    paper = paper_settings(cfg)
    assert (paper.criterion, paper.labels, paper.min_samples_leaf) == ("gini", "most_likely", 1)
    assert (paper.max_depth, paper.heldout_fraction, paper.seed) == (5, 0.3, 9)
    assert paper_settings(cfg, depth=2).max_depth == 2
    with pytest.raises(SkillTreeError, match="depth_sweep must hold distinct depths >= 1"):
        DistillConfig(depth_sweep=(1, 1))
    with pytest.raises(SkillTreeError, match="depth_sweep"):
        DistillConfig(depth_sweep=(0, 2))


def test_the_depth_sweep_is_set_from_the_command_line():
    assert parse_config("distill", ["--budget", "tiny"]).distill.depth_sweep == (1, 2, 3, 4, 5, 6)
    args = ["--budget", "tiny", "--distill.depth-sweep", "--seed", "3"]
    assert parse_config("distill", args).distill.depth_sweep == ()  # empty: fit none
    assert parse_config("distill", ["--distill.depth-sweep", "2", "4"]).distill.depth_sweep == (
        2, 4)
    with pytest.raises(SkillTreeError, match="depth-sweep: expected an integer, got 'x'"):
        parse_config("distill", ["--distill.depth-sweep", "x"])
