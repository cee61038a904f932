"""Configuration layers: preset -> budget -> file -> flags, and their errors."""

import json

import pytest

from skilltree.cli import parse_config
from skilltree.config import Config, apply_overrides, build_config, config_from_dict
from skilltree.errors import SkillTreeError


def test_preset_and_budget_layers():
    cfg = build_config("minikitchen-mlsh", "tiny")
    assert cfg.preset.tasks == ("microwave", "light switch", "slide cabinet", "hinge cabinet")
    assert cfg.collect.episodes == 12  # from the tiny budget
    assert cfg.train.delta == 1.5  # from the preset
    assert cfg.run_dir_path.name == "minikitchen-mlsh-seed0-tiny"


def test_alias_resolves_to_mkbl():
    assert build_config("minikitchen").preset.env_id == "MiniKitchen-MKBL-v0"


def test_file_overrides_then_flags_win(tmp_path):
    f = tmp_path / "o.yaml"
    f.write_text("train:\n  delta: 2.5\n  num_envs: 4\npretrain:\n  num_skills: 8\n")
    cfg = parse_config("train", ["--config", str(f), "--train.num-envs", "6"])
    assert cfg.train.delta == 2.5
    assert cfg.train.num_envs == 6  # the flag overrides the file
    assert cfg.pretrain.num_skills == 8


def test_json_override_file(tmp_path):
    f = tmp_path / "o.json"
    f.write_text(json.dumps({"env": "minikitchen-mlsh", "seed": 3}))
    cfg = parse_config("run", ["--config", str(f)])
    assert cfg.env == "minikitchen-mlsh" and cfg.seed == 3


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"train": {"deltaa": 1.0}}, "train: unknown field 'deltaa'; did you mean 'delta'"),
        ({"train": {"num_envs": "many"}}, "expected an integer"),
        ({"train": {"num_envs": 2.5}}, "expected an integer"),
        ({"progress": "yes"}, "expected true/false"),
        ({"train": 3}, "expected a mapping"),
    ],
)
def test_bad_overrides_are_refused(overrides, message):
    with pytest.raises(SkillTreeError, match=message):
        apply_overrides(Config(), overrides)


def test_unknown_env_and_budget():
    with pytest.raises(SkillTreeError, match="valid presets"):
        build_config("atari")
    with pytest.raises(SkillTreeError, match="valid budgets"):
        build_config("minikitchen", "huge")


def test_config_round_trips_through_dict():
    cfg = build_config("minikitchen-mlsh", "tiny", {"train": {"delta": 0.7}})
    again = config_from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg


def test_stage_fingerprints_track_upstream_changes():
    base = build_config()
    changed_train = apply_overrides(base, {"train": {"delta": 3.0}})
    assert base.stage_fingerprint("pretrain") == changed_train.stage_fingerprint("pretrain")
    assert base.stage_fingerprint("train") != changed_train.stage_fingerprint("train")
    assert base.stage_fingerprint("evaluate") != changed_train.stage_fingerprint("evaluate")
    reseeded = apply_overrides(base, {"seed": 1})
    assert base.stage_fingerprint("collect") == reseeded.stage_fingerprint("collect")
    assert base.stage_fingerprint("pretrain") != reseeded.stage_fingerprint("pretrain")
    # Thread and worker counts change speed, not results: no stage reruns for them.
    faster = apply_overrides(base, {"collect": {"workers": 7}, "pretrain": {"num_threads": 3},
                                    "train": {"num_threads": 5, "env_workers": 4},
                                    "evaluate": {"env_workers": 3}})
    assert all(base.stage_fingerprint(s) == faster.stage_fingerprint(s)
               for s in ("collect", "pretrain", "train", "distill", "evaluate", "explain"))


def test_minikitchen_preset_collects_its_measured_dataset_size() -> None:
    from skilltree.config.presets import resolve_preset

    cfg = build_config(env="minikitchen-mlsh")
    assert cfg.collect.episodes == 2400
    assert cfg.dataset_ref() == "minikitchen/play-2400ep-s0-v0"
    assert "episodes" not in resolve_preset("kitchen-mkbl").overrides["collect"]  # Kitchen: 600


@pytest.mark.parametrize("env", ["kitchen-mkbl", "kitchen-mlsh"])
def test_kitchen_presets_decode_from_the_robot_alone(env: str) -> None:
    """The Kitchen presets' decoder patterns resolve, on the real env, to every robot joint
    feature (positions and velocities) and to no object feature."""
    pytest.importorskip("gymnasium_robotics")
    from skilltree.envs.factory import _play_env, check_feature_options
    from skilltree.models.features import match_features

    cfg = build_config(env=env)
    check_feature_options(cfg)
    play = _play_env(cfg.preset)
    try:
        names = tuple(play.feature_names)
    finally:
        play.close()
    chosen = match_features(cfg.pretrain.decoder_features, names, "pretrain.decoder_features")
    robot = [n for n in names if n.startswith(("joint", "finger"))]
    assert list(chosen) == robot and len(robot) == 18
    assert "microwave_angle" in names and "kettle_x" in names  # objects exist, but are not read
