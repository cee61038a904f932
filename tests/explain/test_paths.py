"""Decision-path explanations agree with sklearn's own `decision_path`, node by node."""

from __future__ import annotations

import re

import numpy as np
import pytest

from skilltree.distill import DistillConfig, HighLevelDataset, fit_distilled_tree
from skilltree.explain.paths import decision_path_text, decision_steps, format_comparison

LINE = re.compile(r"^node (\d+): (\w+) = (\S+) (<=|>) (\S+), so go (left|right)$")
LEAF = re.compile(r"^leaf (\d+) \(n = (\d+) training states, (\d+)% of them .*\): choose (.+)$")


def _small_tree():
    """x in {0.1, 0.2} -> a, 0.6 -> b, 0.9 -> c: root x <= 0.4, then x <= 0.75 on the right."""
    x = np.array([0.1, 0.2, 0.1, 0.2, 0.6, 0.6, 0.9, 0.9])
    data = HighLevelDataset(
        np.stack([x, np.full(8, 5.0)], axis=1),  # the second feature is constant: dropped
        np.array([0, 0, 0, 0, 1, 1, 2, 2]),
        np.arange(8) % 2,
        np.array([3, 3]),
    )
    cfg = DistillConfig(dc_threshold=None, heldout_fraction=0.0)
    tree, _ = fit_distilled_tree(data, ["x", "goal"], ["a", "b", "c"], cfg)
    return tree


def _random_tree():
    rng = np.random.default_rng(0)
    states = rng.random((3000, 5))
    labels = (states[:, 0] > 0.3).astype(int) + (states[:, 1] > 0.6) + 2 * (states[:, 2] > 0.5)
    labels = np.where(rng.random(3000) < 0.2, rng.integers(0, 5, 3000), labels)
    data = HighLevelDataset(states, labels, np.arange(3000) // 30, np.full(100, 3))
    names = ["microwave_angle", "kettle_x", "burner", "light", "slide"]
    tree, _ = fit_distilled_tree(
        data, names, [f"skill {k}" for k in range(5)], DistillConfig(dc_threshold=None)
    )
    return tree


def test_format_comparison_hand_cases():
    assert format_comparison(0.12, 0.85) == "0.12 <= 0.85"
    assert format_comparison(0.8501, 0.85) == "0.8501 > 0.85"  # not "0.85 > 0.85"
    assert format_comparison(0.85, 0.85) == "0.85 <= 0.85"
    assert format_comparison(-3.0, -2.5) == "-3 <= -2.5"
    assert format_comparison(0.4000000059604645, 0.4000000134110451) == (
        "0.400000006 <= 0.400000013"
    )


def test_decision_path_text_hand_case():
    tree = _small_tree()
    assert decision_path_text(tree, np.array([0.3, 5.0])) == [
        "node 0: x = 0.3 <= 0.4, so go left",
        "leaf 1 (n = 4 training states, 100% of them labelled with this skill): choose a",
    ]
    assert decision_path_text(tree, np.array([0.8, -1.0]), ["opens", "moves", "turns"]) == [
        "node 0: x = 0.8 > 0.4, so go right",
        "node 2: x = 0.8 > 0.75, so go right",
        "leaf 4 (n = 2 training states, 100% of them labelled with this skill): choose c (turns)",
    ]
    # 0.4 as float32 lies just below the threshold (the midpoint of float32 0.2 and 0.6).
    assert decision_path_text(tree, np.array([0.4, 5.0]))[0] == (
        "node 0: x = 0.400000006 <= 0.400000013, so go left"
    )


def _check_against_sklearn(tree, state):
    lines = decision_path_text(tree, state)
    est = tree.estimator
    t = est.tree_
    path_nodes = sorted(tree.decision_path(state).indices.tolist())  # ids grow along a path
    leaf = int(tree.apply(state)[0])
    x = tree.used_inputs(state)[0]
    nodes = []
    for line, next_node in zip(lines[:-1], path_nodes[1:], strict=True):
        m = LINE.match(line)
        assert m, line
        node, feature, _, op, _, direction = m.groups()
        node = int(node)
        nodes.append(node)
        assert feature == tree.used_feature_names[t.feature[node]]
        goes_left = bool(x[t.feature[node]] <= t.threshold[node])
        assert (op == "<=") == goes_left
        assert direction == ("left" if goes_left else "right")
        expected_child = t.children_left[node] if goes_left else t.children_right[node]
        assert expected_child == next_node
    assert nodes == path_nodes[:-1]
    m = LEAF.match(lines[-1])
    assert m, lines[-1]
    assert int(m.group(1)) == leaf == path_nodes[-1]
    assert int(m.group(2)) == t.n_node_samples[leaf]
    assert m.group(4) == tree.skill_names[int(tree.predict(state)[0])]


def test_decision_path_text_matches_sklearn_decision_path_on_random_states():
    tree = _random_tree()
    assert tree.depth == 6
    rng = np.random.default_rng(1)
    for state in rng.random((200, 5)):
        _check_against_sklearn(tree, state)


def test_decision_path_text_matches_sklearn_at_the_thresholds():
    # States on and one float32 step either side of every threshold: where rounding would bite.
    tree = _random_tree()
    t = tree.estimator.tree_
    base = np.full(5, 0.5)
    for node in np.flatnonzero(t.children_left != -1):
        thr = np.float32(t.threshold[node])
        column = tree.used_columns[t.feature[node]]
        for value in (np.nextafter(thr, np.float32(-1)), thr, np.nextafter(thr, np.float32(2))):
            state = base.copy()
            state[column] = value
            _check_against_sklearn(tree, state)


def test_decision_steps_fields():
    tree = _small_tree()
    steps, leaf = decision_steps(tree, np.array([0.7, 5.0]))
    assert leaf == 3
    assert [(s.node, s.feature, s.went_left, s.child) for s in steps] == [
        (0, "x", False, 2),
        (2, "x", True, 3),
    ]
    assert steps[1].value == pytest.approx(0.7) and steps[1].threshold == pytest.approx(0.75)
