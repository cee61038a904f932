"""Hierarchical collector on fake envs: skill boundaries, mid-skill ends, resets, evaluation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from skilltree.errors import SkillTreeError
from skilltree.models.soft_tree import SoftDecisionTree
from skilltree.rl.rollout import (
    HierarchicalCollector,
    fixed_selector,
    mixture_selector,
    run_episodes,
    sample_categorical,
    summarize,
    tree_selector,
)


class RecordingDecoder:
    """Acts with z and records (obs, z) of every call: one call per env step for all envs."""

    def __init__(self) -> None:
        self.calls: list[tuple[torch.Tensor, torch.Tensor]] = []

    def __call__(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        self.calls.append((obs.clone(), z.clone()))
        return z


CODEBOOK = torch.arange(6, dtype=torch.float32).reshape(3, 2)


def _per_env(select_value):
    return lambda obs: np.asarray(select_value, dtype=np.int64)


def test_skill_boundaries_mid_skill_termination_and_truncation(counter_env) -> None:
    env = counter_env(3, term_at=[6, 0, 0], max_steps=10)
    dec = RecordingDecoder()
    col = HierarchicalCollector(env, dec, horizon=4, seed=0)
    select = _per_env([0, 1, 2])

    b1, ep1 = col.step(select, CODEBOOK)
    assert ep1 == [] and len(dec.calls) == 4
    assert b1.obs[:, 0].tolist() == [0, 0, 0] and b1.next_obs[:, 0].tolist() == [4, 4, 4]
    assert b1.reward.tolist() == [4, 4, 4] and b1.n_steps.tolist() == [4, 4, 4]
    assert not b1.terminated.any() and not b1.truncated.any()
    assert b1.skill.tolist() == [0, 1, 2]
    # the decoder saw z = codebook[k] and the current obs of all envs, batched
    torch.testing.assert_close(dec.calls[0][1], CODEBOOK)
    assert dec.calls[0][0][:, 0].tolist() == [0, 0, 0]
    assert dec.calls[1][0][:, 0].tolist() == [1, 1, 1]

    b2, ep2 = col.step(select, CODEBOOK)  # env 0 terminates after 2 of the 4 steps
    assert b2.obs[:, 0].tolist() == [4, 4, 4]
    assert b2.next_obs[:, 0].tolist() == [6, 8, 8]
    assert b2.reward.tolist() == [2, 4, 4]  # env 0 stopped accumulating (the env kept paying)
    assert b2.n_steps.tolist() == [2, 4, 4]
    assert b2.terminated.tolist() == [True, False, False] and not b2.truncated.any()
    assert len(ep2) == 1
    e = ep2[0]
    assert (e.length, e.num_completed, e.episode_return, e.terminated) == (6, 2, 6.0, True)
    assert e.subtask_done.tolist() == [True, True]
    assert env.reset_calls[-1][1].tolist() == [True, False, False]  # only env 0 was reset
    assert col.obs.tolist() == [[0, 2], [8, 1], [8, 1]]

    b3, ep3 = col.step(select, CODEBOOK)  # envs 1, 2 truncate after 2 steps
    assert b3.next_obs[:, 0].tolist() == [4, 10, 10]
    assert b3.reward.tolist() == [4, 2, 2] and b3.n_steps.tolist() == [4, 2, 2]
    assert b3.truncated.tolist() == [False, True, True] and not b3.terminated.any()
    assert [(x.length, x.num_completed, x.terminated) for x in ep3] == [(10, 3, False)] * 2
    assert col.obs[:, 0].tolist() == [4, 0, 0]


def test_one_decoder_call_per_env_step_and_early_stop(counter_env) -> None:
    env = counter_env(2, max_steps=10)
    dec = RecordingDecoder()
    col = HierarchicalCollector(env, dec, horizon=4, seed=0, auto_reset=False)
    for _ in range(3):
        col.step(fixed_selector(1), CODEBOOK)
    assert len(dec.calls) == 4 + 4 + 2  # the last skill stops when every env has ended
    assert len(env.actions) == 10 and all(a.shape == (2, 2) for a in env.actions)
    assert not col.alive.any()
    batch, episodes = col.step(fixed_selector(1), CODEBOOK)  # nothing live: nothing happens
    assert len(batch.skill) == 0 and episodes == [] and len(dec.calls) == 10


def test_reset_seeds_come_from_the_collector_seed(counter_env) -> None:
    seeds = []
    for seed in (5, 5, 6):
        env = counter_env(2, term_at=[3, 0], max_steps=10)
        col = HierarchicalCollector(env, RecordingDecoder(), horizon=4, seed=seed)
        for _ in range(3):
            col.step(fixed_selector(0), CODEBOOK)
        seeds.append([s for s, _ in env.reset_calls])
    assert seeds[0] == seeds[1] != seeds[2]
    assert all(isinstance(s, int) for s in seeds[0])


def test_selector_out_of_range_is_an_error(counter_env) -> None:
    col = HierarchicalCollector(counter_env(2), RecordingDecoder(), horizon=2)
    with pytest.raises(SkillTreeError, match="outside"):
        col.step(fixed_selector(3), CODEBOOK)


def test_collector_state_round_trip_is_exact(two_skill_env) -> None:
    def select(obs):
        return (obs[:, 1] > 0).astype(np.int64)  # depends on the random noise feature

    onehot = torch.eye(2)
    a = HierarchicalCollector(two_skill_env(3, seed=1), lambda o, z: z, horizon=2, seed=4)
    for _ in range(5):
        a.step(select, onehot)
    arrays, meta = a.state()
    b = HierarchicalCollector(two_skill_env(3, seed=99), lambda o, z: z, horizon=2, seed=0)
    b.load_state(arrays, meta)
    for _ in range(6):
        (ba, ea), (bb, eb) = a.step(select, onehot), b.step(select, onehot)
        for x, y in zip(ba, bb, strict=True):
            np.testing.assert_array_equal(x, y)
        assert [e.num_completed for e in ea] == [e.num_completed for e in eb]


def test_run_episodes_whole_rounds_and_summary(counter_env) -> None:
    env = counter_env(2, term_at=[6, 0], max_steps=10)
    eps = run_episodes(env, RecordingDecoder(), CODEBOOK, fixed_selector(0), num_episodes=3,
                       horizon=4, seed=0)
    assert [(e.length, e.terminated) for e in eps] == [(6, True), (10, False), (6, True)]
    s = summarize(eps, env.subtasks)
    assert s["acs_mean"] == pytest.approx((2 + 3 + 2) / 3)
    assert s["acs_std"] == pytest.approx(np.std([2, 3, 2]))
    assert s["length_mean"] == pytest.approx(22 / 3)
    assert s["terminated_rate"] == pytest.approx(2 / 3)
    assert s["success/a"] == 1.0 and s["success/b"] == 1.0 and s["episodes"] == 3
    with pytest.raises(ValueError, match="subtask names"):
        summarize(eps, ["only_one"])


def test_run_episodes_needs_an_ending_env(counter_env) -> None:
    env = counter_env(1, max_steps=10**9)
    with pytest.raises(SkillTreeError, match="did not end"):
        run_episodes(env, RecordingDecoder(), CODEBOOK, fixed_selector(0), 1, horizon=2,
                     max_high_steps=5)


def test_sample_categorical_frequencies_and_seed() -> None:
    probs = np.tile([[0.2, 0.5, 0.3]], (30_000, 1))
    k = sample_categorical(probs, np.random.default_rng(0))
    freq = np.bincount(k, minlength=3) / len(k)
    np.testing.assert_allclose(freq, [0.2, 0.5, 0.3], atol=0.01)
    np.testing.assert_array_equal(k, sample_categorical(probs, np.random.default_rng(0)))
    one_hot = np.eye(3)[[2, 0, 1]]
    assert sample_categorical(one_hot, np.random.default_rng(1)).tolist() == [2, 0, 1]


def test_tree_selectors() -> None:
    tree = SoftDecisionTree(1, 3, depth=1)
    with torch.no_grad():
        tree.inner_weight.fill_(1.0)
        tree.inner_bias.zero_()
        # left leaf prefers skill 2, right leaf skill 0 with a wide margin
        tree.leaf_logits.copy_(torch.tensor([[0.0, 0.0, 5.0], [5.0, 0.0, 0.0]]))
    obs = np.array([[3.0], [-3.0], [0.1]], dtype=np.float32)

    def ident(x):
        return x

    assert tree_selector(tree, ident, "hard")(obs).tolist() == [2, 0, 2]
    assert tree_selector(tree, ident, "argmax")(obs).tolist() == [2, 0, 2]
    # at x = 0.1 the mixture is nearly even: p(skill 2) = sigmoid(0.1) e^5 / (e^5 + 2) + ...
    e5 = math.exp(5.0)
    p_left = 1 / (1 + math.exp(-0.1))
    p2 = p_left * e5 / (e5 + 2) + (1 - p_left) / (e5 + 2)
    expected = np.array([(1 - p2 - 1 / (e5 + 2)), 1 / (e5 + 2), p2])
    np.testing.assert_allclose(tree.probs(torch.tensor([[0.1]]))[0].detach().numpy(), expected,
                               rtol=1e-5)
    ks = tree_selector(tree, ident, "sample", np.random.default_rng(0))(np.repeat(obs[2:], 4000, 0))
    np.testing.assert_allclose(np.bincount(ks, minlength=3) / 4000, expected, atol=0.02)
    with pytest.raises(ValueError, match="rng"):
        tree_selector(tree, ident, "sample")


def _one_skill_tree(skill: int) -> SoftDecisionTree:
    """A depth-1 tree whose both leaves put almost all mass on `skill`."""
    tree = SoftDecisionTree(1, 3, depth=1)
    with torch.no_grad():
        logits = torch.zeros(2, 3)
        logits[:, skill] = 30.0
        tree.leaf_logits.copy_(logits)
    return tree


def test_mixture_selector_draws_from_the_mixed_distribution() -> None:
    policy, prior = _one_skill_tree(0), _one_skill_tree(2)
    obs = np.zeros((8000, 1), dtype=np.float32)

    def ident(x):
        return x

    ks = mixture_selector(policy, prior, ident, 0.25, np.random.default_rng(0))(obs)
    np.testing.assert_allclose(np.bincount(ks, minlength=3) / len(ks), [0.75, 0.0, 0.25],
                               atol=0.015)
    # prior_mix 0 is the policy's own sample, draw for draw
    tree = SoftDecisionTree(1, 3, depth=2)
    x = np.random.default_rng(1).normal(size=(500, 1)).astype(np.float32)
    np.testing.assert_array_equal(
        mixture_selector(tree, prior, ident, 0.0, np.random.default_rng(3))(x),
        tree_selector(tree, ident, "sample", np.random.default_rng(3))(x))
    with pytest.raises(ValueError, match="prior_mix"):
        mixture_selector(policy, prior, ident, 1.0, np.random.default_rng(0))
