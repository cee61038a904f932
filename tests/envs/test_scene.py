"""CALVIN-like Scene family on OGBench `scene` and its oracle play data (the `ogbench` extra)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

pytest.importorskip("ogbench")

import gymnasium  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

from skilltree.envs import SCENE_IDS  # noqa: E402
from skilltree.envs.ogbench_play import run_play_episode  # noqa: E402
from skilltree.envs.scene import (  # noqa: E402
    CALVIN,
    CALVIN_START,
    OBJECT_FEATURES,
    SUBTASK_STARTS,
    SUBTASKS,
    BatchedSceneEnv,
    SceneTaskEnv,
)
from skilltree.errors import SkillTreeError  # noqa: E402

IDLE = np.zeros(5, dtype=np.float32)


@pytest.fixture(scope="module")
def calvin_env():
    env = SceneTaskEnv(CALVIN, start=CALVIN_START)
    yield env
    env.close()


def _set(env: SceneTaskEnv, drawer=None, window=None, buttons=None, cube=None):
    """Write object states into the simulator (a scripted state change) and take one idle step."""
    state = env.get_state()
    m = env.model
    if drawer is not None:
        state["qpos"][m.joint("drawer_slide").qposadr[0]] = drawer
    if window is not None:
        state["qpos"][m.joint("window_slide").qposadr[0]] = window
    if buttons is not None:
        state["button_states"] = np.asarray(buttons)
    if cube is not None:
        adr = m.joint("object_joint_0").qposadr[0]
        state["qpos"][adr : adr + 3] = cube
    env.set_state(state)
    return env.step(IDLE)


@pytest.mark.parametrize("env_id", list(SCENE_IDS))
def test_env_checker_passes(env_id):
    env = gymnasium.make(env_id).unwrapped
    check_env(env, skip_render_check=True)
    assert len(env.feature_names) == env.observation_space.shape[0] == 31
    env.close()


def test_registered_ids_and_features():
    assert gymnasium.spec("Scene-CALVIN-v0").kwargs == {"tasks": CALVIN, "start": CALVIN_START}
    assert gymnasium.spec("Scene-v0").kwargs["tasks"] == ()
    assert set(CALVIN) <= set(SUBTASKS) and len(SUBTASKS) == 14
    assert len(set(OBJECT_FEATURES)) == len(OBJECT_FEATURES)


def test_calvin_start_and_no_constant_features(calvin_env):
    rows = []
    for seed in range(3):
        obs, info = calvin_env.reset(seed=seed)
        named = dict(zip(calvin_env.feature_names, obs, strict=True))
        assert named["drawer_unlocked"] == 1 and named["window_unlocked"] == 0
        assert named["drawer_pos"] == pytest.approx(0.0, abs=1e-6)
        assert info["num_completed"] == 0 and not any(info["subtask_done"].values())
        rows.append(obs)
    rng = np.random.default_rng(0)
    for seed in range(6):  # the play start (start None) randomises locks, drawer and window
        rows.append(calvin_env.reset(seed=seed, options={"start": None})[0])
        for _ in range(3):
            rows.append(calvin_env.step(rng.uniform(-1, 1, 5))[0])
    spread = np.ptp(np.stack(rows), axis=0)
    constant = {n for n, s in zip(calvin_env.feature_names, spread, strict=True) if s == 0}
    # Button plungers move only while pressed (see the oracle test below).
    assert constant <= {"drawer_button_depth", "window_button_depth"}


def test_ordered_reward_on_scripted_state_changes(calvin_env):
    calvin_env.reset(seed=0)
    _, r, term, _, info = _set(calvin_env, drawer=-0.15)
    assert (r, term, info["tasks_completed"]) == (1.0, False, ["open drawer"])
    _, r, _, _, info = _set(calvin_env, buttons=[1, 1])
    assert r == 1.0 and info["tasks_completed"] == ["open drawer", "unlock window"]
    _, r, _, _, _ = _set(calvin_env, window=0.18)
    assert r == 1.0
    _, r, term, _, info = _set(calvin_env, buttons=[0, 1])
    assert (r, term, info["num_completed"]) == (1.0, True, 4)


def test_out_of_order_gives_zero_and_blocks_the_task(calvin_env):
    calvin_env.reset(seed=1)
    _, r, _, _, info = _set(calvin_env, buttons=[1, 1])  # unlock window before the drawer
    assert r == 0.0 and info["tasks_out_of_order"] == ["unlock window"]
    assert info["subtask_done"]["unlock window"]
    _, r, _, _, info = _set(calvin_env, drawer=-0.15)
    assert r == 1.0 and info["num_completed"] == 1
    _, r, term, _, info = _set(calvin_env, window=0.18)  # in order after an out-of-order step
    assert (r, term, info["num_completed"]) == (0.0, False, 1)


def test_subtasks_are_changes_not_states(calvin_env):
    # A drawer that starts open is not "opened"; closing and reopening it is.
    calvin_env.reset(seed=2, options={"start": {**CALVIN_START, "drawer_pos": -0.16}})
    _, _, _, _, info = calvin_env.step(IDLE)
    assert not info["subtask_done"]["open drawer"]
    _, _, _, _, info = _set(calvin_env, drawer=0.0)
    assert info["subtask_done"]["close drawer"] and not info["subtask_done"]["open drawer"]
    _, _, _, _, info = _set(calvin_env, drawer=-0.15)
    assert info["subtask_done"]["open drawer"]


def test_cube_subtask_conditions(calvin_env):
    env = calvin_env  # completion events count for every subtask, whatever the task
    env.reset(seed=3, options={"start": {"drawer_unlocked": 1, "drawer_pos": -0.16,
                                         "cube_pos": [0.30, 0.0, 0.02]}})
    _, _, _, _, info = _set(env, cube=[0.30, 0.12, 0.02])
    assert info["subtask_done"]["move cube left"] and not info["subtask_done"]["move cube right"]
    _, _, _, _, info = _set(env, cube=[0.33, -0.24, 0.066])
    assert info["subtask_done"]["put cube in drawer"]
    assert not info["subtask_done"]["take cube out of drawer"]
    _, _, _, _, info = _set(env, cube=[0.42, 0.0, 0.02])
    assert info["subtask_done"]["take cube out of drawer"]
    assert info["subtask_done"]["move cube forward"]


def test_bad_start_key_is_a_clear_error():
    with pytest.raises(SkillTreeError, match="unknown keys"):
        SceneTaskEnv((), start={"drawer_open": 1})


def test_snapshot_replay_is_bit_exact_and_same_seed_same_trajectory(calvin_env):
    actions = np.random.default_rng(0).uniform(-1, 1, (40, 5)).astype(np.float32)

    def roll(seed):
        obs = [calvin_env.reset(seed=seed)[0]]
        for a in actions:
            obs.append(calvin_env.step(a)[0])
        return np.stack(obs)

    first = roll(5)
    np.testing.assert_array_equal(first, roll(5))
    assert not np.array_equal(first[0], roll(6)[0])
    calvin_env.reset(seed=5)
    for a in actions[:20]:
        calvin_env.step(a)
    snapshot = calvin_env.get_state()
    tail = [calvin_env.step(a)[0] for a in actions[20:]]
    calvin_env.set_state(snapshot)
    np.testing.assert_array_equal(np.stack(tail), [calvin_env.step(a)[0] for a in actions[20:]])
    np.testing.assert_array_equal(first[21:], np.stack(tail))


def test_reset_to_observation_recreates_the_state(calvin_env):
    calvin_env.reset(seed=4)
    for a in np.random.default_rng(1).uniform(-1, 1, (25, 5)):
        obs = calvin_env.step(a)[0]
    again = calvin_env.reset_to_observation(obs, seed=0)
    np.testing.assert_allclose(again, obs, atol=1e-5)


def test_simulator_fault_ends_the_episode_with_a_logged_reason(calvin_env, caplog):
    calvin_env.reset(seed=0)
    with caplog.at_level(logging.WARNING):
        _, r, term, trunc, info = _set(calvin_env, cube=[0.3, 0.0, -1.0])
    assert (r, term, trunc) == (0.0, False, True)
    assert "thrown out of the workspace" in info["fault"]
    assert any("simulator fault" in rec.message for rec in caplog.records)
    assert calvin_env.step(IDLE)[3]  # stays truncated until reset


@pytest.mark.parametrize("name, start", [
    ("unlock window", {"window_unlocked": 0}),
    ("open drawer", {"drawer_unlocked": 1, "drawer_pos": 0.0}),
    ("open window", {"window_unlocked": 1, "window_pos": 0.0}),
    ("move cube left", {"cube_pos": [0.35, -0.02, 0.02]}),
])
def test_each_oracle_completes_a_subtask_from_reset(name, start):
    result = run_play_episode("scene", seed=0, noise=0.0, chain=(name,), start=start)
    assert result.completed == (True,), result.events
    assert result.fault is None
    labels = result.episode.subtasks
    assert set(labels.tolist()) <= {-1, SUBTASKS.index(name)} and (labels >= 0).sum() > 5
    if name == "unlock window":  # the plunger moves while pressed
        depth = result.episode.observations[:, 18 + OBJECT_FEATURES.index("window_button_depth")]
        assert depth.min() < -0.01


def test_subtask_starts_cover_every_subtask():
    assert set(SUBTASK_STARTS) == set(SUBTASKS)


@pytest.mark.slow
@pytest.mark.parametrize("name", SUBTASKS)
def test_oracles_complete_every_subtask(name):
    """The oracle can do each subtask: at least one of three seeds (per-subtask success rates
    are measured by benchmarks/bench_ogbench_play.py)."""
    results = [run_play_episode("scene", seed=s, noise=0.0, chain=(name,),
                                start=SUBTASK_STARTS[name]) for s in range(3)]
    assert any(r.completed == (True,) for r in results), [r.events for r in results]


@pytest.mark.slow
def test_play_data_never_completes_the_calvin_chain_and_flags_it():
    result = run_play_episode("scene", seed=0, noise=0.0, chain=CALVIN, start=CALVIN_START)
    assert result.completed == (True,) * 4 and result.evaluation_done and not result.valid


def test_calvin_preset_factory_and_batched_protocol():
    from skilltree.config.presets import resolve_preset
    from skilltree.envs.factory import make_env

    preset = resolve_preset("calvin")
    assert (preset.family, preset.env_id, preset.tasks) == ("calvin", "Scene-CALVIN-v0", CALVIN)
    assert preset.max_episode_steps == 360
    assert preset.overrides["pretrain"]["num_skills"] == 8
    assert preset.overrides["distill"]["dc_threshold"] == 2
    env = make_env(preset, 2, seed=0)
    play = make_env(preset, 1, seed=0, play=True)
    assert isinstance(env, BatchedSceneEnv) and env.envs[0].start == CALVIN_START
    assert play.tasks == () and play.envs[0].start is None
    obs = env.reset(seed=1)
    assert obs.shape == (2, 31) and env.tasks == CALVIN
    obs2, reward, term, trunc, info = env.step(np.zeros((2, 5), np.float32))
    assert info["subtask_done"].shape == (2, len(SUBTASKS)) and reward.shape == (2,)
    np.testing.assert_allclose(env.reset_to_observations(obs2), obs2, atol=1e-5)
    env.close()
    play.close()
