"""Franka Kitchen in the pipeline: `collect`, D4RL-schema Minari data into `pretrain`, presets
and `make_env`.

Needs the `kitchen` extra (gymnasium-robotics + MuJoCo); skipped without it. Kept small (two
generated play trajectories, a few short random-action episodes) so that it runs in well under a
minute on one core.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

import gymnasium  # noqa: E402
import gymnasium_robotics  # noqa: E402
import minari  # noqa: E402
from minari.data_collector import EpisodeBuffer  # noqa: E402

from skilltree.collect import CollectConfig, collect  # noqa: E402
from skilltree.config import build_config  # noqa: E402
from skilltree.data.minari_read import load_dataset  # noqa: E402
from skilltree.envs.factory import adapt_dataset, load_play_data, make_env  # noqa: E402
from skilltree.envs.franka import PLAY_MAX_STEPS  # noqa: E402
from skilltree.envs.kitchen import NAMED_FEATURES, SUBTASKS, BatchedKitchenEnv  # noqa: E402
from skilltree.envs.tasks import MKBL, MLSH  # noqa: E402
from skilltree.errors import SkillTreeError  # noqa: E402
from skilltree.models.skill_model import SkillModel  # noqa: E402
from skilltree.pipeline import run_pretrain  # noqa: E402
from skilltree.pretrain import FINAL_MODEL_NAME, pretrain  # noqa: E402
from skilltree.runs import RunDir  # noqa: E402

gymnasium.register_envs(gymnasium_robotics)

D4RL_TASKS = ["microwave", "kettle", "bottom burner", "light switch"]
"""The tasks `D4RL/kitchen/mixed-v2` was recorded with (its achieved/desired goal keys)."""


# ------------------------------------------------------------------------------- presets


def test_kitchen_presets_and_alias():
    cfg = build_config("kitchen")
    assert cfg.preset.name == "kitchen-mkbl" and cfg.preset.family == "kitchen"
    assert cfg.preset.env_id == "Kitchen-MKBL-v0" and cfg.preset.tasks == MKBL
    assert cfg.preset.play_env_id == "Kitchen-v0"
    assert cfg.dataset_ref() == "kitchen/play-600ep-s0-n0p15-clean-v0"  # DART-style play data
    assert (cfg.collect.noise, cfg.collect.clean_actions) == (0.15, True)
    mlsh = build_config("kitchen-mlsh")
    assert mlsh.preset.env_id == "Kitchen-MLSH-v0" and mlsh.preset.tasks == MLSH
    for c in (cfg, mlsh):
        assert c.preset.max_episode_steps == 400
        assert (c.pretrain.num_skills, c.pretrain.prior_depth) == (16, 6)
        assert c.pretrain.steps == 20000  # the measured Kitchen Stage 1, not MiniKitchen's
        assert c.pretrain.action_norm == "std"
        assert c.train.delta == 1.5 and c.train.total_env_steps == 600_000
        assert c.distill.dc_threshold == 2
        assert gymnasium.spec(c.preset.env_id) is not None
    # a budget still scales the stages on top of the preset
    assert build_config("kitchen-mlsh", "tiny").train.total_env_steps == 1600


# ------------------------------------------------------------------------------- make_env


def test_make_env_kitchen_steps_two_envs():
    cfg = build_config("kitchen-mlsh")
    env = make_env(cfg.preset, 2, seed=0)
    try:
        assert isinstance(env, BatchedKitchenEnv)
        assert env.num_envs == 2 and env.tasks == MLSH
        assert env.feature_names == NAMED_FEATURES
        assert [e.max_episode_steps for e in env.envs] == [400, 400]
        obs = env.reset(seed=1)
        assert obs.shape == (2, len(NAMED_FEATURES)) and obs.dtype == np.float32
        for _ in range(3):
            obs, reward, terminated, truncated, info = env.step(np.zeros((2, 9), np.float32))
        assert obs.shape == (2, 39) and np.all(np.isfinite(obs))
        np.testing.assert_array_equal(reward, [0.0, 0.0])
        assert not terminated.any() and not truncated.any()
        assert info["subtask_done"].shape == (2, len(SUBTASKS))
        np.testing.assert_array_equal(info["elapsed"], [3, 3])
        np.testing.assert_array_equal(info["num_completed"], [0, 0])
    finally:
        env.close()
    play = make_env(cfg.preset, 1, seed=0, play=True, max_episode_steps=7)
    try:
        assert play.tasks == () and play.envs[0].max_episode_steps == 7
    finally:
        play.close()


# ------------------------------------------------------------------------------- collect


def test_collect_kitchen_writes_labelled_minari_dataset(tmp_path: Path):
    config = CollectConfig(episodes=2, seed=0, workers=1)
    info = collect(config, "kitchen", root=tmp_path, progress=False)
    assert info["dataset_id"] == "kitchen/play-2ep-s0-v0"
    assert info["skipped"] is False and info["episodes"] == 2 and info["workers"] == 1
    assert info["generation_seconds"] > 0
    ds = load_dataset("kitchen/play-2ep-s0-v0", root=tmp_path)
    assert ds.env_id == "Kitchen-v0" and ds.env_kwargs == {"tasks": []}
    assert ds.subtask_names == SUBTASKS and ds.feature_names == NAMED_FEATURES
    assert ds.observation_dim == 39 and ds.action_dim == 9
    assert ds.num_steps == info["steps"]
    extra = ds.metadata["skilltree"]["extra"]
    assert extra["generator_seed"] == 0 and extra["workers"] == 1
    assert extra["generation_seconds"] == pytest.approx(info["generation_seconds"])
    assert extra["max_episode_steps"] == PLAY_MAX_STEPS
    for ep in ds.episodes:
        assert 0 < ep.length <= PLAY_MAX_STEPS
        assert ep.subtasks is not None and ep.subtasks.shape == (ep.length,)
        pursued = set(np.unique(ep.subtasks[ep.subtasks >= 0]).tolist())
        assert 2 <= len(pursued) <= 4  # a play chain of 2-4 subtasks, labelled per step
        assert ep.subtasks.min() >= -1 and ep.subtasks.max() < len(SUBTASKS)
        done = ep.extras["subtask_done"]
        assert done.shape == (ep.length, len(SUBTASKS)) and done[-1].sum() >= 2
        assert ep.truncations[-1] and not ep.terminations.any()
    # a second call finds the complete dataset and does not regenerate it
    again = collect(config, "kitchen", root=tmp_path, progress=False)
    assert again["skipped"] is True and again["steps"] == info["steps"]


def test_collect_config_workers_default_and_validation():
    import os

    assert CollectConfig().resolved_workers() == min(2, os.cpu_count() or 1)
    assert CollectConfig(workers=3).resolved_workers() == 3
    with pytest.raises(SkillTreeError, match="workers"):
        CollectConfig(workers=0).resolved_workers()


# ------------------------------------------------------- FrankaKitchen-v1 (D4RL) Minari data


def _d4rl_schema_dataset(root: Path, monkeypatch: pytest.MonkeyPatch, episodes: int = 4,
                         steps: int = 24) -> Path:
    """A Minari dataset as `D4RL/kitchen/mixed-v2` stores it: recorded on FrankaKitchen-v1,
    dict observations {observation (59), achieved_goal {task: ...}, desired_goal {task: ...}},
    T + 1 observations per T actions, no SkillTree metadata, random joint-velocity actions."""
    env = gymnasium.make("FrankaKitchen-v1", tasks_to_complete=D4RL_TASKS,
                         disable_env_checker=True)
    rng = np.random.default_rng(0)
    buffers = []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=i)
            rows = [obs]
            actions, rewards, terms, truncs = [], [], [], []
            for t in range(steps):
                action = rng.uniform(-0.3, 0.3, 9)
                obs, reward, term, trunc, _ = env.step(action)
                rows.append(obs)
                actions.append(action)
                rewards.append(reward)
                terms.append(term)
                truncs.append(trunc or t == steps - 1)
            stacked = {
                "observation": np.stack([r["observation"] for r in rows]),
                "achieved_goal": {k: np.stack([r["achieved_goal"][k] for r in rows])
                                  for k in D4RL_TASKS},
                "desired_goal": {k: np.stack([r["desired_goal"][k] for r in rows])
                                 for k in D4RL_TASKS},
            }
            buffers.append(EpisodeBuffer(
                id=i, observations=stacked, actions=np.array(actions),
                rewards=np.array(rewards, dtype=np.float64), terminations=np.array(terms),
                truncations=np.array(truncs),
            ))
        monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
        ds = minari.create_dataset_from_buffers(
            "D4RL/kitchen/mixed-v2", buffers, env=env, eval_env=env.spec, algorithm_name="test",
            author="test", author_email="test@example.com", code_permalink="none",
            description="D4RL kitchen schema made in a test",
        )
    finally:
        env.close()
    monkeypatch.delenv("MINARI_DATASETS_PATH")
    return Path(ds.storage.data_path).parent


def test_frankakitchen_schema_dataset_loads_and_feeds_pretrain(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    path = _d4rl_schema_dataset(tmp_path / "minari", monkeypatch)
    raw = load_dataset(path)
    assert raw.env_id == "FrankaKitchen-v1"
    assert raw.observation_dim == 59 and raw.action_dim == 9 and len(raw.episodes) == 4
    assert raw.subtask_names is None and raw.feature_names[0] == "observation[0]"

    # The pipeline reads it for the Kitchen presets as is: the named 39-feature layout.
    cfg = build_config("kitchen-mkbl", "tiny", {
        "dataset": str(path), "runs_root": str(tmp_path / "runs"), "progress": False,
        "pretrain": {"steps": 6, "batch_size": 16, "num_skills": 4, "latent_dim": 3,
                     "encoder_hidden": 16, "decoder_hidden": 16, "decoder_layers": 2,
                     "prior_depth": 2, "val_windows": 32, "eval_every": 3,
                     "checkpoint_every": 3, "log_every": 3, "prior_refit_steps": 5,
                     "decoder_steps": 0, "lr_schedule": "constant"},
    })
    data = load_play_data(cfg.preset, cfg.dataset_ref())
    assert data.observation_dim == 39 and data.feature_names == NAMED_FEATURES
    for got, want in zip(data.episodes, raw.episodes, strict=True):
        np.testing.assert_array_equal(got.observations, want.observations[:, :39])
        np.testing.assert_array_equal(got.actions, want.actions)

    # pretrain directly on the loaded episodes, a few steps (tiny model as in test_pretrain)
    run_dir = RunDir(tmp_path / "direct").create()
    summary = pretrain(replace(cfg.pretrain, horizon=6), data.episodes, data.feature_names,
                       run_dir, resume=False, progress=False)
    direct = SkillModel.load(run_dir.checkpoints / FINAL_MODEL_NAME)
    assert direct.config.obs_dim == 39 and direct.config.horizon == 6
    assert summary["steps"] == 6

    # and the pipeline's pretrain stage, closed-loop check on the Kitchen play env included
    report = run_pretrain(cfg)
    closed = report["closed_loop"]
    assert closed["episodes"] >= 1 and set(closed["per_subtask"]) == set(SUBTASKS)
    model = SkillModel.load(RunDir(cfg.run_dir_path).checkpoints / FINAL_MODEL_NAME)
    assert model.config.obs_dim == 39 and model.config.feature_names == NAMED_FEATURES


def test_kitchen_dataset_of_another_width_is_refused():
    cfg = build_config("kitchen-mkbl")

    class Fake:
        dataset_id = "x/y-v0"
        observation_dim = 60

    with pytest.raises(SkillTreeError, match="60-dim observations"):
        adapt_dataset(cfg.preset, Fake())
    mini = build_config("minikitchen-mkbl")
    fake = Fake()
    assert adapt_dataset(mini.preset, fake) is fake  # other families: untouched
