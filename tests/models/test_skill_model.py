"""SkillModel: shapes, gradient routing (straight-through, prior isolation), files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from skilltree.errors import ArtifactError
from skilltree.io import read_json, write_json
from skilltree.models.skill_model import SkillModel, SkillModelConfig

OBS, ACT, H = 5, 3, 4
NAMES = tuple(f"f{i}" for i in range(OBS))


def tiny_config(**kw) -> SkillModelConfig:
    base = dict(
        obs_dim=OBS,
        act_dim=ACT,
        num_skills=6,
        latent_dim=4,
        horizon=H,
        encoder_hidden=16,
        decoder_hidden=16,
        decoder_layers=2,
        prior_depth=3,
        feature_names=NAMES,
    )
    return SkillModelConfig(**{**base, **kw})


def batch(b: int = 8, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    obs = 3.0 + 2.0 * torch.randn(b, H + 1, OBS, generator=g)
    act = torch.rand(b, H, ACT, generator=g) * 2 - 1
    return obs, act


def model(**kw) -> SkillModel:
    torch.manual_seed(0)
    m = SkillModel(tiny_config(**kw))
    obs, _ = batch(64, seed=9)
    return m.set_normalization(obs.reshape(-1, OBS))


def grads(module: torch.nn.Module) -> list[torch.Tensor | None]:
    return [p.grad for p in module.parameters()]


def test_shapes_and_tanh_range() -> None:
    m = model()
    obs, act = batch()
    z_e = m.encode(obs, act)
    assert z_e.shape == (8, 4)
    z_q, idx = m.quantize(z_e)
    assert z_q.shape == (8, 4) and idx.dtype == torch.long and idx.shape == (8,)
    torch.testing.assert_close(z_q, m.codebook[idx])
    assert torch.equal(m.skill_index(obs, act), idx)
    a = m.decode(1e4 * obs[:, 0], 1e4 * z_q)  # huge inputs still give actions in [-1, 1]
    assert a.shape == (8, ACT) and a.abs().max() <= 1.0
    assert m.prior_log_probs(obs[:, 0]).shape == (8, 6)
    assert isinstance(m.codebook, torch.nn.Parameter) and m.codebook.shape == (6, 4)


def test_decoder_gradient_reaches_encoder_but_not_codebook() -> None:
    m = model()
    out = m.compute_losses(*batch())
    out.recon.backward()
    assert all(g is not None and g.abs().sum() > 0 for g in grads(m.encoder))
    assert m.codebook.grad is None
    assert all(g is None for g in grads(m.prior))


def test_codebook_loss_moves_only_selected_codes() -> None:
    m = model()
    out = m.compute_losses(*batch())
    out.codebook.backward()
    assert all(g is None for g in grads(m.encoder))
    rows = m.codebook.grad.abs().sum(1) > 0
    assert rows.tolist() == [k in set(out.indices.tolist()) for k in range(6)]


def test_prior_loss_leaves_encoder_codebook_and_decoder_untouched() -> None:
    m = model()
    out = m.compute_losses(*batch())
    out.prior_ce.backward()
    for part in (m.encoder, m.decoder):
        assert all(g is None for g in grads(part))
    assert m.codebook.grad is None
    assert all(g is not None and g.abs().sum() > 0 for g in grads(m.prior))

    # And an optimiser step on the prior's loss changes the prior only.
    m.zero_grad(set_to_none=True)
    before = {n: p.detach().clone() for n, p in m.named_parameters()}
    opt = torch.optim.RAdam(m.parameters(), lr=0.1)
    m.compute_losses(*batch()).prior_ce.backward()
    opt.step()
    for n, p in m.named_parameters():
        assert torch.equal(p, before[n]) != n.startswith("prior."), n


def test_total_loss_composition() -> None:
    m = model(beta=0.25)
    out = m.compute_losses(*batch())
    expected = out.recon + out.codebook + 0.25 * out.commitment + out.prior_ce
    torch.testing.assert_close(out.total, expected)
    # Action targets outside [-1, 1] are clipped before the MSE (tanh cannot reach them).
    obs, act = batch()
    out_big = m.compute_losses(obs, act * 10)
    out_clip = m.compute_losses(obs, (act * 10).clamp(-1, 1))
    torch.testing.assert_close(out_big.recon, out_clip.recon)


def test_normalisation_statistics_and_constant_features() -> None:
    m = SkillModel(tiny_config())
    data = np.random.default_rng(0).normal(2.0, 3.0, size=(1000, OBS)).astype(np.float32)
    data[:, 4] = 7.0  # a constant feature
    m.set_normalization(data)
    np.testing.assert_allclose(m.obs_mean.numpy(), data.mean(0), rtol=1e-5)
    np.testing.assert_allclose(m.obs_std.numpy()[:4], data.std(0)[:4], rtol=1e-4)
    assert m.obs_std[4].item() == 1.0
    x = torch.tensor(data[:3])
    torch.testing.assert_close(m.normalize_obs(x), (x - m.obs_mean) / m.obs_std)
    assert torch.all(m.normalize_obs(x)[:, 4] == 0)
    with pytest.raises(ValueError, match="obs_dim"):
        m.normalize_obs(torch.zeros(2, OBS + 1))


def test_normalised_states_are_clipped_and_old_files_load_unclipped(tmp_path) -> None:
    m = SkillModel(tiny_config())
    m.set_normalization(np.random.default_rng(0).normal(0.0, 1.0, (1000, OBS)).astype(np.float32))
    far = m.obs_mean + torch.tensor([50.0, -50.0, 3.0, 0.0, 0.0]) * m.obs_std  # 50 stds away
    z = m.normalize_obs(far[None])[0]
    torch.testing.assert_close(z, torch.tensor([10.0, -10.0, 3.0, 0.0, 0.0]))
    unclipped = SkillModel(tiny_config(obs_clip=None))
    unclipped.load_state_dict(m.state_dict())
    torch.testing.assert_close(unclipped.normalize_obs(far[None])[0][:2],
                               torch.tensor([50.0, -50.0]), rtol=1e-4, atol=1e-4)
    # A model file written before `obs_clip` existed was trained without a clip.
    m.save(tmp_path / "m")
    meta = read_json(tmp_path / "m.json")
    del meta["config"]["obs_clip"]
    write_json(tmp_path / "m.json", meta)
    assert SkillModel.load(tmp_path / "m").config.obs_clip is None


def test_layer_norm_decoder_does_not_depend_on_the_batch() -> None:
    """The decoder acts on 1 env exactly as on a training batch (no batch statistics)."""
    m = model()
    m.train()
    obs, _ = batch(16)
    z = m.codebook[torch.arange(16) % 6]
    full = m.decode(obs[:, 0], z)
    for i in (0, 7):
        torch.testing.assert_close(m.decode(obs[i : i + 1, 0], z[i : i + 1]), full[i : i + 1])


@pytest.mark.parametrize("encoder", ["lstm", "mlp"])
def test_save_load_identical_predictions(tmp_path, encoder: str) -> None:
    m = model(encoder=encoder).eval()
    with torch.no_grad():
        m.codebook.add_(torch.randn_like(m.codebook))
    obs, act = batch(32, seed=4)
    m.save(tmp_path / "sm")
    assert (tmp_path / "sm.safetensors").exists() and (tmp_path / "sm.json").exists()
    meta = json.loads((tmp_path / "sm.json").read_text())
    assert meta["config"]["encoder"] == encoder and meta["config"]["feature_names"] == list(NAMES)
    r = SkillModel.load(tmp_path / "sm")
    assert r.config == m.config and r.prior.feature_names == NAMES
    with torch.no_grad():
        assert torch.equal(r.encode(obs, act), m.encode(obs, act))
        assert torch.equal(r.skill_index(obs, act), m.skill_index(obs, act))
        z = m.codebook[m.skill_index(obs, act)]
        assert torch.equal(r.decode(obs[:, 0], z), m.decode(obs[:, 0], z))
        assert torch.equal(r.prior_log_probs(obs[:, 0]), m.prior_log_probs(obs[:, 0]))
        assert torch.equal(r.obs_mean, m.obs_mean) and torch.equal(r.obs_std, m.obs_std)


def test_load_refuses_mismatched_or_foreign_files(tmp_path) -> None:
    m = model()
    m.save(tmp_path / "sm")
    meta = json.loads((tmp_path / "sm.json").read_text())
    meta["config"]["num_skills"] = 7
    (tmp_path / "bad.json").write_text(json.dumps(meta))
    (tmp_path / "bad.safetensors").write_bytes((tmp_path / "sm.safetensors").read_bytes())
    with pytest.raises(ArtifactError, match="do not match the config"):
        SkillModel.load(tmp_path / "bad")
    (tmp_path / "other.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ArtifactError, match="not a skilltree skill model"):
        SkillModel.load(tmp_path / "other")
    with pytest.raises(ArtifactError, match="file not found"):
        SkillModel.load(tmp_path / "missing")


def test_config_presets_and_validation() -> None:
    assert SkillModelConfig.preset("calvin", obs_dim=3, act_dim=2).num_skills == 8
    c = SkillModelConfig.preset("minikitchen", obs_dim=3, act_dim=2)
    assert (c.num_skills, c.latent_dim, c.horizon, c.beta) == (16, 10, 10, 0.25)
    with pytest.raises(ValueError, match="no skill-model preset"):
        SkillModelConfig.preset("atari")
    with pytest.raises(ValueError, match="obs_dim and act_dim must be set"):
        SkillModel(SkillModelConfig())
    with pytest.raises(ValueError, match="feature_names"):
        SkillModel(tiny_config(feature_names=("a",)))


def test_decoder_step_subset_scores_exactly_those_steps() -> None:
    m = model()
    obs, act = batch()
    everything = torch.arange(H).repeat(8, 1)
    torch.testing.assert_close(
        m.compute_losses(obs, act, everything).recon, m.compute_losses(obs, act).recon
    )
    steps = torch.tensor([[0, 3]] * 4 + [[1, 2]] * 4)
    out = m.compute_losses(obs, act, steps)
    with torch.no_grad():
        z = m.codebook[m.skill_index(obs, act)]
        rows = torch.arange(8)[:, None]
        s, a = obs[rows, steps], act[rows, steps]
        pred = m.decode(s.reshape(16, OBS), z.repeat_interleave(2, 0))
        expected = (pred - a.reshape(16, ACT)).pow(2).mean()
    torch.testing.assert_close(out.recon, expected)
