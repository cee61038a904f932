"""The report's tree data is sklearn's fitted tree, node for node."""

from __future__ import annotations

import numpy as np
import pytest

from skilltree.distill import DistilledTree
from skilltree.errors import SkillTreeError
from skilltree.report.tree_view import iter_nodes, tree_view


@pytest.mark.parametrize(("seed", "depth"), [(0, 1), (1, 3), (2, 6)])
def test_nodes_match_the_fitted_sklearn_arrays(tmp_path, fit_tree, descriptions, seed, depth):
    fitted, _, _ = fit_tree(seed, depth)
    fitted.save(tmp_path / "tree.json")
    tree = DistilledTree.load(tmp_path / "tree.json")  # the report reads trees from disk
    t = tree.estimator.tree_
    nodes = list(iter_nodes(tree_view(tree, descriptions)))
    assert sorted(n.id for n in nodes) == list(range(t.node_count))
    assert sum(n.is_leaf for n in nodes) == tree.n_leaves
    assert max(n.depth for n in nodes) == tree.depth
    for n in nodes:
        assert n.n_samples == t.n_node_samples[n.id]
        if n.is_leaf:
            assert t.children_left[n.id] == -1 and n.feature is None and n.rule == ""
            assert n.description == descriptions[n.skill]
            continue
        assert n.feature_index == t.feature[n.id]
        assert n.threshold == t.threshold[n.id]
        assert n.feature == tree.used_feature_names[t.feature[n.id]]
        assert n.rule == f"{n.feature} <= {t.threshold[n.id]:.4g}"
        yes, no = n.children
        assert (yes.id, no.id) == (t.children_left[n.id], t.children_right[n.id])
        assert yes.depth == no.depth == n.depth + 1
        assert yes.n_samples + no.n_samples == n.n_samples


def test_leaf_samples_sum_to_the_root_and_leaf_skills_are_what_the_tree_predicts(fit_tree):
    tree, _, states = fit_tree(3, 5)
    root = tree_view(tree)
    by_id = {n.id: n for n in iter_nodes(root)}
    assert sum(n.n_samples for n in by_id.values() if n.is_leaf) == root.n_samples
    assert root.n_samples == int(tree.estimator.tree_.n_node_samples[0])
    leaves, predicted = tree.apply(states), tree.predict(states)
    for leaf, skill in zip(leaves, predicted, strict=True):
        assert by_id[int(leaf)].is_leaf and by_id[int(leaf)].skill == skill
        assert by_id[int(leaf)].skill_name == f"skill {skill}"
    assert all(n.description == "" for n in by_id.values())  # none given


def test_majority_share_is_the_largest_class_fraction(fit_tree):
    tree, _, _ = fit_tree(4, 3)
    values = tree.estimator.tree_.value[:, 0]
    for n in iter_nodes(tree_view(tree)):
        fractions = values[n.id] / values[n.id].sum()
        assert n.share == pytest.approx(float(fractions.max()))
        assert n.skill == int(tree.estimator.classes_[int(np.argmax(fractions))])


def test_wrong_number_of_descriptions_is_refused(fit_tree, descriptions):
    tree, _, _ = fit_tree(0, 2)
    with pytest.raises(SkillTreeError, match="3 skill descriptions for 4 skills"):
        tree_view(tree, descriptions[:3])
