"""Discrete SAC with a skill prior: gradient paths, targets, alpha, a solved toy task, resume."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from skilltree.checkpoint import CheckpointStore
from skilltree.errors import ArtifactError, SkillTreeError
from skilltree.io import read_json
from skilltree.rl import losses
from skilltree.rl.replay import Batch, ReplayBuffer
from skilltree.rl.rollout import run_episodes, summarize, tree_selector
from skilltree.rl.sac import (
    SkillSAC,
    SkillSACLearner,
    TrainConfig,
    load_trained_policy,
    nearest_code_distance,
    train,
)
from skilltree.runs import RunDir, read_metrics

SMALL = dict(batch_size=16, critic_hidden=32, critic_layers=2, critic_embed_dim=8,
             critic_code_hidden=8, num_threads=1)  # pytest -n 2 runs two tests at once


def _random_batch(n: int, obs_dim: int, k: int, horizon: int, seed: int = 0) -> Batch:
    rng = np.random.default_rng(seed)
    return Batch(obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
                 skill=rng.integers(0, k, n), reward=rng.normal(size=n).astype(np.float32),
                 next_obs=rng.normal(size=(n, obs_dim)).astype(np.float32),
                 terminated=rng.random(n) < 0.2, truncated=rng.random(n) < 0.2,
                 n_steps=np.full(n, horizon, dtype=np.int32))


def _agent(fake_skill_model, **overrides):
    model = fake_skill_model(obs_dim=3, num_skills=4, code_dim=2, depth=3, horizon=2,
                             decoder="linear")
    cfg = TrainConfig(skill_horizon=2, **{**SMALL, **overrides})
    torch.manual_seed(0)
    return model, SkillSAC(model, cfg)


def test_gradients_reach_tree_and_codebook_not_decoder_or_prior(fake_skill_model) -> None:
    model, agent = _agent(fake_skill_model)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    policy_before = {k: v.clone() for k, v in agent.policy.state_dict().items()}
    codebook_before = agent.codebook.detach().clone()
    metrics = agent.update(_random_batch(64, 3, 4, 2))

    assert metrics["charts/kl"] == pytest.approx(0.0, abs=1e-6)  # policy starts as the prior
    assert (agent.policy.inner_weight.grad.abs().sum(1) > 0).all()
    assert (agent.policy.inner_bias.grad.abs() > 0).all()
    assert (agent.policy.leaf_logits.grad.abs().sum(1) > 0).all()
    assert (agent.codebook.grad.abs().sum(1) > 0).all()
    for p in [*agent.prior.parameters(), *model.parameters()]:
        assert p.grad is None
    for k, v in model.state_dict().items():  # decoder, prior and codebook of Stage 1 untouched
        assert torch.equal(v, before[k]), k
    assert not torch.equal(agent.codebook.detach(), codebook_before)
    assert any(not torch.equal(v, policy_before[k]) for k, v in agent.policy.state_dict().items())
    assert all(torch.equal(a, b) for a, b in zip(agent.prior.parameters(),
                                                 model.prior.parameters(), strict=True))


def test_codebook_frozen_when_finetuning_is_off(fake_skill_model) -> None:
    _, agent = _agent(fake_skill_model, finetune_codebook=False)
    codebook = agent.codebook.detach().clone()
    for seed in range(3):
        agent.update(_random_batch(32, 3, 4, 2, seed))
    assert torch.equal(agent.codebook.detach(), codebook) and agent.codebook.grad is None
    assert id(agent.codebook) not in agent.learning_rates()


def test_nearest_code_distance_by_hand() -> None:
    codes = torch.tensor([[0.0, 0.0], [3.0, 4.0], [0.0, 1.0]])
    assert torch.allclose(nearest_code_distance(codes), torch.tensor([1.0, 18**0.5, 1.0]))


@pytest.mark.parametrize("radius", [0.0, 0.1, 0.4])
def test_codebook_stays_inside_its_trust_region(fake_skill_model, radius) -> None:
    # A huge codebook learning rate would throw the codes far away in a few steps; the
    # projection must keep every code within radius x its nearest-neighbour distance.
    _, agent = _agent(fake_skill_model, codebook_lr=10.0, codebook_radius=radius)
    init = agent.codebook.detach().clone()
    limit = radius * nearest_code_distance(init)
    for seed in range(5):
        metrics = agent.update(_random_batch(32, 3, 4, 2, seed))
    shift = (agent.codebook.detach() - init).norm(dim=1)
    assert (shift <= limit + 1e-5).all()
    if radius > 0:  # the step was large enough to hit the boundary: codes sit on it
        assert torch.allclose(shift, limit, atol=1e-5)
        assert metrics["charts/codebook_shift"] == pytest.approx(radius, abs=1e-4)
    else:
        assert torch.equal(agent.codebook.detach(), init)


def test_codebook_and_routers_have_their_own_learning_rates(fake_skill_model) -> None:
    _, agent = _agent(fake_skill_model, policy_lr=1e-3, codebook_lr=2e-5, router_lr=4e-4)
    lrs = agent.learning_rates()
    critic = list(agent.critic.parameters())
    assert len(lrs) == len(list(agent.policy.parameters())) + 1 + len(critic) + 1
    assert lrs[id(agent.codebook)] == 2e-5
    assert lrs[id(agent.log_alpha)] == agent.config.alpha_lr
    assert all(lrs[id(p)] == agent.config.critic_lr for p in critic)
    assert id(agent.prior.leaf_logits) not in lrs
    assert lrs[id(agent.policy.leaf_logits)] == 1e-3
    assert lrs[id(agent.policy.inner_weight)] == lrs[id(agent.policy.inner_bias)] == 4e-4
    _, agent = _agent(fake_skill_model, policy_lr=1e-3)  # router_lr None: the policy's
    lrs = agent.learning_rates()
    assert all(lrs[id(p)] == 1e-3 for p in agent.policy.parameters())
    with pytest.raises(SkillTreeError, match="codebook_radius must be >= 0"):
        _agent(fake_skill_model, codebook_radius=-1.0)


def test_td_target_bootstraps_on_truncation_not_termination(fake_skill_model) -> None:
    _, agent = _agent(fake_skill_model, gamma=0.9)
    batch = _random_batch(2, 3, 4, 2)
    batch = batch._replace(next_obs=np.repeat(batch.next_obs[:1], 2, 0),
                           reward=np.array([0.5, 0.5], np.float32),
                           terminated=np.array([True, False]), truncated=np.array([False, True]),
                           n_steps=np.array([2, 1], np.int32))
    b = agent.batch_tensors(batch)
    y = agent.td_target(b)
    with torch.no_grad():
        q1, q2 = agent.critic_target(b.next_obs[:1], agent.codebook)
        v = losses.soft_value(agent.policy.log_probs(b.next_obs[:1]),
                              agent.prior.log_probs(b.next_obs[:1]), torch.minimum(q1, q2),
                              agent.alpha)
    assert abs(v.item()) > 1e-3
    assert y[0].item() == pytest.approx(0.5)  # terminated: no bootstrap
    # truncated after 1 of h = 2 env steps: discount gamma ** (1 / 2)
    assert y[1].item() == pytest.approx(0.5 + 0.9**0.5 * v.item(), rel=1e-5)


def test_thread_count_does_not_change_updates(fake_skill_model) -> None:
    """What lets fingerprints leave `num_threads` out (`skilltree.fingerprint.EXECUTION`)."""
    states, previous = [], torch.get_num_threads()
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            _, agent = _agent(fake_skill_model, batch_size=256, critic_hidden=256)
            for i in range(5):
                agent.update(_random_batch(256, 3, 4, 2, seed=i))
            states.append(agent.state_dict())
    finally:
        torch.set_num_threads(previous)
    for name, value in states[0].items():
        assert torch.equal(value, states[1][name]), name


def test_alpha_falls_while_kl_is_below_delta(fake_skill_model) -> None:
    _, agent = _agent(fake_skill_model, delta=1.5, alpha_init=1.0)
    agent.update(_random_batch(32, 3, 4, 2))
    assert agent.log_alpha.item() < 0.0  # KL = 0 < delta at the first update


def _toy_config(**kw) -> TrainConfig:
    base = dict(num_envs=8, skill_horizon=1, batch_size=64, policy_lr=3e-3, critic_lr=1e-3,
                alpha_lr=3e-3, gamma=0.5, warmup_transitions=64, critic_hidden=64,
                critic_layers=2, critic_embed_dim=8, critic_code_hidden=16,
                finetune_codebook=False, eval_every=10**9, checkpoint_every=10**9,
                eval_episodes=16, log_every=400, seed=0, num_threads=1)
    return TrainConfig(**{**base, **kw})


def test_tree_policy_solves_the_two_skill_env(tmp_path, fake_skill_model, two_skill_env) -> None:
    model = fake_skill_model(obs_dim=3, num_skills=2, code_dim=2, depth=2, horizon=1,
                             codebook=torch.eye(2), seed=1)
    prior_eps = run_episodes(two_skill_env(8, seed=5), model.decode, model.codebook.detach(),
                             tree_selector(model.prior, model.normalize_obs, "hard"), 16,
                             horizon=1, seed=0)
    prior_acs = summarize(prior_eps)["acs_mean"]
    assert prior_acs < 6.0  # the prior does not already solve it (optimum 8, chance 4)

    out = train(_toy_config(total_env_steps=1000), model, lambda n, s: two_skill_env(n, seed=s),
                tmp_path / "run", progress=False)
    assert out["env_steps"] >= 1000 and out["updates"] > 900
    assert out["eval"]["hard"]["acs_mean"] >= 7.9
    assert out["eval"]["soft"]["acs_mean"] >= 7.0

    tree, codebook = load_trained_policy(RunDir(tmp_path / "run"))
    assert torch.equal(codebook, torch.eye(2))
    # the tree routes on f: the most probable leaf's skill is 0 iff f > 0, whatever the noise
    f = np.repeat([-1.0, 1.0], 50)
    obs = np.stack([f, np.random.default_rng(0).normal(size=100), np.zeros(100)], 1)
    k = tree_selector(tree, model.normalize_obs, "hard")(obs.astype(np.float32))
    np.testing.assert_array_equal(k, (f < 0).astype(int))

    names = {r["name"] for r in read_metrics(tmp_path / "run" / "metrics.csv")}
    assert {"losses/critic", "losses/policy", "losses/alpha", "charts/alpha", "charts/kl",
            "charts/entropy", "charts/q_taken", "eval_soft/acs_mean", "eval_hard/acs_mean",
            "eval_hard/success/first_step_right", "episode/acs"} <= names


def test_keep_best_writes_the_best_evaluated_policy(tmp_path, fake_skill_model, two_skill_env,
                                                     monkeypatch) -> None:
    from skilltree.rl import loop

    # soft = hard ACS at the evaluations of steps 0 (not a candidate), 20, 40 and 60
    scores = iter([9.0, 1.0, 3.0, 2.0])
    trees = []

    def scripted_evaluate(learner, *args, **kwargs):
        trees.append(learner.agent.policy.to_json())
        acs = next(scores)
        return {"soft": {"acs_mean": acs}, "hard": {"acs_mean": acs}}

    monkeypatch.setattr(loop, "evaluate_modes", scripted_evaluate)
    model = fake_skill_model(obs_dim=3, num_skills=2, code_dim=2, depth=2, horizon=1, seed=1)
    cfg = _toy_config(total_env_steps=60, eval_every=20, num_envs=4, warmup_transitions=8,
                      batch_size=8)
    out = train(cfg, model, lambda n, s: two_skill_env(n, seed=s), tmp_path / "best",
                progress=False)
    ckpt = tmp_path / "best" / "checkpoints"
    assert out["selected_step"] == 40 and out["eval"]["soft"]["acs_mean"] == 3.0
    assert out["eval_last"]["soft"]["acs_mean"] == 2.0
    assert read_json(ckpt / "policy_tree.json") == trees[2] == read_json(ckpt /
                                                                         "policy_tree_best.json")
    assert read_json(ckpt / "policy_tree_last.json") == trees[3] != trees[2]

    scores = iter([9.0, 1.0, 3.0, 2.0])
    out = train(dataclasses.replace(cfg, keep_best=False), model,
                lambda n, s: two_skill_env(n, seed=s), tmp_path / "last", progress=False)
    assert out["selected_step"] == 60
    assert read_json(tmp_path / "last" / "checkpoints" / "policy_tree.json") == trees[-1]


def _final_tensors(run):
    """Everything the final checkpoint holds as torch tensors (networks, optimiser, RNGs)."""
    return CheckpointStore(run / "checkpoints" / "train").load().tensors


def _metric_rows(path):
    return [(r["stage"], r["step"], r["name"], r["value"]) for r in read_metrics(path)
            if r["name"] != "charts/env_steps_per_s"]


@pytest.mark.parametrize("prior_mix", [0.0, 0.3])
def test_resume_after_kill_equals_uninterrupted(tmp_path, fake_skill_model, two_skill_env,
                                               kill_after, prior_mix) -> None:
    def model():
        return fake_skill_model(obs_dim=3, num_skills=3, code_dim=2, depth=2, horizon=2,
                                decoder="linear", seed=2)

    cfg = _toy_config(num_envs=4, skill_horizon=2, total_env_steps=480, warmup_transitions=32,
                      batch_size=16, checkpoint_every=160, eval_every=240, eval_episodes=4,
                      log_every=40, finetune_codebook=True, updates_per_step=0.75,
                      prior_mix=prior_mix)

    def factory(n, s):
        return two_skill_env(n, seed=s, horizon_steps=7)  # odd: skills cut by the time limit

    a = train(cfg, model(), factory, tmp_path / "a", progress=False)

    made = []

    def killing_factory(n, s):
        env = factory(n, s)
        if not made:  # the training env (built first) dies after 70 env steps of 4 envs
            env = kill_after(env, 70)
        made.append(env)
        return env

    with pytest.raises(kill_after.Killed):
        train(cfg, model(), killing_factory, tmp_path / "b", progress=False)
    ckpt = CheckpointStore(tmp_path / "b" / "checkpoints" / "train").load()
    assert 0 < ckpt.meta["loop"]["steps"] < cfg.total_env_steps
    b = train(cfg, model(), factory, tmp_path / "b", resume=True, progress=False)

    for key in ("env_steps", "transitions", "updates", "alpha", "eval"):
        assert a[key] == b[key], key
    sa, sb = _final_tensors(tmp_path / "a"), _final_tensors(tmp_path / "b")
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    for name in ("policy_tree.json", "policy_tree_best.json", "policy_tree_last.json"):
        assert read_json(tmp_path / "a" / "checkpoints" / name) == \
            read_json(tmp_path / "b" / "checkpoints" / name), name
    assert _metric_rows(tmp_path / "a" / "metrics.csv") == \
        _metric_rows(tmp_path / "b" / "metrics.csv")

    with pytest.raises(ArtifactError, match="another train configuration"):
        train(dataclasses.replace(cfg, delta=0.5), model(), factory, tmp_path / "b",
              resume=True, progress=False)


def test_prior_mix_explores_with_the_prior_and_changes_only_the_collected_data(
        tmp_path, fake_skill_model, two_skill_env) -> None:
    model = fake_skill_model(obs_dim=3, num_skills=2, code_dim=2, depth=2, horizon=1,
                             codebook=torch.eye(2), seed=1)
    agent = SkillSAC(model, TrainConfig(skill_horizon=1, prior_mix=0.4, **SMALL))
    learner = SkillSACLearner(agent, model.decode, 1, ReplayBuffer(8, 3), {"soft": "sample"})
    assert learner.train_mode == "explore" and SkillSACLearner.train_mode == "sample"
    with torch.no_grad():  # a policy sure of skill 0, a prior sure of skill 1
        agent.policy.leaf_logits.copy_(torch.tensor([[30.0, 0.0]]).repeat(4, 1))
        agent.prior.leaf_logits.copy_(torch.tensor([[0.0, 30.0]]).repeat(4, 1))
    select, _ = learner.selector("explore", 4, np.random.default_rng(0))
    assert abs(select(np.zeros((5000, 3), dtype=np.float32)).mean() - 0.4) < 0.03
    select, _ = learner.selector("sample", 4, np.random.default_rng(0))  # evaluation: policy
    assert select(np.zeros((500, 3), dtype=np.float32)).sum() == 0

    runs = {}
    for mix, steps in ((0.0, 400), (0.5, 1000)):  # the plain run only for its first episodes
        runs[mix] = train(_toy_config(total_env_steps=steps, prior_mix=mix), model,
                          lambda n, s: two_skill_env(n, seed=s), tmp_path / f"mix{mix}",
                          progress=False)
    assert runs[0.5]["eval"]["hard"]["acs_mean"] >= 7.9  # it still learns the task
    returns = {mix: [r["value"] for r in read_metrics(tmp_path / f"mix{mix}" / "metrics.csv")
                     if r["name"] == "episode/return"] for mix in runs}
    assert returns[0.0] and returns[0.0] != returns[0.5][:len(returns[0.0])]


def test_horizon_mismatch_is_a_user_error(tmp_path, fake_skill_model, two_skill_env) -> None:
    model = fake_skill_model(obs_dim=3, num_skills=2, code_dim=2, horizon=10)
    with pytest.raises(SkillTreeError, match="horizon"):
        train(_toy_config(total_env_steps=10), model, lambda n, s: two_skill_env(n, seed=s),
              tmp_path, progress=False)


def test_real_skill_model_and_minikitchen_train_and_resume(tmp_path, kill_after) -> None:
    """The protocols match the real modules: an (untrained) SkillModel on BatchedMiniKitchen,
    killed mid-run and resumed, ends bitwise where an uninterrupted run ends."""
    from skilltree.envs.minikitchen import FEATURE_NAMES, BatchedMiniKitchen
    from skilltree.models.skill_model import SkillModel, SkillModelConfig

    def model():
        torch.manual_seed(3)
        return SkillModel(SkillModelConfig(obs_dim=len(FEATURE_NAMES), act_dim=3,
                                           num_skills=4, prior_depth=3,
                                           feature_names=FEATURE_NAMES)).eval()

    def factory(n, s):
        return BatchedMiniKitchen(n, max_episode_steps=60, seed=s)

    cfg = TrainConfig(num_envs=2, total_env_steps=400, warmup_transitions=8,
                      checkpoint_every=200, eval_every=10**9, eval_episodes=2, log_every=100,
                      **SMALL)
    a = train(cfg, model(), factory, tmp_path / "a", progress=False)
    assert a["env_steps"] == 400 and a["updates"] == a["transitions"] - 8
    assert set(a["eval"]["hard"]) >= {"acs_mean", "success/microwave", "success/kettle"}

    made = []

    def killing_factory(n, s):
        env = factory(n, s)
        if not made:
            env = kill_after(env, 150)  # 300 of 400 env steps: after the checkpoint at 200
        made.append(env)
        return env

    with pytest.raises(kill_after.Killed):
        train(cfg, model(), killing_factory, tmp_path / "b", progress=False)
    b = train(cfg, model(), factory, tmp_path / "b", resume=True, progress=False)
    assert a["eval"] == b["eval"] and a["updates"] == b["updates"]
    sa, sb = _final_tensors(tmp_path / "a"), _final_tensors(tmp_path / "b")
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
