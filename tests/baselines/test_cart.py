"""The CART baseline: leaf counts, action bounds, JSON round trip, and teacher recording."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from skilltree.baselines.cart import CartConfig, CartPolicy, ImitationData, fit_cart, record_teacher
from skilltree.envs.minikitchen import MKBL, BatchedMiniKitchen
from skilltree.errors import ArtifactError, SkillTreeError


def test_depth_one_tree_finds_the_split_and_predicts_leaf_means() -> None:
    rng = np.random.default_rng(0)
    x = np.stack([rng.uniform(-1, 1, 400), rng.normal(size=400)], 1)
    y = np.stack([np.where(x[:, 0] > 0.2, 0.8, -0.5), np.full(400, 0.1)], 1)
    cart = CartPolicy(max_depth=1).fit(x, y)
    assert cart.n_leaves == 2 and cart.depth == 1
    assert cart.tree_.tree_.feature[0] == 0
    assert np.allclose(cart.predict(np.array([[0.9, 5.0], [-0.9, -5.0]])),
                       [[0.8, 0.1], [-0.5, 0.1]], atol=1e-6)


def test_leaf_count_is_the_number_of_leaf_nodes_and_bounded_by_depth() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(6000, 5))
    y = np.tanh(x[:, :3] + 0.3 * rng.normal(size=(6000, 3)))
    cart = CartPolicy(max_depth=10).fit(x, y)
    is_leaf = cart.tree_.tree_.children_left == -1
    assert cart.n_leaves == int(is_leaf.sum())
    assert 512 < cart.n_leaves <= 2**10
    assert cart.depth == 10


def test_actions_stay_within_bounds_even_far_from_the_data() -> None:
    rng = np.random.default_rng(2)
    x = rng.normal(size=(2000, 4))
    y = np.clip(rng.normal(size=(2000, 3)), -1, 1)
    cart = CartPolicy(max_depth=10).fit(x, y)
    leaf_values = cart.tree_.tree_.value[cart.tree_.tree_.children_left == -1]
    assert leaf_values.min() >= -1.0 and leaf_values.max() <= 1.0  # means of bounded targets
    far = rng.normal(size=(500, 4)) * 1e3
    out = cart.predict(far)
    assert out.shape == (500, 3) and out.dtype == np.float32
    assert out.min() >= -1.0 and out.max() <= 1.0
    with pytest.raises(SkillTreeError, match="shape"):
        cart.predict(far[:, :3])


def test_json_round_trip_gives_identical_predictions(tmp_path) -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=(1500, 6))
    y = np.tanh(x[:, :2])
    cart = CartPolicy(max_depth=7, min_samples_leaf=3, random_state=5).fit(x, y)
    cart.save(tmp_path / "cart.json")
    again = CartPolicy.load(tmp_path / "cart.json")
    probe = rng.normal(size=(300, 6))
    assert np.array_equal(cart.predict(probe), again.predict(probe))
    assert again.n_leaves == cart.n_leaves and again.min_samples_leaf == 3
    data = json.loads((tmp_path / "cart.json").read_text())
    data["value"] = data["value"][:-1]
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(ArtifactError, match="bad.json"):
        CartPolicy.load(tmp_path / "bad.json")


def test_record_teacher_keeps_every_executed_step_of_whole_rounds() -> None:
    env = BatchedMiniKitchen(3, tasks=MKBL, max_episode_steps=25, seed=0)
    calls = []

    def choose_z(obs: np.ndarray) -> np.ndarray:
        calls.append(len(obs))
        return np.tile([0.5, -0.5, -1.0], (len(obs), 1))

    def decode(obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return z

    data = record_teacher(env, choose_z, decode, horizon=10, episodes=5, seed=0)
    assert calls == [3] * 6  # t = 0, 10, 20 in each of two rounds of 3 envs
    assert data.states.shape == (125, 13) and data.actions.shape == (125, 3)
    assert np.array_equal(np.bincount(data.trajectory_ids), [25] * 5)
    assert np.allclose(data.actions, [0.5, -0.5, -1.0])
    assert np.array_equal(data.completed, np.zeros(5))
    # states of one trajectory follow the action: the gripper moves +x, -y every step
    first = data.states[data.trajectory_ids == 0]
    assert np.all(np.diff(first[:, 0]) >= 0) and np.all(np.diff(first[:, 1]) <= 0)
    again = record_teacher(BatchedMiniKitchen(3, tasks=MKBL, max_episode_steps=25, seed=0),
                           choose_z, decode, horizon=10, episodes=5, seed=0)
    assert np.array_equal(again.states, data.states)


def test_fit_cart_holds_out_whole_trajectories() -> None:
    rng = np.random.default_rng(4)
    ids = np.repeat(np.arange(10), 30)
    x = rng.normal(size=(300, 3))
    data = ImitationData(x.astype(np.float32), np.tanh(x[:, :2]).astype(np.float32), ids,
                         np.arange(10) % 3)
    cart, report = fit_cart(data, CartConfig(max_depth=4, heldout_fraction=0.2), seed=0)
    assert report["heldout_states"] == 60 and report["train_states"] == 240
    assert report["n_leaves"] == cart.n_leaves <= 16
    assert report["teacher_acs_mean"] == pytest.approx(np.mean(np.arange(10) % 3))
    assert 0.0 < report["heldout_action_r2"] <= 1.0
    assert report["train_action_mse"] < report["heldout_action_mse"] + 1e-3
