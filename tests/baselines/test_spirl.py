"""SPiRL pieces: Gaussian KLs and squashed log-probabilities against hand-computed values, the
sample KL estimate against numerical integration, the skill model's gradient paths and files,
and one SAC update's gradient paths."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from skilltree.baselines.spirl import (
    LOG_STD_BOUNDS,
    ActionReplay,
    ContinuousSelector,
    GaussianMLP,
    SpirlModelConfig,
    SpirlSkillModel,
    SquashedGaussianSAC,
    gaussian_kl,
    gaussian_log_prob,
    kl_to_standard_normal,
    load_policy,
    log_abs_det_tanh_jacobian,
    save_policy,
    squashed_gaussian_log_prob,
)
from skilltree.baselines.spirl.skills import refit_gaussian_prior, window_posteriors
from skilltree.config.baselines import SpirlConfig
from skilltree.config.pretrain import PretrainConfig
from skilltree.data.episode import Episode
from skilltree.models.skill_model import SkillModel, SkillModelConfig
from skilltree.rl.replay import Batch
from skilltree.rl.sac import TrainConfig


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def t(*values: float) -> torch.Tensor:
    return torch.tensor([list(values)], dtype=torch.float64)


# -- closed-form KLs -----------------------------------------------------------------------------
def test_kl_to_standard_normal_hand_value() -> None:
    # mean (1, 0), sigma (1, 2): 0.5 [(1 + 1 - 1 - 0) + (4 + 0 - 1 - 2 log 2)] = 1.3068528
    kl = kl_to_standard_normal(t(1.0, 0.0), t(0.0, math.log(2.0)))
    assert kl.item() == pytest.approx(1.3068528194400546, abs=1e-12)
    assert kl_to_standard_normal(t(0.0, 0.0), t(0.0, 0.0)).item() == 0.0


def test_gaussian_kl_hand_value_and_special_cases() -> None:
    # KL(N(1, 0.5^2) || N(-1, 2^2)) = log 4 + (0.25 + 4) / 8 - 0.5 = 1.4175444
    kl = gaussian_kl(t(1.0), t(math.log(0.5)), t(-1.0), t(math.log(2.0)))
    assert kl.item() == pytest.approx(1.4175443611198906, abs=1e-12)
    m, ls = torch.randn(5, 10, dtype=torch.float64), torch.randn(5, 10, dtype=torch.float64)
    assert torch.allclose(gaussian_kl(m, ls, m, ls), torch.zeros(5, dtype=torch.float64))
    zeros = torch.zeros_like(m)
    assert torch.allclose(gaussian_kl(m, ls, zeros, zeros), kl_to_standard_normal(m, ls))


# -- tanh-squashed log-probabilities -------------------------------------------------------------
def test_squashed_log_prob_hand_values() -> None:
    # u = 0 ~ N(0, 1), z = 2 tanh(u): log N(0) - log(2 * 1) = -0.9189385 - 0.6931472
    lp = squashed_gaussian_log_prob(t(0.0), t(0.0), t(0.0), scale=2.0)
    assert lp.item() == pytest.approx(-1.612085713764618, abs=1e-12)
    # u = 1 ~ N(0.5, 0.5^2), scale 2: (-0.5 + log 2 - 0.9189385) - log(2 (1 - tanh(1)^2))
    lp = squashed_gaussian_log_prob(t(1.0), t(0.5), t(math.log(0.5)), scale=2.0)
    assert lp.item() == pytest.approx(-0.5513768722386185, abs=1e-12)
    # the same with scale 1: log 2 larger
    lp = squashed_gaussian_log_prob(t(1.0), t(0.5), t(math.log(0.5)), scale=1.0)
    assert lp.item() == pytest.approx(-0.5513768722386185 + math.log(2.0), abs=1e-12)
    # dimensions add up
    two = squashed_gaussian_log_prob(t(0.0, 1.0), t(0.0, 0.5), t(0.0, math.log(0.5)), 2.0)
    assert two.item() == pytest.approx(-1.612085713764618 - 0.5513768722386185, abs=1e-12)


def test_squashed_density_integrates_to_one_and_matches_torch() -> None:
    mean, log_std, scale = 0.3, math.log(0.8), 2.0
    u = torch.linspace(-12, 12, 200_001, dtype=torch.float64)[:, None]
    lp = squashed_gaussian_log_prob(u, t(mean), t(log_std), scale)
    z = scale * torch.tanh(u[:, 0])
    assert torch.trapezoid(lp.exp(), z).item() == pytest.approx(1.0, abs=1e-6)

    dist = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(torch.tensor(mean, dtype=torch.float64),
                                   torch.tensor(math.exp(log_std), dtype=torch.float64)),
        [torch.distributions.TanhTransform(), torch.distributions.AffineTransform(0.0, scale)])
    some_u = torch.tensor([[-2.0], [-0.1], [0.0], [0.7], [3.0]], dtype=torch.float64)
    ours = squashed_gaussian_log_prob(some_u, t(mean), t(log_std), scale)
    theirs = dist.log_prob(scale * torch.tanh(some_u[:, 0]))
    assert torch.allclose(ours, theirs, atol=1e-9)


def test_tanh_jacobian_is_finite_where_one_minus_tanh_squared_underflows() -> None:
    u = torch.tensor([[20.0]])
    assert 1.0 - torch.tanh(u) ** 2 == 0.0  # the naive formula would give log 0
    value = log_abs_det_tanh_jacobian(u, 2.0).item()
    assert math.isfinite(value)
    assert value == pytest.approx(math.log(2.0) + 2 * (math.log(2.0) - 20.0), abs=1e-5)


def test_sample_kl_estimate_matches_numerical_kl() -> None:
    """E_{z~pi}[log pi(z) - log p(z)] (the SAC regulariser) = KL(pi || p) by quadrature, 1-D."""
    torch.manual_seed(0)
    policy = GaussianMLP(1, 1, hidden=4, layers=1)
    prior = GaussianMLP(1, 1, hidden=4, layers=1)
    with torch.no_grad():  # constant outputs: policy u ~ N(0.4, 0.6), prior z ~ N(-0.2, 0.9)
        for net, m, s in ((policy, 0.4, 0.6), (prior, -0.2, 0.9)):
            last = net.net[-1]
            last.weight.zero_()
            lo, hi = LOG_STD_BOUNDS
            raw = math.atanh(2 * (math.log(s) - lo) / (hi - lo) - 1)
            last.bias.copy_(torch.tensor([m, raw]))
    agent = SquashedGaussianSAC(policy, lambda x: x, TrainConfig(critic_hidden=8,
                                                                 critic_layers=1), 2.0, prior)
    obs = torch.zeros(400_000, 1)
    with torch.no_grad():
        z, log_pi = agent.sample(obs)
        estimate = agent.divergence(obs, z, log_pi).mean().item()
    u = torch.linspace(-10, 10, 400_001, dtype=torch.float64)[:, None]
    log_pi_u = squashed_gaussian_log_prob(u, t(0.4), t(math.log(0.6)), 2.0)
    z_u = 2.0 * torch.tanh(u)
    log_p = gaussian_log_prob(z_u, t(-0.2), t(math.log(0.9)))
    # KL = int pi(z) (log pi - log p) dz = int N(u) (log pi - log p) du
    density_u = gaussian_log_prob(u, t(0.4), t(math.log(0.6))).exp()
    exact = torch.trapezoid(density_u * (log_pi_u - log_p), u[:, 0]).item()
    assert exact > 0.1
    assert estimate == pytest.approx(exact, abs=0.01)


# -- the skill model -----------------------------------------------------------------------------
def _model(**kw) -> SpirlSkillModel:
    torch.manual_seed(0)
    cfg = SpirlModelConfig(obs_dim=4, act_dim=2, latent_dim=3, horizon=5, encoder_hidden=16,
                           decoder_hidden=16, decoder_layers=2, prior_hidden=8, prior_layers=2,
                           **kw)
    return SpirlSkillModel(cfg)


@pytest.mark.parametrize("encoder", ["lstm", "mlp"])
def test_encoder_and_decoder_are_the_stage1_modules(encoder: str) -> None:
    model = _model(encoder=encoder)
    base = SkillModel(SkillModelConfig(obs_dim=4, act_dim=2, latent_dim=3, horizon=5,
                                       encoder=encoder, encoder_hidden=16, decoder_hidden=16,
                                       decoder_layers=2))
    shapes = {k: v.shape for k, v in model.decoder.state_dict().items()}
    assert shapes == {k: v.shape for k, v in base.decoder.state_dict().items()}
    assert type(model.encoder) is type(base.encoder)
    mean, log_std = model.encode(torch.randn(7, 6, 4), torch.randn(7, 5, 2))
    assert mean.shape == log_std.shape == (7, 3)
    assert model.decode(torch.randn(7, 4), mean).abs().max() <= 1.0


def test_architecture_defaults_follow_the_stage1_model() -> None:
    spirl_cfg, stage1 = SpirlModelConfig(obs_dim=1, act_dim=1), SkillModelConfig()
    for name in ("latent_dim", "horizon", "encoder", "encoder_hidden", "decoder_hidden",
                 "decoder_layers", "decoder_norm"):
        assert getattr(spirl_cfg, name) == getattr(stage1, name), name


def test_action_norm_follows_stage_one_and_round_trips(tmp_path) -> None:
    """With `pretrain.action_norm='std'` SPiRL's encoder reads the same standardised actions
    and its reconstruction error is weighted the same way as SkillTree's."""
    rng = np.random.default_rng(0)
    obs, act = rng.normal(size=(300, 4)), np.stack([rng.choice([-1.0, 1.0], 300),
                                                   rng.normal(0.0, 0.1, 300)], 1)
    plain, std = _model(), _model(action_norm="std")
    plain.fit_normalization(obs, act)
    std.fit_normalization(obs, act)
    np.testing.assert_allclose(std.act_std.numpy(), act.std(0), rtol=1e-5)
    ow = torch.from_numpy(obs[:12].reshape(2, 6, 4)).float()
    aw = torch.from_numpy(act[:10].reshape(2, 5, 2)).float()
    x = torch.cat([plain.normalize_obs(ow)[:, :5], (aw - std.act_mean) / std.act_std], -1)
    torch.testing.assert_close(std.encode(ow, aw)[0], plain.encoder(x).chunk(2, -1)[0])
    gen = torch.Generator
    assert (std.compute_losses(ow, aw, gen().manual_seed(0))["recon"]
            > 10 * plain.compute_losses(ow, aw, gen().manual_seed(0))["recon"])
    std.eval().save(tmp_path / "m")
    again = SpirlSkillModel.load(tmp_path / "m")
    assert again.config.action_norm == "std" and torch.equal(again.act_mean, std.act_mean)
    cfg = SpirlModelConfig.from_configs(PretrainConfig(action_norm="std"), SpirlConfig(), 4, 2,
                                        None)
    assert cfg.action_norm == "std"


def test_prior_loss_reaches_only_the_prior_and_kl_weight_scales_the_kl() -> None:
    model = _model()
    obs, act = torch.randn(8, 6, 4), torch.rand(8, 5, 2) * 2 - 1
    out = model.compute_losses(obs, act, torch.Generator().manual_seed(0))
    out["prior_kl"].backward()
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in model.encoder.parameters())
    assert all(p.grad is None for p in model.decoder.parameters())
    assert any(p.grad.abs().sum() > 0 for p in model.prior.parameters())
    expected = out["recon"] + 5e-4 * out["kl"] + out["prior_kl"]
    assert out["total"].item() == pytest.approx(expected.item(), rel=1e-6)
    model.zero_grad()
    model.compute_losses(obs, act, torch.Generator().manual_seed(0))["kl"].backward()
    assert any(p.grad.abs().sum() > 0 for p in model.encoder.parameters())


def test_skill_model_and_policy_files_round_trip(tmp_path) -> None:
    model = _model(feature_names=("a", "b", "c", "d"))
    model.normalizer.fit(np.random.default_rng(0).normal(size=(50, 4)) * 3 + 1)
    model.save(tmp_path / "m")
    again = SpirlSkillModel.load(tmp_path / "m")
    obs, z = torch.randn(5, 4), torch.randn(5, 3)
    assert torch.equal(model.eval().decode(obs, z), again.decode(obs, z))
    assert again.config == model.config
    save_policy(tmp_path / "p", model.prior, 2.0, model.normalizer)
    policy, scale, normalizer = load_policy(tmp_path / "p")
    assert scale == 2.0 and torch.equal(normalizer(obs), model.normalize_obs(obs))
    assert all(torch.equal(a, b) for a, b in zip(policy(obs), model.prior(obs), strict=True))


# -- SAC -----------------------------------------------------------------------------------------
def _batch(n: int = 32, obs_dim: int = 4, seed: int = 0) -> tuple[Batch, np.ndarray]:
    rng = np.random.default_rng(seed)
    obs, next_obs = (rng.normal(size=(n, obs_dim)).astype(np.float32) for _ in range(2))
    batch = Batch(obs, np.zeros(n, np.int64), rng.random(n).astype(np.float32), next_obs,
                  rng.random(n) < 0.2, np.zeros(n, bool), np.full(n, 5, np.int32))
    return batch, rng.uniform(-2, 2, size=(n, 3)).astype(np.float32)


def test_sac_update_moves_policy_and_critics_not_the_prior_and_raises_alpha() -> None:
    model = _model()
    cfg = TrainConfig(critic_hidden=16, critic_layers=2, delta=5.0, skill_horizon=5)
    agent = SquashedGaussianSAC(model.prior, model.normalize_obs, cfg, 2.0, prior=model.prior)
    prior_before = [p.clone() for p in agent.prior.parameters()]
    policy_before = [p.clone() for p in agent.policy.parameters()]
    critic_before = [p.clone() for p in agent.critic.parameters()]
    target_before = [p.clone() for p in agent.critic_target.parameters()]
    metrics = agent.update(*_batch())
    assert all(torch.equal(a, b) for a, b in zip(prior_before, agent.prior.parameters(),
                                                 strict=True))
    assert all(torch.equal(a, b) for a, b in zip(agent.prior.parameters(),
                                                 model.prior.parameters(), strict=True))
    assert any(not torch.equal(a, b) for a, b in zip(policy_before, agent.policy.parameters(),
                                                     strict=True))
    assert any(not torch.equal(a, b) for a, b in zip(critic_before, agent.critic.parameters(),
                                                     strict=True))
    assert any(not torch.equal(a, b) for a, b in zip(target_before,
                                                     agent.critic_target.parameters(),
                                                     strict=True))
    # one Adam step on log alpha: up when the sampled divergence exceeds delta, down otherwise
    went_up = float(agent.alpha) > 1.0
    assert went_up == (metrics["charts/divergence"] > cfg.delta)
    assert all(math.isfinite(v) for v in metrics.values())


def test_deterministic_action_is_the_squashed_mean_and_bounded() -> None:
    model = _model()
    agent = SquashedGaussianSAC(model.prior, model.normalize_obs,
                                TrainConfig(critic_hidden=8, critic_layers=1), 2.0,
                                prior=model.prior)
    obs = np.random.default_rng(0).normal(size=(6, 4)).astype(np.float32) * 10
    mean, _ = model.prior(model.normalize_obs(torch.from_numpy(obs)))
    det = agent.act(obs, "deterministic")
    assert np.allclose(det, 2.0 * np.tanh(mean.detach().numpy()))
    sampled = agent.act(obs, "sample", np.random.default_rng(1))
    assert np.all(np.abs(sampled) <= 2.0) and not np.allclose(sampled, det)
    assert np.array_equal(sampled, agent.act(obs, "sample", np.random.default_rng(1)))


def test_explore_takes_the_priors_sample_in_a_prior_mix_share_of_rows() -> None:
    """With the policy's and the prior's Gaussians far apart, a row is the prior's clipped
    sample in about `prior_mix` of rows and the policy's otherwise."""
    model = _model()
    policy = GaussianMLP(model.prior.in_dim, model.prior.out_dim, 8, 1)
    prior = GaussianMLP(model.prior.in_dim, model.prior.out_dim, 8, 1)
    with torch.no_grad():
        for net, mean in ((policy, 1.0), (prior, -1.5)):
            last = net.net[-1]
            last.weight.zero_()
            last.bias.copy_(torch.tensor([mean] * net.out_dim + [-8.0] * net.out_dim))
    cfg = TrainConfig(critic_hidden=8, critic_layers=1, prior_mix=0.3)
    agent = SquashedGaussianSAC(policy, lambda x: torch.as_tensor(x), cfg, 2.0, prior=prior)
    obs = np.zeros((4000, model.prior.in_dim), dtype=np.float32)
    z = agent.act(obs, "explore", np.random.default_rng(0))
    from_prior = np.all(np.isclose(z, -1.5, atol=1e-2), axis=1)
    from_policy = np.all(np.isclose(z, 2.0 * math.tanh(1.0), atol=1e-2), axis=1)
    assert np.all(from_prior | from_policy)
    assert abs(from_prior.mean() - 0.3) < 0.03
    with pytest.raises(ValueError, match="prior"):
        SquashedGaussianSAC(policy, lambda x: torch.as_tensor(x), cfg, 2.0).act(
            obs, "explore", np.random.default_rng(0))


def test_continuous_selector_and_action_replay_keep_rows_aligned() -> None:
    select = ContinuousSelector(lambda obs: obs[:, :2] * 10, num_envs=3, dim=2)
    obs = np.arange(12, dtype=np.float32).reshape(3, 4)
    rows = select(obs)
    assert np.array_equal(rows, [0, 1, 2])
    assert torch.equal(select.table, torch.tensor(obs[:, :2] * 10))
    with pytest.raises(ValueError, match="3 envs"):
        select(obs[:2])

    replay = ActionReplay(capacity=5, obs_dim=1, act_dim=1, seed=0)
    for start in (0, 3, 6):  # 9 transitions into 5 slots: wraps around
        n = 3
        ids = np.arange(start, start + n, dtype=np.float32)
        batch = Batch(ids[:, None], np.zeros(n, np.int64), ids, ids[:, None], np.zeros(n, bool),
                      np.zeros(n, bool), np.ones(n, np.int32))
        replay.add(batch, -ids[:, None])
    assert len(replay) == 5
    sampled, actions = replay.sample(64)
    assert np.array_equal(actions[:, 0], -sampled.obs[:, 0])  # each action with its own state
    assert set(sampled.obs[:, 0].tolist()) <= {4.0, 5.0, 6.0, 7.0, 8.0}


def test_same_seed_same_update() -> None:
    def run() -> list[torch.Tensor]:
        model = _model()
        torch.manual_seed(3)
        agent = SquashedGaussianSAC(model.prior, model.normalize_obs,
                                    TrainConfig(critic_hidden=16, critic_layers=2), 2.0,
                                    prior=model.prior, seed=11)
        for seed in range(3):
            agent.update(*_batch(seed=seed))
        return [p.detach().clone() for p in agent.parameters()]

    first, second = run(), run()
    assert all(torch.equal(a, b) for a, b in zip(first, second, strict=True))


@pytest.mark.parametrize("layer_norm", [True, False])
def test_critic_has_a_layer_norm_before_every_hidden_relu_when_configured(layer_norm) -> None:
    model = _model()
    cfg = TrainConfig(critic_hidden=16, critic_layers=3, skill_horizon=5,
                      critic_layer_norm=layer_norm)
    agent = SquashedGaussianSAC(model.prior, model.normalize_obs, cfg, 2.0, prior=model.prior)
    for critic in (*agent.critic, *agent.critic_target):
        kinds = [type(m).__name__ for m in critic]
        hidden = ["Linear", "LayerNorm", "ReLU"] if layer_norm else ["Linear", "ReLU"]
        assert kinds == hidden * 3 + ["Linear"]


def _episodes(n: int = 12, length: int = 30, seed: int = 0) -> list[Episode]:
    """States on a random walk; actions a fixed function of the state, so windows are
    learnable and their posteriors depend on the first state."""
    rng = np.random.default_rng(seed)
    eps = []
    for i in range(n):
        obs = np.cumsum(rng.normal(size=(length + 1, 4)), axis=0).astype(np.float32) * 0.1
        act = np.tanh(obs[:-1, :2] + obs[:-1, 2:]).astype(np.float32)
        eps.append(Episode(observations=obs, actions=act, rewards=np.zeros(length, np.float32),
                           terminations=np.zeros(length, bool),
                           truncations=np.eye(1, length, length - 1, dtype=bool)[0],
                           id=i))
    return eps


def test_prior_refit_lowers_the_prior_to_posterior_kl_and_moves_only_the_prior() -> None:
    episodes = _episodes()
    model = _model()
    model.normalizer.fit(np.concatenate([ep.observations for ep in episodes]))
    pretrain = PretrainConfig(batch_size=32, seed=0)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    report = refit_gaussian_prior(model, episodes[:9], episodes[9:], pretrain,
                                  SpirlConfig(prior_refit_steps=300, prior_refit_lr=3e-3))
    assert report["train_prior_kl_after"] < 0.5 * report["train_prior_kl_before"]
    assert report["val_prior_kl_after"] < report["val_prior_kl_before"]
    assert report["val_kl_to_standard_normal"] > 0
    changed = {k for k, v in model.state_dict().items() if not torch.equal(v, before[k])}
    assert changed and all(k.startswith("prior.") for k in changed)
    # the recorded KL is the closed form on every window: recompute one value by hand
    x, m, ls = window_posteriors(model, episodes[9:])
    assert len(x) == 3 * (30 - 5 + 1)
    with torch.no_grad():
        by_hand = float(gaussian_kl(m, ls, *model.prior(x)).mean())
    assert report["val_prior_kl_after"] == pytest.approx(by_hand, rel=1e-6)


def test_prior_refit_off_reports_the_kl_and_changes_nothing() -> None:
    episodes = _episodes()
    model = _model()
    model.normalizer.fit(np.concatenate([ep.observations for ep in episodes]))
    before = {k: v.clone() for k, v in model.state_dict().items()}
    report = refit_gaussian_prior(model, episodes[:9], episodes[9:], PretrainConfig(),
                                  SpirlConfig(prior_refit_steps=0))
    assert set(report) == {"val_kl_to_standard_normal", "train_prior_kl_before",
                           "val_prior_kl_before"}
    assert all(torch.equal(v, before[k]) for k, v in model.state_dict().items())
