"""Stage 1's optional action standardisation: the loss, the encoder's input, files."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from skilltree.models.skill_model import SkillModel, SkillModelConfig, reconstruction_loss

OBS, ACT, H = 4, 3, 5


def config(**kw) -> SkillModelConfig:
    base = dict(obs_dim=OBS, act_dim=ACT, num_skills=4, latent_dim=3, horizon=H,
                encoder_hidden=8, decoder_hidden=8, decoder_layers=1, prior_depth=2)
    return SkillModelConfig(**{**base, **kw})


def data(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    obs = rng.normal(2.0, 3.0, (200, OBS))
    act = np.stack([rng.choice([-1.0, 1.0], 200), rng.normal(0.1, 0.2, 200),
                    rng.normal(-0.3, 0.05, 200)], 1)
    return obs, act


def test_reconstruction_loss_by_hand() -> None:
    pred = torch.tensor([[0.5, 0.0], [1.0, -1.0]])
    target = torch.tensor([[0.0, 0.2], [0.0, -0.5]])
    # errors^2: [0.25, 0.04], [1.0, 0.25] -> mean 0.385
    assert reconstruction_loss(pred, target).item() == pytest.approx(0.385)
    # divided by variances [0.25, 0.01]: [1.0, 4.0], [4.0, 25.0] -> mean 8.5
    std = torch.tensor([0.5, 0.1])
    assert reconstruction_loss(pred, target, std).item() == pytest.approx(8.5)


def test_std_model_reads_standardised_actions_and_weights_its_loss() -> None:
    obs, act = data()
    torch.manual_seed(0)
    raw = SkillModel(config()).set_normalization(obs)
    torch.manual_seed(0)
    std = SkillModel(config(action_norm="std")).set_normalization(obs, act)
    np.testing.assert_allclose(std.act_mean.numpy(), act.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(std.act_std.numpy(), act.std(0), rtol=1e-5)
    ow = torch.from_numpy(obs[: 2 * (H + 1)].reshape(2, H + 1, OBS)).float()
    aw = torch.from_numpy(act[: 2 * H].reshape(2, H, ACT)).float()
    standardised = (aw - std.act_mean) / std.act_std
    expected = raw.encoder(torch.cat([raw.normalize_obs(ow)[:, :H], standardised], -1))
    torch.testing.assert_close(std.encode(ow, aw), expected)
    # Same weights, same decoder output: only the loss's per-dimension weights differ.
    losses_std, losses_raw = std.compute_losses(ow, aw), raw.compute_losses(ow, aw)
    assert losses_std.recon.item() > 10 * losses_raw.recon.item() > 0  # dims 2-3 have std < 0.2


def test_std_model_needs_actions_and_round_trips(tmp_path) -> None:
    obs, act = data()
    m = SkillModel(config(action_norm="std"))
    with pytest.raises(ValueError, match="needs the dataset's actions"):
        m.set_normalization(obs)
    m.set_normalization(obs, act).eval()
    m.save(tmp_path / "sm")
    r = SkillModel.load(tmp_path / "sm")
    assert r.config.action_norm == "std" and torch.equal(r.act_std, m.act_std)
    ow = torch.from_numpy(obs[: H + 1][None]).float()
    aw = torch.from_numpy(act[:H][None]).float()
    assert torch.equal(r.encode(ow, aw), m.encode(ow, aw))
    # The default model has no action buffers, so files written before the option load as is.
    assert "act_std" not in SkillModel(config()).state_dict()


def test_bad_action_norm_is_refused() -> None:
    with pytest.raises(ValueError, match="action_norm must be"):
        config(action_norm="minmax").validate()
