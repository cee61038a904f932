"""BC+SAC and VQ-SPiRL pieces: behaviour cloning learns a known policy, the flat SAC settings,
the MLP prior fit, and `SkillSAC(prior=mlp)` training an MLP policy with SkillSAC's update."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from skilltree.baselines import vq_spirl
from skilltree.baselines.bc_sac import BCSACConfig, bc_sac_train_config, fit_bc, identity_decode
from skilltree.baselines.vq_spirl import MLPSkillPrior, VQSpirlConfig, fit_mlp_prior
from skilltree.config.sac import SACSettings
from skilltree.data.episode import Episode
from skilltree.data.windows import split_by_trajectory
from skilltree.errors import SkillTreeError
from skilltree.models.skill_model import SkillModel, SkillModelConfig
from skilltree.pretrain import PretrainConfig
from skilltree.rl.replay import Batch
from skilltree.rl.sac import SkillSAC, TrainConfig
from skilltree.runs import RunDir

W = np.array([[1.5, -1.0], [0.5, 2.0], [-1.0, 0.0]], dtype=np.float32)


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def episodes(n: int, length: int = 30, seed: int = 0) -> list[Episode]:
    """States are random; the 'expert' acts a = 0.8 tanh(s W): a known deterministic policy."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        obs = rng.normal(size=(length + 1, 3)).astype(np.float32)
        act = (0.8 * np.tanh(obs[:-1] @ W)).astype(np.float32)
        z = np.zeros(length, np.float32)
        out.append(Episode(obs, act, z, z.astype(bool), z.astype(bool), id=i))
    return out


def test_behaviour_cloning_recovers_a_known_policy(tmp_path) -> None:
    eps = episodes(40)
    cfg = BCSACConfig(hidden=64, layers=2, steps=1500, batch_size=128, lr=3e-3)
    policy, normalizer, report = fit_bc(eps, cfg, val_fraction=0.25, seed=0,
                                        run_dir=RunDir(tmp_path).create())
    obs = np.concatenate([ep.observations[:-1] for ep in eps])
    act = np.concatenate([ep.actions for ep in eps])
    assert report["val_action_mse"] < 0.01 * act.var()  # held-out trajectories
    assert report["val_nll"] < report["train_nll"] + 1.0
    with torch.no_grad():
        mean, log_std = policy(normalizer(obs[:200]))
    assert np.abs(np.tanh(mean.numpy()) - act[:200]).mean() < 0.05
    assert float(log_std.mean()) < -1.0  # confident: the data is deterministic


def test_flat_sac_settings_and_identity_decoder() -> None:
    train = TrainConfig(gamma=0.99, skill_horizon=10, delta=1.5, updates_per_step=1.0,
                        policy_lr=3e-3, total_env_steps=1234)
    own = BCSACConfig(sac=SACSettings(gamma=0.95, updates_per_step=0.5, policy_lr=1e-4))
    flat = bc_sac_train_config(train, own, 3, seed=7)
    assert (flat.skill_horizon, flat.gamma, flat.updates_per_step, flat.seed) == (1, 0.95, 0.5, 7)
    # its own learning rate, the run's budget
    assert (flat.policy_lr, flat.total_env_steps) == (1e-4, 1234)
    assert flat.delta == 3.0  # target entropy -act_dim <=> E[log pi] -> 3
    assert bc_sac_train_config(train, BCSACConfig(target_entropy=-1.0), 3, 0).delta == 1.0
    a = torch.tensor([[0.3, -1.0, 1.0]])
    assert torch.equal(identity_decode(torch.zeros(1, 13), a), a)


def _skill_model() -> SkillModel:
    torch.manual_seed(0)
    model = SkillModel(SkillModelConfig(obs_dim=3, act_dim=2, num_skills=4, latent_dim=3,
                                        horizon=5, encoder="mlp", encoder_hidden=16,
                                        decoder_hidden=16, decoder_layers=2, prior_depth=2))
    model.set_normalization(np.random.default_rng(0).normal(size=(100, 3)))
    return model.eval()


def test_mlp_prior_fits_the_encoder_labels(tmp_path) -> None:
    model = _skill_model()
    cfg = VQSpirlConfig(prior_hidden=64, prior_layers=2, prior_steps=300, prior_batch_size=128,
                        prior_lr=3e-3)
    prior, report = fit_mlp_prior(model, episodes(30), cfg, PretrainConfig(val_fraction=0.2),
                                  RunDir(tmp_path).create(), seed=0)
    assert report["train_windows"] == 24 * 26  # 24 training episodes x (30 - 5 + 1) windows
    train_eps, _ = split_by_trajectory(episodes(30), 0.2, PretrainConfig().seed)
    labels = vq_spirl.window_labels(model, train_eps)[1]
    assert len(labels) == report["train_windows"]
    majority = np.bincount(labels).max() / len(labels)
    assert report["train_acc"] > max(majority, 0.5)
    assert {"val_acc", "val_ce", "tree_prior_val_acc"} <= set(report)
    prior.save(tmp_path / "prior")
    again = MLPSkillPrior.load(tmp_path / "prior")
    x = torch.randn(5, 3)
    assert torch.equal(again.probs(x), prior.probs(x))
    assert torch.allclose(prior.probs(x).sum(1), torch.ones(5))


def test_mlp_skill_sac_trains_the_mlp_policy_with_skillsac_update() -> None:
    model = _skill_model()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    torch.manual_seed(1)
    prior = MLPSkillPrior(3, 4, hidden=8, layers=1)
    agent = SkillSAC(model, TrainConfig(critic_hidden=16, critic_layers=1, critic_embed_dim=4,
                                        critic_code_hidden=4, skill_horizon=5), prior=prior)
    assert isinstance(agent.policy, MLPSkillPrior) and isinstance(agent.prior, MLPSkillPrior)
    opt_params = {id(p) for g in agent.opt.param_groups if g["name"] != "critic"
                  and g["name"] != "alpha" for p in g["params"]}
    assert opt_params == {id(p) for p in [*agent.policy.parameters(), agent.codebook]}
    rng = np.random.default_rng(0)
    batch = Batch(rng.normal(size=(32, 3)).astype(np.float32), rng.integers(0, 4, 32),
                  rng.random(32).astype(np.float32), rng.normal(size=(32, 3)).astype(np.float32),
                  np.zeros(32, bool), np.zeros(32, bool), np.full(32, 5, np.int32))
    policy_before = [p.clone() for p in agent.policy.parameters()]
    codebook_before = agent.codebook.detach().clone()
    metrics = agent.update(batch)
    assert metrics["charts/kl"] == pytest.approx(0.0, abs=1e-6)  # policy starts as the prior
    assert all(not torch.equal(a, b) for a, b in zip(policy_before, agent.policy.parameters(),
                                                     strict=True))
    assert not torch.equal(agent.codebook.detach(), codebook_before)
    assert all(torch.equal(a, b) for a, b in zip(agent.prior.parameters(), prior.parameters(),
                                                 strict=True))
    assert all(torch.equal(v, before[k]) for k, v in model.state_dict().items())
    with pytest.raises(SkillTreeError, match="codebook has 4 codes but the prior predicts 5"):
        SkillSAC(model, TrainConfig(skill_horizon=5), prior=MLPSkillPrior(3, 5, hidden=8, layers=1))
    with pytest.raises(SkillTreeError, match="prior reads 2 features"):
        SkillSAC(model, TrainConfig(skill_horizon=5), prior=MLPSkillPrior(2, 4, hidden=8, layers=1))
