"""`pretrain.decoder_conditioning`: the bilinear decoder adds a code-dependent map of the state."""

from __future__ import annotations

import json

import pytest
import torch

from skilltree.baselines.spirl.model import SpirlModelConfig, SpirlSkillModel
from skilltree.config.baselines import SpirlConfig
from skilltree.config.pretrain import PretrainConfig
from skilltree.fingerprint import fingerprint_fields
from skilltree.models.decoder import SkillDecoder
from skilltree.models.skill_model import SkillModel, SkillModelConfig

NAMES = ("joint1", "joint2", "finger", "kettle_x")


def small(**kw) -> PretrainConfig:
    return PretrainConfig(num_skills=4, latent_dim=2, horizon=5, encoder_hidden=8,
                          decoder_hidden=3, decoder_layers=1, prior_depth=2, **kw)


def test_bilinear_term_is_the_codes_linear_map_of_the_state() -> None:
    torch.manual_seed(0)
    concat = SkillDecoder(2, 2, 1, hidden=3, layers=1, norm="none")
    bilinear = SkillDecoder(2, 2, 1, hidden=3, layers=1, norm="none", conditioning="bilinear")
    bilinear.load_state_dict({**concat.state_dict(), "bilinear": torch.zeros(2, 2, 3)})
    x, z = torch.tensor([[1.0, -2.0]]), torch.tensor([[0.5, 3.0]])
    # zero-initialised: the same decoder as the concatenating one
    torch.testing.assert_close(bilinear(x, z), concat(x, z))
    with torch.no_grad():
        bilinear.bilinear.zero_()
        bilinear.bilinear[1, 0, 2] = 1.0  # code dim 1 x state dim 0 -> hidden unit 2
        bilinear.bilinear[0, 1, 0] = 2.0  # code dim 0 x state dim 1 -> hidden unit 0
    first = concat[0](torch.cat([x, z], -1))
    hand = first + torch.tensor([[2.0 * 0.5 * -2.0, 0.0, 3.0 * 1.0]])  # [-2, 0, 3]
    torch.testing.assert_close(bilinear(x, z), concat[3](concat[2](concat[1](hand))))


def test_bilinear_skill_model_round_trips_and_default_files_are_unchanged(tmp_path) -> None:
    torch.manual_seed(0)
    cfg = SkillModelConfig.from_pretrain(small(decoder_conditioning="bilinear",
                                               decoder_features=("joint*",)), 4, 2, NAMES)
    model = SkillModel(cfg)
    assert model.decoder.bilinear.shape == (2, 2, 3)  # code dims x decoder features x hidden
    with torch.no_grad():
        model.decoder.bilinear.normal_()
    obs, z = torch.randn(6, 4), torch.randn(6, 2)
    model.save(tmp_path / "m")
    again = SkillModel.load(tmp_path / "m")
    assert again.config == cfg
    torch.testing.assert_close(again.decode(obs, z), model.eval().decode(obs, z))
    plain = SkillModel(SkillModelConfig.from_pretrain(small(), 4, 2, NAMES))
    plain.save(tmp_path / "p")
    assert "decoder_conditioning" not in json.loads((tmp_path / "p.json").read_text())["config"]
    assert not hasattr(plain.decoder, "bilinear")
    assert "decoder_conditioning" not in fingerprint_fields(small())
    assert fingerprint_fields(small(decoder_conditioning="bilinear"))[
        "decoder_conditioning"] == "bilinear"


def test_spirl_decoder_gets_the_same_conditioning(tmp_path) -> None:
    cfg = SpirlModelConfig.from_configs(small(decoder_conditioning="bilinear"), SpirlConfig(),
                                        4, 2, NAMES)
    model = SpirlSkillModel(cfg)
    assert model.decoder.conditioning == "bilinear" and model.decoder.bilinear.shape == (2, 4, 3)
    model.save(tmp_path / "s")
    assert SpirlSkillModel.load(tmp_path / "s").config == cfg


def test_unknown_conditioning_is_refused() -> None:
    with pytest.raises(ValueError, match="conditioning must be 'concat' or 'bilinear'"):
        SkillDecoder(2, 2, 1, hidden=3, layers=1, norm="none", conditioning="film")  # type: ignore[arg-type]
