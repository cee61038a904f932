"""`pretrain.decoder_features`: the skill decoder reads a named subset of the state."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from skilltree.baselines.spirl.model import SpirlModelConfig, SpirlSkillModel
from skilltree.config.baselines import SpirlConfig
from skilltree.config.pretrain import PretrainConfig
from skilltree.errors import SkillTreeError
from skilltree.fingerprint import fingerprint_fields
from skilltree.models.features import feature_indices, match_features
from skilltree.models.skill_model import SkillModel, SkillModelConfig

NAMES = ("joint1", "joint2", "finger", "kettle_x", "microwave_angle")


def small(**kw) -> PretrainConfig:
    return PretrainConfig(num_skills=4, latent_dim=3, horizon=5, encoder_hidden=8,
                          decoder_hidden=8, decoder_layers=1, prior_depth=2, **kw)


def test_patterns_select_names_in_observation_order() -> None:
    assert match_features(["finger", "joint*"], NAMES, "k") == ("joint1", "joint2", "finger")
    assert feature_indices(("joint2", "finger"), NAMES) == [1, 2]


@pytest.mark.parametrize("patterns, names, expected", [
    (["joint*", "kettel_*"], NAMES, "k.x: 'kettel_*' matches none of the 5 observation features"),
    ([], NAMES, "k.x: give at least one feature name or pattern"),
    (["joint*"], None, "k.x: the observations have no feature names"),
])
def test_a_pattern_that_selects_nothing_is_an_error_naming_the_key(patterns, names,
                                                                   expected) -> None:
    with pytest.raises(SkillTreeError, match="^" + expected.replace("*", r"\*")):
        match_features(patterns, names, "k.x")


def _decode_pairs(model, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Actions for random states, for the same states with the unselected features changed, and
    with a selected feature changed."""
    g = torch.Generator().manual_seed(seed)
    obs, z = torch.randn(16, len(NAMES), generator=g), torch.randn(16, 3, generator=g)
    objects = obs.clone()
    objects[:, 3:] += 5.0  # kettle_x, microwave_angle: not read by the decoder
    joints = obs.clone()
    joints[:, 0] += 5.0
    with torch.no_grad():
        return model.decode(obs, z), model.decode(objects, z), model.decode(joints, z)


def test_the_skill_decoder_reads_only_its_features_and_round_trips(tmp_path) -> None:
    torch.manual_seed(0)
    cfg = SkillModelConfig.from_pretrain(small(decoder_features=("joint*", "finger")),
                                         len(NAMES), 2, NAMES)
    assert cfg.decoder_features == ("joint1", "joint2", "finger")
    model = SkillModel(cfg)
    assert model.decoder[0].in_features == 3 + 3  # three features and the 3-dim code
    base, objects, joints = _decode_pairs(model)
    assert torch.equal(base, objects) and not torch.allclose(base, joints)
    model.save(tmp_path / "m")
    again = SkillModel.load(tmp_path / "m")
    assert again.config == cfg and torch.equal(_decode_pairs(again)[0], base)


def test_by_default_the_decoder_reads_the_whole_state_and_files_are_unchanged(tmp_path) -> None:
    model = SkillModel(SkillModelConfig.from_pretrain(small(), len(NAMES), 2, NAMES))
    base, objects, _ = _decode_pairs(model)
    assert not torch.allclose(base, objects)
    model.save(tmp_path / "m")
    assert "decoder_features" not in json.loads((tmp_path / "m.json").read_text())["config"]
    # Runs made before the option existed keep their fingerprints (and so their artifacts).
    assert "decoder_features" not in fingerprint_fields(small())
    assert list(fingerprint_fields(small(decoder_features=("joint*",)))["decoder_features"]) == [
        "joint*"]


def test_spirls_decoder_takes_the_same_option(tmp_path) -> None:
    torch.manual_seed(0)
    cfg = SpirlModelConfig.from_configs(small(decoder_features=("joint*", "finger")),
                                        SpirlConfig(), len(NAMES), 2, NAMES)
    model = SpirlSkillModel(cfg)
    model.fit_normalization(np.random.default_rng(0).normal(size=(50, len(NAMES))),
                            np.zeros((50, 2)))
    base, objects, joints = _decode_pairs(model)
    assert torch.equal(base, objects) and not torch.allclose(base, joints)
    model.save(tmp_path / "s")
    assert torch.equal(_decode_pairs(SpirlSkillModel.load(tmp_path / "s"))[0], base)
