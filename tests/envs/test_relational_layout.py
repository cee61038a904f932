"""The Office-like relational observation layout (`obs_layout=relational`, the `ogbench` extra)."""

from __future__ import annotations

import json

import gymnasium
import numpy as np
import pytest

pytest.importorskip("ogbench")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from skilltree.cli import main  # noqa: E402
from skilltree.config import build_config  # noqa: E402
from skilltree.config.run import config_problems  # noqa: E402
from skilltree.envs.cube import OFFICE, RELATIONAL_FEATURES, CubeTaskEnv, relational_features  # noqa: E402
from skilltree.envs.factory import load_play_data, make_env  # noqa: E402
from skilltree.envs.scene import SceneTaskEnv  # noqa: E402
from skilltree.errors import SkillTreeError  # noqa: E402
from skilltree.models.skill_model import SkillModel  # noqa: E402
from skilltree.pretrain import FINAL_MODEL_NAME  # noqa: E402


def test_relational_env_passes_the_checker_and_appends_the_features():
    env = gymnasium.make("Cube-Office-v0", obs_layout="relational").unwrapped
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
    assert obs.shape == (39 + 63,) and env.feature_names[39:] == RELATIONAL_FEATURES
    np.testing.assert_allclose(obs[39:], relational_features(obs[None, :39])[0], atol=1e-6)
    env.close()


def test_reset_to_observation_takes_either_layout_and_checks_the_width():
    env = CubeTaskEnv(OFFICE, obs_layout="relational")
    obs, _ = env.reset(seed=1)
    for layout in (obs, obs[:39]):
        np.testing.assert_allclose(env.reset_to_observation(layout, seed=2), obs, atol=1e-5)
    with pytest.raises(ValueError, match=r"shape \(102,\) \(or the absolute layout's \(39,\)\)"):
        env.reset_to_observation(obs[:50])
    env.close()


def test_a_family_without_relational_features_refuses_the_layout():
    with pytest.raises(SkillTreeError, match="Scene family has no relational observation"):
        SceneTaskEnv((), obs_layout="relational")
    cfg = build_config("kitchen-mkbl", file_overrides={"obs_layout": "relational"})
    assert any("obs_layout=relational: the kitchen family has no relational features" in p
               for p in config_problems(cfg))


def test_decoder_slots_need_the_relational_layout(capsys):
    assert main(["pretrain", "--env", "office", "--pretrain.decoder-slots", "--no-progress"]) != 0
    assert "pretrain.decoder_slots: the observation has no object bindings" in (
        capsys.readouterr().err)


def test_the_layout_changes_the_fingerprint_of_every_stage_after_collection():
    plain, relational = build_config("office"), build_config(
        "office", file_overrides={"obs_layout": "relational"})
    assert build_config("office", file_overrides={"obs_layout": "absolute"}).stage_fingerprint(
        "pretrain") == plain.stage_fingerprint("pretrain")  # the default: as before the option
    assert relational.stage_fingerprint("collect") == plain.stage_fingerprint("collect")
    for stage in ("pretrain", "train", "evaluate"):
        assert relational.stage_fingerprint(stage) != plain.stage_fingerprint(stage)
    assert relational.dataset_ref() == plain.dataset_ref()  # the same play data


def test_absolute_play_data_is_extended_on_loading_and_feeds_pretrain(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    flags = ["--env", "office", "--budget", "tiny", "--collect.episodes", "2",
             "--collect.workers", "1", "--no-progress", "--obs-layout", "relational"]
    assert main(["collect", *flags]) == 0
    cfg = build_config("office", "tiny", file_overrides={"obs_layout": "relational",
                                                       "collect": {"episodes": 2}})
    data = load_play_data(cfg.preset, cfg.dataset_ref())
    absolute = load_play_data(build_config("office", "tiny").preset, cfg.dataset_ref())
    assert data.observation_dim == 102 and data.feature_names[39:] == RELATIONAL_FEATURES
    for ep, raw in zip(data.episodes, absolute.episodes, strict=True):
        np.testing.assert_array_equal(ep.observations[:, :39], raw.observations)
        np.testing.assert_allclose(ep.observations[:, 39:], relational_features(raw.observations),
                                   atol=1e-6)
    env = make_env(cfg.preset, 2, seed=0)
    assert env.obs_dim == 102 and tuple(env.feature_names) == data.feature_names
    env.close()
    assert main(["pretrain", *flags]) == 0
    run_dir = tmp_path / "runs" / "office-seed0-tiny"
    model = SkillModel.load(run_dir / "checkpoints" / FINAL_MODEL_NAME)
    assert model.config.obs_dim == 102 and model.config.feature_names == data.feature_names
    closed = json.loads((run_dir / "pretrain.json").read_text())["closed_loop"]
    assert closed["episodes"] == 1 and closed["exact_starts"] == 1  # replayed in this layout
