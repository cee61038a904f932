"""Soft decision tree: routing, hard leaves, gradients, explanation and JSON round trip."""

from __future__ import annotations

import itertools
import json
import math

import pytest
import torch

from skilltree.models.soft_tree import SoftDecisionTree


def _random_tree(depth: int, d: int = 5, k: int = 4, seed: int = 0) -> SoftDecisionTree:
    torch.manual_seed(seed)
    tree = SoftDecisionTree(d, k, depth=depth)
    with torch.no_grad():  # spread the routers so paths are far from uniform
        tree.inner_weight.mul_(3.0)
        tree.leaf_logits.normal_(0.0, 2.0)
    return tree


def _set_probs(tree: SoftDecisionTree, p_left: list[float]) -> None:
    """Make every inner node route left with a fixed, input-independent probability."""
    with torch.no_grad():
        tree.inner_weight.zero_()
        tree.inner_bias.copy_(torch.logit(torch.tensor(p_left, dtype=torch.float64)).float())


@pytest.mark.parametrize("depth", [1, 2, 3, 6])
def test_path_probabilities_sum_to_one(depth: int) -> None:
    tree = _random_tree(depth)
    x = torch.randn(64, 5, generator=torch.Generator().manual_seed(depth)) * 3
    mu = tree.path_probabilities(x)
    assert mu.shape == (64, 2**depth)
    assert (mu >= 0).all()
    torch.testing.assert_close(mu.sum(1), torch.ones(64), atol=1e-5, rtol=0)
    probs = tree.probs(x)
    assert probs.shape == (64, 4)
    torch.testing.assert_close(probs.sum(1), torch.ones(64), atol=1e-5, rtol=0)


def test_path_probabilities_and_hard_leaf_match_brute_force() -> None:
    tree = _random_tree(3, seed=1)
    x = torch.randn(32, 5, generator=torch.Generator().manual_seed(7)) * 2
    p = tree.inner_probabilities(x).double()
    brute = torch.ones(32, tree.num_leaves, dtype=torch.float64)
    for leaf in range(tree.num_leaves):
        # Walk up from the leaf node with the breadth-first rule, independently of leaf_path.
        node = leaf + tree.num_inner
        while node > 0:
            parent = (node - 1) // 2
            brute[:, leaf] *= p[:, parent] if node == 2 * parent + 1 else 1 - p[:, parent]
            node = parent
    torch.testing.assert_close(tree.path_probabilities(x).double(), brute, atol=1e-6, rtol=1e-5)
    assert torch.equal(tree.hard_leaf(x, "most_probable"), brute.argmax(1))
    soft = (brute.unsqueeze(-1) * torch.softmax(tree.leaf_logits.double(), -1)).sum(1)
    torch.testing.assert_close(tree.probs(x).double(), soft, atol=1e-6, rtol=1e-5)


def test_depth_one_against_hand_computed_value() -> None:
    tree = SoftDecisionTree(2, 2, depth=1)
    with torch.no_grad():
        tree.inner_weight.copy_(torch.tensor([[1.0, -1.0]]))
        tree.inner_bias.copy_(torch.tensor([0.5]))
        tree.leaf_logits.copy_(torch.tensor([[0.0, math.log(3.0)], [0.0, 0.0]]))
    x = torch.tensor([[1.0, 2.0]])
    # a = 1 - 2 + 0.5 = -0.5, p_left = sigmoid(-0.5) = 0.3775406688;
    # left leaf softmax = (0.25, 0.75), right = (0.5, 0.5)
    # P(0) = 0.5 - 0.25 p = 0.4056148328, P(1) = 0.5943851672
    torch.testing.assert_close(tree.inner_probabilities(x), torch.tensor([[0.3775406688]]))
    torch.testing.assert_close(tree.path_probabilities(x), torch.tensor([[0.3775406688,
                                                                           0.6224593312]]))
    torch.testing.assert_close(tree.probs(x), torch.tensor([[0.4056148328, 0.5943851672]]))
    torch.testing.assert_close(tree(x), torch.log(torch.tensor([[0.4056148328, 0.5943851672]])))
    assert tree.hard_leaf(x, "most_probable").tolist() == [1]
    assert tree.hard_leaf(x, "greedy").tolist() == [1]
    torch.testing.assert_close(tree.hard_log_probs(x), torch.log(torch.tensor([[0.5, 0.5]])))


def test_greedy_differs_from_most_probable_in_constructed_case() -> None:
    tree = SoftDecisionTree(3, 2, depth=2)
    # root left 0.6; node 1 left 0.55 -> leaves 0, 1 = 0.33, 0.27; node 2 left 0.1 -> leaves
    # 2, 3 = 0.04, 0.36. Greedy goes left, left -> leaf 0; the most probable leaf is 3.
    _set_probs(tree, [0.6, 0.55, 0.1])
    x = torch.zeros(1, 3)
    torch.testing.assert_close(tree.path_probabilities(x), torch.tensor([[0.33, 0.27, 0.04, 0.36]]))
    assert tree.hard_leaf(x, "greedy").tolist() == [0]
    assert tree.hard_leaf(x, "most_probable").tolist() == [3]
    with pytest.raises(ValueError, match="rule"):
        tree.hard_leaf(x, "soft")  # type: ignore[arg-type]


def test_greedy_matches_python_descent() -> None:
    tree = _random_tree(4, seed=3)
    x = torch.randn(50, 5, generator=torch.Generator().manual_seed(3))
    p = tree.inner_probabilities(x)
    expected = []
    for b in range(50):
        node = 0
        while node < tree.num_inner:
            node = 2 * node + 1 if p[b, node] > 0.5 else 2 * node + 2
        expected.append(node - tree.num_inner)
    assert tree.hard_leaf(x, "greedy").tolist() == expected


def test_gradients_reach_every_inner_node_and_leaf() -> None:
    tree = _random_tree(4, seed=2)
    with torch.no_grad():
        tree.inner_weight.mul_(0.2)  # keep routing soft so every path carries mass
    x = torch.randn(128, 5, generator=torch.Generator().manual_seed(2))
    target = torch.randint(0, 4, (128,), generator=torch.Generator().manual_seed(5))
    loss = torch.nn.functional.nll_loss(tree.log_probs(x), target)
    loss.backward()
    assert (tree.inner_weight.grad.abs().sum(1) > 0).all()
    assert (tree.inner_bias.grad.abs() > 0).all()
    assert (tree.leaf_logits.grad.abs().sum(1) > 0).all()


def test_default_init_gives_gradient_to_routers() -> None:
    torch.manual_seed(0)
    tree = SoftDecisionTree(4, 3, depth=3)
    x = torch.randn(16, 4)
    tree.log_probs(x)[:, 0].sum().backward()
    assert (tree.inner_bias.grad.abs() > 0).all()


def test_json_round_trip_is_identical() -> None:
    tree = _random_tree(3, seed=4)
    tree.feature_names = ("a", "b", "c", "d", "e")
    tree.class_names = ("k0", "k1", "k2", "k3")
    blob = json.loads(json.dumps(tree.to_json()))
    other = SoftDecisionTree.from_json(blob)
    x = torch.randn(40, 5, generator=torch.Generator().manual_seed(4)) * 2
    assert torch.equal(tree.log_probs(x), other.log_probs(x))
    for rule in ("most_probable", "greedy"):
        assert torch.equal(tree.hard_leaf(x, rule), other.hard_leaf(x, rule))
    for name in ("inner_weight", "inner_bias", "leaf_logits"):
        assert torch.equal(getattr(tree, name), getattr(other, name))
    assert other.feature_names == tree.feature_names and other.class_names == tree.class_names
    assert other.explain(x[0]) == tree.explain(x[0])
    with pytest.raises(ValueError, match="format"):
        SoftDecisionTree.from_json({"format": "other"})


def test_copy_from_copies_parameters_and_checks_shape() -> None:
    a, b = _random_tree(3, seed=5), _random_tree(3, seed=6)
    x = torch.randn(8, 5)
    assert not torch.equal(a.log_probs(x), b.log_probs(x))
    b.copy_from(a)
    assert torch.equal(a.log_probs(x), b.log_probs(x))
    assert b.inner_weight.data_ptr() != a.inner_weight.data_ptr()  # a copy, not shared
    with pytest.raises(ValueError, match="shape"):
        b.copy_from(_random_tree(2))


def test_explain_names_the_path() -> None:
    tree = SoftDecisionTree(3, 2, depth=2, feature_names=["gripper_x", "kettle_x", "light"],
                            class_names=["reach", "pull"])
    _set_probs(tree, [0.6, 0.55, 0.1])
    with torch.no_grad():
        tree.inner_weight[0] = torch.tensor([0.0, -2.0, 0.5])  # x = 0: p unchanged
        tree.leaf_logits.copy_(torch.tensor([[0.0, 0.0]] * 3 + [[0.0, math.log(4.0)]]))
    out = tree.explain(torch.zeros(3), rule="most_probable", top_k=2)
    assert out["leaf"] == 3 and out["leaf_node"] == 6
    assert [(n["node"], n["direction"]) for n in out["path"]] == [(0, "right"), (2, "right")]
    assert out["path"][0]["branch_probability"] == pytest.approx(0.4)
    assert out["path"][1]["branch_probability"] == pytest.approx(0.9)
    assert [f["name"] for f in out["path"][0]["top_features"]] == ["kettle_x", "light"]
    assert out["path"][0]["top_features"][0]["weight"] == pytest.approx(-2.0)
    assert out["path_probability"] == pytest.approx(0.36)
    assert out["leaf_distribution"] == pytest.approx({"reach": 0.2, "pull": 0.8})
    assert out["leaf_argmax"] == "pull"
    greedy = tree.explain(torch.zeros(3), rule="greedy")
    assert greedy["leaf"] == 0 and [n["direction"] for n in greedy["path"]] == ["left", "left"]
    assert tree.leaf_path(3) == [(0, "right"), (2, "right")]


def test_input_validation() -> None:
    tree = SoftDecisionTree(3, 2, depth=2)
    with pytest.raises(ValueError, match=r"\(B, 3\)"):
        tree.log_probs(torch.zeros(4, 2))
    with pytest.raises(ValueError, match="feature_names"):
        SoftDecisionTree(3, 2, feature_names=["a"])
    with pytest.raises(ValueError, match="depth"):
        SoftDecisionTree(3, 2, depth=0)


def test_depth_six_shapes_and_breadth_first_numbering() -> None:
    tree = SoftDecisionTree(13, 16)
    assert tree.num_leaves == 64 and tree.num_inner == 63
    for leaf in itertools.islice(range(64), 0, 64, 9):
        path = tree.leaf_path(leaf)
        assert len(path) == 6 and path[0][0] == 0
        node = 0
        for (n, direction), bit in zip(path, format(leaf, "06b"), strict=True):
            assert n == node and direction == ("left" if bit == "0" else "right")
            node = 2 * node + (1 if bit == "0" else 2)


def test_log_probs_stay_exact_for_sharp_trees() -> None:
    """The float64 shifted matmul equals a direct logsumexp even with saturated routing."""
    tree = _random_tree(6, d=13, k=16, seed=8)
    with torch.no_grad():
        tree.inner_weight.mul_(30.0)
        tree.leaf_logits.normal_(0.0, 20.0)
    x = torch.randn(256, 13, generator=torch.Generator().manual_seed(8))
    log_leaf = torch.log_softmax(tree.leaf_logits.double(), -1)
    ref = torch.logsumexp(tree.log_path_probabilities(x).double().unsqueeze(-1)
                          + log_leaf.unsqueeze(0), dim=1)
    assert ref.min() < -30  # some skills are very unlikely: an underflow-prone case
    out = tree.log_probs(x)
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out.double(), ref, atol=1e-4, rtol=1e-5)
