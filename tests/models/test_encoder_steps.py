"""`pretrain.encoder_steps`, `decode_context` and `effect_weight`: an encoder that reads past
the skill's h steps, a decoder that still executes h, and a head that predicts the code's effect."""

from __future__ import annotations

import json

import pytest
import torch

from skilltree.cli import main
from skilltree.config import build_config
from skilltree.config.pretrain import PretrainConfig
from skilltree.config.run import config_problems
from skilltree.fingerprint import fingerprint_fields
from skilltree.models.skill_model import SkillModel, SkillModelConfig


def small(**kw) -> PretrainConfig:
    return PretrainConfig(num_skills=4, latent_dim=2, horizon=3, encoder_hidden=8,
                          decoder_hidden=5, decoder_layers=1, prior_depth=2, **kw)


def model(**kw) -> SkillModel:
    torch.manual_seed(0)
    return SkillModel(SkillModelConfig.from_pretrain(small(**kw), 2, 1, None)).eval()


def test_the_encoder_reads_its_context_and_the_decoder_only_h_steps() -> None:
    m = model(encoder_steps=7)
    assert m.config.encoder_window == 7
    assert m.encoder.net[0].in_features == 7 * (2 + 1)  # 7 (state, action) steps, flattened
    obs, act = torch.randn(4, 8, 2), torch.rand(4, 7, 1) * 2 - 1
    z = m.encode(obs, act)
    late = act.clone()
    late[:, 6] = -late[:, 6]  # the context's last action, four steps after the skill's h = 3
    assert not torch.allclose(m.encode(obs, late), z)
    beyond = torch.cat([act, torch.ones(4, 2, 1)], 1)  # a window longer than the context
    torch.testing.assert_close(m.encode(torch.cat([obs, obs[:, :2]], 1), beyond), z)

    out = m.compute_losses(obs, act)
    codes = m.codebook[out.indices]
    pred = m.decode(obs[:, :3].reshape(12, 2), codes.repeat_interleave(3, 0))
    hand = ((pred - act[:, :3].reshape(12, 1)) ** 2).mean()  # the first h steps only
    torch.testing.assert_close(out.recon, hand)
    with pytest.raises(ValueError, match="the encoder reads 7 steps per window, got 3"):
        m.encode(obs[:, :4], act[:, :3])


def test_decode_context_scores_the_decoder_on_the_whole_context() -> None:
    m = model(encoder_steps=7, decode_context=True)
    assert m.config.decoder_window == 7 and model(encoder_steps=7).config.decoder_window == 3
    obs, act = torch.randn(4, 8, 2), torch.rand(4, 7, 1) * 2 - 1
    out = m.compute_losses(obs, act)
    codes = m.codebook[out.indices]
    pred = m.decode(obs[:, :7].reshape(28, 2), codes.repeat_interleave(7, 0))
    torch.testing.assert_close(out.recon, ((pred - act.reshape(28, 1)) ** 2).mean())
    picked = torch.tensor([[6, 4]] * 4)  # `decoder_steps` may now pick steps past h
    part = m.compute_losses(obs, act, decoder_steps=picked)
    pred = m.decode(obs[:, [6, 4]].reshape(8, 2), codes.repeat_interleave(2, 0))
    torch.testing.assert_close(part.recon, ((pred - act[:, [6, 4]].reshape(8, 1)) ** 2).mean())


def test_the_effect_loss_predicts_the_state_change_over_the_context() -> None:
    m = model(encoder_steps=7, effect_weight=0.5)
    obs, act = torch.randn(4, 8, 2), torch.rand(4, 7, 1) * 2 - 1
    with torch.no_grad():
        m.obs_mean.copy_(torch.tensor([1.0, -1.0]))
        m.obs_std.copy_(torch.tensor([2.0, 0.5]))
    out = m.compute_losses(obs, act)
    first, last = (obs[:, 0] - m.obs_mean) / m.obs_std, (obs[:, 7] - m.obs_mean) / m.obs_std
    pred = m.effect_head(torch.cat([first, m.codebook[out.indices]], -1))
    torch.testing.assert_close(out.effect, ((pred - (last - first)) ** 2).mean())
    torch.testing.assert_close(out.total, out.recon + out.codebook + 0.25 * out.commitment
                               + out.prior_ce + 0.5 * out.effect)
    m.zero_grad()
    out.effect.backward()  # the effect reaches the encoder (straight through the code)
    assert m.encoder.net[0].weight.grad.abs().sum() > 0
    assert model().compute_losses(obs[:, :4], act[:, :3]).effect is None
    assert not hasattr(model(), "effect_head")


def test_effect_features_narrow_the_predicted_change(tmp_path, capsys) -> None:
    torch.manual_seed(0)
    cfg = SkillModelConfig.from_pretrain(small(encoder_steps=7, effect_weight=1.0,
                                               effect_features=("kettle_*",)),
                                         3, 1, ("joint", "kettle_x", "kettle_y"))
    assert cfg.effect_features == ("kettle_x", "kettle_y") and cfg.effect_indices() == [1, 2]
    m = SkillModel(cfg).eval()
    assert m.effect_head[-1].out_features == 2
    obs, act = torch.randn(4, 8, 3), torch.rand(4, 7, 1) * 2 - 1
    out = m.compute_losses(obs, act)
    change = m.normalize_obs(obs[:, 7]) - m.normalize_obs(obs[:, 0])
    pred = m.effect_head(torch.cat([m.normalize_obs(obs[:, 0]), m.codebook[out.indices]], -1))
    torch.testing.assert_close(out.effect, ((pred - change[:, 1:]) ** 2).mean())
    m.save(tmp_path / "e")
    assert SkillModel.load(tmp_path / "e").config == cfg
    cfg = build_config("minikitchen-mkbl",
                       file_overrides={"pretrain": {"effect_features": ["kettle_*"]}})
    assert "pretrain.effect_features needs pretrain.effect_weight > 0" in config_problems(cfg)
    assert main(["pretrain", "--env", "minikitchen-mkbl", "--pretrain.effect-weight", "1",
                 "--pretrain.effect-features", "nosuch_*", "--no-progress"]) != 0
    assert "pretrain.effect_features: 'nosuch_*' matches none" in capsys.readouterr().err


def test_default_files_are_unchanged_and_the_context_round_trips(tmp_path) -> None:
    plain = model()
    assert plain.config.encoder_window == 3
    plain.save(tmp_path / "p")
    stored = json.loads((tmp_path / "p.json").read_text())["config"]
    new = {"encoder_steps", "decode_context", "effect_weight", "effect_features"}
    assert not new & set(stored) and not new & set(fingerprint_fields(small()))
    assert fingerprint_fields(small(encoder_steps=7))["encoder_steps"] == 7
    m = model(encoder_steps=7, decode_context=True, effect_weight=0.5)
    m.save(tmp_path / "m")
    again = SkillModel.load(tmp_path / "m")
    assert again.config == m.config
    obs, act = torch.randn(5, 8, 2), torch.rand(5, 7, 1)
    torch.testing.assert_close(again.encode(obs, act), m.encode(obs, act))
    torch.testing.assert_close(again.compute_losses(obs, act).effect,
                               m.compute_losses(obs, act).effect)


def test_a_context_shorter_than_h_is_refused_before_any_work(capsys) -> None:
    with pytest.raises(ValueError, match="encoder_steps must be 0 or >= horizon=3, got 2"):
        model(encoder_steps=2)
    cfg = build_config("minikitchen-mkbl", file_overrides={"pretrain": {"encoder_steps": 4}})
    assert any("pretrain.encoder_steps must be 0 (= h) or >= pretrain.horizon (10), got 4" in p
               for p in config_problems(cfg))
    assert main(["pretrain", "--env", "minikitchen-mkbl", "--pretrain.encoder-steps", "4",
                 "--no-progress"]) != 0
    assert "pretrain.encoder_steps must be 0 (= h)" in capsys.readouterr().err
    cfg = build_config("minikitchen-mkbl", file_overrides={"pretrain": {"decode_context": True}})
    assert any("pretrain.decode_context needs pretrain.encoder_steps > pretrain.horizon (10), "
               "got 0" in p for p in config_problems(cfg))
    cfg = build_config("minikitchen-mkbl", file_overrides={"pretrain": {"effect_weight": -1}})
    assert "pretrain.effect_weight must be >= 0, got -1.0" in config_problems(cfg)
