"""`pretrain.decoder_slots`: the decoder attends over the object bindings of relational names."""

from __future__ import annotations

import json

import pytest
import torch

from skilltree.baselines.spirl.model import SpirlModelConfig, SpirlSkillModel
from skilltree.config.baselines import SpirlConfig
from skilltree.config.pretrain import PretrainConfig
from skilltree.errors import SkillTreeError
from skilltree.fingerprint import fingerprint_fields
from skilltree.models.decoder import SkillDecoder
from skilltree.models.skill_model import SkillModel, SkillModelConfig
from skilltree.models.slots import binding_slots

AX = ("x", "y", "z")
NAMES = ("joint1", *(f"a_from_effector_{a}" for a in AX), "a_turn",
         *(f"b_from_effector_{a}" for a in AX), "b_turn", *(f"pad_from_a_{a}" for a in AX),
         *(f"pad_from_b_{a}" for a in AX))


def test_bindings_are_found_by_name_with_one_layout():
    slots = binding_slots(NAMES, "k")
    assert slots == (("a_from_effector_x", "a_from_effector_y", "a_from_effector_z", "a_turn",
                      "pad_from_a_x", "pad_from_a_y", "pad_from_a_z"),
                     ("b_from_effector_x", "b_from_effector_y", "b_from_effector_z", "b_turn",
                      "pad_from_b_x", "pad_from_b_y", "pad_from_b_z"))
    with pytest.raises(SkillTreeError, match="^pretrain.decoder_slots: the observation has no "
                                             "object bindings"):
        binding_slots(("joint1", "kettle_x"), "pretrain.decoder_slots")
    with pytest.raises(SkillTreeError, match="slots differ in length"):
        binding_slots(tuple(n for n in NAMES if n != "b_turn"), "k")


def test_office_relational_layout_has_a_binding_per_put_and_stack():
    pytest.importorskip("ogbench")
    from skilltree.envs.cube import RELATIONAL_FEATURES
    from skilltree.envs.manipspace import ROBOT_FEATURES

    slots = binding_slots((*ROBOT_FEATURES, *RELATIONAL_FEATURES), "k")
    assert len(slots) == 9 + 6 and {len(s) for s in slots} == {9}
    assert ("cube_b_from_effector_x", "cube_b_turn_cos4", "above_cube_c_from_cube_b_z") == (
        slots[12][0], slots[12][3], slots[12][8])  # after the 9 puts: a on b, a on c, b on a


def test_attention_reads_the_weighted_slot_uniform_at_first():
    torch.manual_seed(0)
    decoder = SkillDecoder(4, 2, 1, hidden=3, layers=1, norm="none", slots=[[0, 1], [2, 3]])
    x, z = torch.tensor([[1.0, 2.0, 5.0, 7.0]]), torch.tensor([[1.0, 0.0]])
    first = decoder[0]
    torch.testing.assert_close(decoder.attention(z), torch.tensor([[0.5, 0.5]]))

    def expected(read):
        h = first(torch.cat([x, read, z], -1))
        return decoder[3](decoder[2](decoder[1](h)))
    torch.testing.assert_close(decoder(x, z), expected(torch.tensor([[3.0, 4.5]])))
    with torch.no_grad():
        decoder.slot_query[1, 0] = 50.0  # code dim 0 picks slot 1
    torch.testing.assert_close(decoder(x, z), expected(torch.tensor([[5.0, 7.0]])))
    assert first.in_features == 4 + 2 + 2  # the state, the read slot, the code


def test_slot_model_round_trips_and_default_files_are_unchanged(tmp_path):
    def small(**kw):
        return PretrainConfig(num_skills=4, latent_dim=2, horizon=5, encoder_hidden=8,
                              decoder_hidden=8, decoder_layers=1, prior_depth=2, **kw)
    cfg = SkillModelConfig.from_pretrain(small(decoder_slots=True), len(NAMES), 2, NAMES)
    assert cfg.decoder_slots == binding_slots(NAMES, "k")
    model = SkillModel(cfg)
    with torch.no_grad():
        model.decoder.slot_query.normal_()
    obs, z = torch.randn(5, len(NAMES)), torch.randn(5, 2)
    model.save(tmp_path / "m")
    again = SkillModel.load(tmp_path / "m")
    assert again.config == cfg
    torch.testing.assert_close(again.decode(obs, z), model.eval().decode(obs, z))
    SkillModel(SkillModelConfig.from_pretrain(small(), len(NAMES), 2, NAMES)).save(tmp_path / "p")
    assert "decoder_slots" not in json.loads((tmp_path / "p.json").read_text())["config"]
    assert "decoder_slots" not in fingerprint_fields(small())
    spirl = SpirlSkillModel(SpirlModelConfig.from_configs(small(decoder_slots=True), SpirlConfig(),
                                                          len(NAMES), 2, NAMES))
    assert spirl.decoder.slot_index.tolist() == [[1, 2, 3, 4, 9, 10, 11], [5, 6, 7, 8, 12, 13, 14]]
    spirl.save(tmp_path / "s")
    assert SpirlSkillModel.load(tmp_path / "s").config == spirl.config
