"""Bad input refused before any work: one line naming the key / file / episode / field, and exit
status 1 from `skilltree.cli.main`, never a traceback."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from skilltree.cli import main
from skilltree.data.episode import Episode
from skilltree.data.minari_write import write_dataset
from skilltree.envs.minikitchen import OBS_HIGH, OBS_LOW

WIDE_ENV_SOURCE = '''
import gymnasium as gym
import numpy as np


class Wide(gym.Env):
    """A stand-in recorder with chosen widths, dtype and bounds."""

    def __init__(self, obs_dim=13, act_dim=3, act_high=1.0, discrete=False):
        self.observation_space = gym.spaces.Box(-5.0, 5.0, (obs_dim,), np.float32)
        self.action_space = gym.spaces.Box(-act_high, act_high, (act_dim,),
                                           np.int64 if discrete else np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(self.observation_space.shape, np.float32), {}

    def step(self, action):
        return np.zeros(self.observation_space.shape, np.float32), 0.0, False, False, {}
'''


@pytest.fixture(scope="module")
def wide_env(tmp_path_factory: pytest.TempPathFactory) -> str:
    folder = tmp_path_factory.mktemp("wide_env")
    (folder / "skilltree_test_wide_env.py").write_text(WIDE_ENV_SOURCE)
    sys.path.insert(0, str(folder))
    if "SkilltreeTestWide-v0" not in gym.registry:
        gym.register("SkilltreeTestWide-v0", entry_point="skilltree_test_wide_env:Wide")
    yield "SkilltreeTestWide-v0"
    sys.path.remove(str(folder))


def _dataset(root: Path, env_id: str, name: str, obs_dim: int = 13, act_dim: int = 3,
             act_value: float = 0.5, discrete: bool = False, obs_value: float | None = None
             ) -> None:
    rng = np.random.default_rng(0)
    episodes = []
    for i in range(3):
        t = 30
        act = (rng.integers(-1, 2, (t, act_dim)) if discrete else
               rng.uniform(-0.5, 0.5, (t, act_dim))).astype(np.float32)
        if not discrete:
            act[7, 1] = act_value
        obs = rng.uniform(0.0, 1.0, (t + 1, obs_dim))
        if obs_dim == len(OBS_LOW):  # inside MiniKitchen's bounds
            obs = OBS_LOW + obs * (OBS_HIGH - OBS_LOW)
        if obs_value is not None:
            obs[4, 2] = obs_value
        episodes.append(Episode(obs.astype(np.float32), act, np.zeros(t, np.float32),
                                np.zeros(t, bool), np.arange(t) == t - 1, id=i))
    write_dataset(f"bad/{name}-v0", episodes, env_id,
                  {"obs_dim": obs_dim, "act_dim": act_dim, "act_high": 2.0,
                   "discrete": discrete}, root=root)


def _fails_in_one_line(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(args) == 1
    err = capsys.readouterr().err
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ") and "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("name, kw, expected", [
    ("obs16", {"obs_dim": 16}, "episode 0: field 'observations': 16 features per step, "
                               "expected 13 from MiniKitchen-v0's observation space"),
    ("act4", {"act_dim": 4}, "episode 0: field 'actions': 4 features per step, expected 3 "
                             "from MiniKitchen-v0's action space"),
    ("big", {"act_value": 1.7}, "episode 0: field 'actions': 1.7 at step 7, feature 1, is "
                                "above the bound 1 of MiniKitchen-v0's action space"),
    ("fast", {"obs_value": 0.5}, "episode 0: field 'observations': 0.5 at step 4, feature 2, "
                                 "is above the bound 0.02 of MiniKitchen-v0's observation space"),
    ("ints", {"discrete": True}, "field 'actions': recorded with dtype int64 (Box space), "
                                 "MiniKitchen-v0 expects float32"),
])
def test_a_dataset_that_does_not_fit_the_env_is_refused_before_stage_1(
        tmp_path, monkeypatch, capsys, wide_env, name, kw, expected):
    root = tmp_path / "datasets"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    _dataset(root, wide_env, name, **kw)
    for command in ("pretrain", "run"):
        line = _fails_in_one_line([command, "--dataset", f"bad/{name}-v0", "--budget", "tiny",
                                   "--runs-root", str(tmp_path / "runs"), "--no-progress"],
                                  capsys)
        assert f"bad/{name}-v0/data/main_data.hdf5 (for --env minikitchen-mkbl)" in line
        assert expected in line
    # refused when opened: Stage 1 wrote nothing
    assert not list((tmp_path / "runs").rglob("pretrain.json"))


def test_a_baseline_refuses_the_same_dataset(tmp_path, monkeypatch, capsys, wide_env):
    root = tmp_path / "datasets"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    _dataset(root, wide_env, "obs16", obs_dim=16)
    line = _fails_in_one_line(["baseline", "bc-sac", "--dataset", "bad/obs16-v0", "--budget",
                               "tiny", "--runs-root", str(tmp_path / "runs"), "--no-progress"],
                              capsys)
    assert "16 features per step, expected 13" in line


@pytest.mark.parametrize("args, expected", [
    (["--train.detla", "2"], "unknown option '--train.detla'; did you mean '--train.delta'?"),
    (["--pretrain.num_skils", "8"], "did you mean '--pretrain.num-skills'?"),
    (["--train.delta", "abc"], "--train.delta: expected a number, got 'abc'"),
    (["--train.num-envs", "2.5"], "--train.num-envs: expected an integer, got '2.5'"),
    (["--pretrain.encoder", "gru"], "--pretrain.encoder: 'gru' is not one of lstm, mlp"),
    (["--pretrain.horizon", "0", "--train.skill-horizon", "0"],
     "pretrain.horizon must be >= 1, got 0"),
    (["--pretrain.num-skills", "1"], "pretrain.num_skills (K) must be >= 2, got 1"),
    (["--pretrain.prior-depth", "0"], "pretrain.prior_depth must be >= 1, got 0"),
    (["--train.env-workers", "0"], "train.env_workers must be >= 1, got 0"),
    (["--train.total-env-steps", "-5"], "train.total_env_steps must be >= 0, got -5"),
    (["--train.policy-lr", "-0.1"], "train.policy_lr must be > 0, got -0.1"),
    (["--train.gamma", "1.5"], "train.gamma must be in [0, 1], got 1.5"),
    (["--distill.dc-threshold", "5"], "distill.dc_threshold must be in 0..4"),
    (["--tasks", "kettle,light swich"], "--tasks: not a minikitchen subtask: 'light swich' "
                                        "(did you mean 'light switch'?)"),
    (["--pretrain.horizon", "5"],
     "train.skill_horizon (10) must equal pretrain.horizon (5), the skill model's horizon"),
    (["--train.prior-mix", "1"], "train.prior_mix must be in [0, 1), got 1.0"),
    (["--baselines.bc-sac.sac.prior-mix", "0.1"],
     "baselines.bc_sac.sac.prior_mix must be 0: BC+SAC has no skill prior to explore with"),
    (["--pretrain.decoder-features", "gripper_*", "kettel_*"],
     "pretrain.decoder_features: 'kettel_*' matches none of the 13 observation features"),
])
def test_bad_flags_are_refused_in_one_line(tmp_path, capsys, args, expected):
    line = _fails_in_one_line(["pretrain", "--runs-root", str(tmp_path / "runs"), *args], capsys)
    assert expected in line
    assert not (tmp_path / "runs").exists()  # before any work


@pytest.mark.parametrize("content, expected", [
    ({"train": {"detla": 2.0}},
     "o.json: train: unknown field 'detla'; did you mean 'delta'?"),
    ({"trian": {"delta": 2.0}}, "o.json: unknown field 'trian'; did you mean 'train'?"),
    ({"train": {"delta": "abc"}}, "o.json: train.delta: expected a number, got 'abc'"),
    ({"train": 3}, "o.json: train: expected a mapping, got int"),
    ({"pretrain": {"horizon": 0}, "train": {"skill_horizon": 0}},
     "pretrain.horizon must be >= 1, got 0"),
    ({"distill": {"dc_threshold": 9}}, "distill.dc_threshold must be in 0..4"),
])
def test_bad_config_files_are_refused_in_one_line(tmp_path, capsys, content, expected):
    f = tmp_path / "o.json"
    f.write_text(json.dumps(content))
    line = _fails_in_one_line(["run", "--config", str(f), "--runs-root",
                               str(tmp_path / "runs")], capsys)
    assert expected in line
    assert not (tmp_path / "runs").exists()


def test_every_problem_is_named_on_the_one_line(tmp_path, capsys):
    line = _fails_in_one_line(["train", "--runs-root", str(tmp_path / "runs"),
                               "--evaluate.episodes", "0", "--train.tau", "0"], capsys)
    assert "evaluate.episodes must be >= 1, got 0" in line
    assert "train.tau must be in (0, 1], got 0.0" in line
