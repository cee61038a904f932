"""Franka Kitchen adapter and scripted experts (needs the `kitchen` extra)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

import gymnasium  # noqa: E402
import mujoco  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

from skilltree.envs.franka import (  # noqa: E402
    PHASES,
    PREGRASP_TABLE,
    ArmKinematics,
    ExpertStyle,
    KitchenExpert,
    episode_seed,
    generate_kitchen_play_episodes,
    plan_subtask,
    run_play_episode,
    sample_play_subtasks,
    track_plan,
)
from skilltree.envs.kitchen import (  # noqa: E402
    D4RL_FEATURES,
    GOALS,
    MKBL,
    MLSH,
    NAMED_FEATURES,
    QPOS_INDICES,
    SUBTASKS,
    BatchedKitchenEnv,
    FrankaKitchenEnv,
    observation_from_raw,
    register_kitchen_envs,
    subtask_conditions,
)
from skilltree.errors import SkillTreeError  # noqa: E402

HOLD = np.array([0, 0, 0, 0, 0, 0, 0, 1, 1], dtype=np.float32)


@pytest.fixture(scope="module", autouse=True)
def _registered():
    register_kitchen_envs()


# -- completion states written into qpos ----------------------------------------------------------
def _done_qpos(qpos: np.ndarray, name: str) -> np.ndarray:
    """qpos with subtask `name` completed (coupled joints kept consistent: the burner flame
    slides follow their knob by 1/174 and the light block the switch by 1/14)."""
    qpos = qpos.copy()
    if name == "kettle":
        qpos[23:26] = GOALS["kettle"][:3] + np.array([0.0, 0.0, 0.005])
        quat = GOALS["kettle"][3:]
        qpos[26:30] = quat / np.linalg.norm(quat)
    elif name == "light switch":
        qpos[17], qpos[18] = -0.69, -0.69 / 14
    elif name in ("bottom burner", "top burner"):
        knob = QPOS_INDICES[name][0]
        qpos[knob], qpos[knob + 1] = -0.88, -0.88 / 174
    else:
        qpos[QPOS_INDICES[name]] = GOALS[name]
    return qpos


def _complete(env: FrankaKitchenEnv, name: str):
    state = env.get_state()
    state["qpos"] = _done_qpos(state["qpos"], name)
    env.set_state(state)
    return env.step(HOLD)


# -- the env --------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ["Kitchen-MKBL-v0", "Kitchen-MLSH-v0"])
def test_env_checker_passes(env_id):
    env = gymnasium.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.unwrapped.tasks == (MKBL if "MKBL" in env_id else MLSH)
    env.close()


def test_env_checker_passes_d4rl_layout():
    env = FrankaKitchenEnv(tasks=MKBL, obs_layout="d4rl")
    check_env(env, skip_render_check=True)
    env.close()


def test_play_env_and_task_validation():
    env = gymnasium.make("Kitchen-v0", tasks=("slide cabinet", "kettle"))
    assert env.unwrapped.tasks == ("slide cabinet", "kettle")
    with pytest.raises(SkillTreeError):
        FrankaKitchenEnv(tasks=("microwave", "dishwasher"))
    with pytest.raises(SkillTreeError):
        FrankaKitchenEnv(tasks=("microwave", "microwave"))
    with pytest.raises(ValueError):
        FrankaKitchenEnv(obs_layout="pixels")


def test_named_observation_layout_and_copies():
    env = FrankaKitchenEnv(tasks=MKBL)
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and obs.shape == (39,) == (len(NAMED_FEATURES),)
    assert env.feature_names == NAMED_FEATURES
    qpos = env.data.qpos
    name = dict(zip(NAMED_FEATURES, obs, strict=True))
    # Object values are the simulator's qpos plus tiny noise (object noise <= 0.0005 * 0.1).
    assert name["microwave_angle"] == pytest.approx(qpos[22], abs=1e-3)
    assert name["kettle_x"] == pytest.approx(qpos[23], abs=1e-3)
    assert name["kettle_y"] == pytest.approx(0.35, abs=2e-3)
    assert name["joint4"] == pytest.approx(qpos[3], abs=2e-3)
    assert info["subtask_done"] == {n: False for n in SUBTASKS}
    obs2, *_ = env.step(HOLD)
    obs_copy = obs2.copy()
    obs2[:] = 99.0  # the env must not hand out its own buffer
    obs3, *_ = env.step(HOLD)
    assert not np.shares_memory(obs2, obs3)
    assert np.all(np.abs(obs3 - obs_copy) < 1.0)


def test_d4rl_layout_has_goal_values():
    env = FrankaKitchenEnv(tasks=MKBL, obs_layout="d4rl")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (60,) and env.feature_names == D4RL_FEATURES
    goal = obs[30:]
    expected = np.zeros(30)
    expected[22] = -0.75  # microwave
    expected[23:30] = GOALS["kettle"]
    expected[11:13] = GOALS["bottom burner"]
    expected[17:19] = GOALS["light switch"]
    np.testing.assert_allclose(goal, expected, atol=1e-6)
    # the raw FrankaKitchen-v1 observation converts to the same layout
    raw = env._sim._get_obs(env._sim.robot_env._get_obs())["observation"]
    converted = observation_from_raw(raw, "d4rl", MKBL)
    np.testing.assert_allclose(converted[:30], obs[:30], atol=5e-3)
    np.testing.assert_array_equal(converted[30:], obs[30:])


def test_same_seed_same_trajectory():
    actions = np.random.default_rng(0).uniform(-1, 1, (15, 9)).astype(np.float32)

    def run(seed):
        env = FrankaKitchenEnv(tasks=MLSH)
        out = [env.reset(seed=seed)[0]]
        out += [env.step(a)[0] for a in actions]
        return np.stack(out)

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))  # only the observation noise is seeded


# -- ordered reward -------------------------------------------------------------------------
def test_reward_only_for_the_next_subtask_in_order():
    env = FrankaKitchenEnv(tasks=MKBL)  # microwave, kettle, bottom burner, light switch
    env.reset(seed=0)
    _, r, term, _, info = _complete(env, "bottom burner")  # out of order (microwave is next)
    assert r == 0.0 and not term
    assert info["tasks_out_of_order"] == ["bottom burner"] and info["num_completed"] == 0
    _, r, _, _, info = _complete(env, "microwave")
    assert r == 1.0 and info["tasks_completed"] == ["microwave"]
    _, r, _, _, info = _complete(env, "kettle")
    assert r == 1.0 and info["num_completed"] == 2
    # bottom burner already happened out of order: never rewarded, so the task is stuck
    _, r, term, _, info = _complete(env, "light switch")
    assert r == 0.0 and not term and info["num_completed"] == 2
    assert info["tasks_out_of_order"] == ["bottom burner", "light switch"]
    assert info["subtask_done"]["light switch"] and not info["subtask_done"]["top burner"]


def test_all_subtasks_in_order_terminate():
    env = FrankaKitchenEnv(tasks=MLSH)
    env.reset(seed=0)
    rewards, terms = [], []
    for name in MLSH:
        _, r, term, trunc, info = _complete(env, name)
        rewards.append(r)
        terms.append(term)
        assert not trunc
    assert rewards == [1.0, 1.0, 1.0, 1.0]
    assert terms == [False, False, False, True]
    assert info["tasks_completed"] == list(MLSH) and info["num_completed"] == 4


def test_completion_threshold_matches_frankakitchen():
    qpos = FrankaKitchenEnv().initial_qpos
    assert not subtask_conditions(qpos).any()
    for name in SUBTASKS:
        assert subtask_conditions(_done_qpos(qpos, name))[SUBTASKS.index(name)]
    almost = qpos.copy()
    almost[22] = -0.75 + 0.31  # microwave 0.31 short of its goal: not done (threshold 0.3)
    assert not subtask_conditions(almost)[0]
    almost[22] = -0.75 + 0.29
    assert subtask_conditions(almost)[0]


def test_play_env_never_rewards_or_terminates():
    env = FrankaKitchenEnv(tasks=())
    env.reset(seed=0)
    for name in SUBTASKS:
        _, r, term, _, info = _complete(env, name)
        assert r == 0.0 and not term
    assert all(info["subtask_done"].values()) and info["num_completed"] == 0


def test_truncates_at_horizon():
    env = FrankaKitchenEnv(tasks=MKBL, max_episode_steps=280)
    env.reset(seed=0)
    truncs = [env.step(HOLD)[3] for _ in range(280)]
    assert not any(truncs[:-1]) and truncs[-1]


# -- faults and state snapshots ------------------------------------------------------------------
def test_simulator_fault_truncates_with_reason(caplog):
    env = FrankaKitchenEnv(tasks=MKBL)
    obs0, _ = env.reset(seed=0)
    obs1, *_ = env.step(HOLD)
    env.data.qvel[0] = np.nan  # a blown-up state
    obs, r, term, trunc, info = env.step(HOLD)
    assert trunc and not term and r == 0.0
    assert "fault" in info and "BADQVEL" in info["fault"]
    assert np.all(np.isfinite(obs)) and np.array_equal(obs, obs1)
    assert any("simulator fault" in rec.message for rec in caplog.records)
    _, _, _, trunc2, info2 = env.step(HOLD)  # stays faulted until reset
    assert trunc2 and info2["fault"] == info["fault"]
    _, info3 = env.reset(seed=0)
    assert "fault" not in info3
    assert not env.step(HOLD)[3]


def test_non_finite_action_is_rejected():
    env = FrankaKitchenEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(np.full(9, np.nan, dtype=np.float32))


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_state_snapshot_restores_exactly(noise):
    env = FrankaKitchenEnv(tasks=MKBL, robot_noise_ratio=noise, object_noise_ratio=noise / 20)
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    for a in rng.uniform(-1, 1, (8, 9)):
        env.step(a)
    snapshot = env.get_state()
    actions = rng.uniform(-1, 1, (6, 9))
    first = [env.step(a)[0] for a in actions]
    restored_obs = env.set_state(snapshot)
    assert int(env.elapsed) == 8
    second = [env.step(a)[0] for a in actions]
    np.testing.assert_array_equal(np.stack(first), np.stack(second))
    assert restored_obs.shape == (39,)


def test_reset_to_observation_recreates_the_start_state():
    env = FrankaKitchenEnv(tasks=MKBL)
    obs0, _ = env.reset(seed=4)
    for _ in range(5):
        env.step(np.array([0.3, -0.2, 0.1, 0, 0, 0, 0, -1, -1], dtype=np.float32))
    obs_moved = env.step(HOLD)[0]
    other = FrankaKitchenEnv(tasks=MKBL)
    other.reset(seed=0)
    back = other.reset_to_observation(obs_moved)
    np.testing.assert_allclose(other.data.qpos[:9], obs_moved[:9], atol=1e-6)
    np.testing.assert_allclose(back, obs_moved, atol=5e-3)  # fresh observation noise only
    assert other.elapsed == 0
    assert not np.allclose(obs0[:9], obs_moved[:9], atol=1e-2)


def test_batched_reset_to_observations_is_reproducible_from_the_seed():
    """The closed-loop check restarts demonstrations this way: same seed, same roll-out."""
    source = FrankaKitchenEnv(tasks=MKBL)
    start = np.stack([source.reset(seed=s)[0] for s in (1, 2)])
    actions = np.random.default_rng(0).uniform(-1, 1, (6, 2, 9)).astype(np.float32)

    def rollout(seed):
        env = BatchedKitchenEnv(2, tasks=MKBL, seed=seed)
        return np.stack([env.reset_to_observations(start)]
                        + [env.step(a)[0] for a in actions])

    np.testing.assert_array_equal(rollout(3), rollout(3))
    assert not np.array_equal(rollout(3), rollout(4))  # the seed is what fixes the noise


def test_batched_env_equals_single_envs():
    batch = BatchedKitchenEnv(2, tasks=MKBL, seed=9)
    obs = batch.reset()
    seeds = np.random.default_rng(9).integers(0, 2**31, 2)
    singles = [FrankaKitchenEnv(tasks=MKBL) for _ in range(2)]
    single_obs = [env.reset(seed=int(s))[0] for env, s in zip(singles, seeds, strict=True)]
    np.testing.assert_array_equal(obs, np.stack(single_obs))
    actions = np.random.default_rng(2).uniform(-1, 1, (4, 2, 9)).astype(np.float32)
    for a in actions:
        obs, reward, term, trunc, info = batch.step(a)
        expected = [env.step(a[i])[0] for i, env in enumerate(singles)]
        np.testing.assert_array_equal(obs, np.stack(expected))
    assert info["subtask_done"].shape == (2, 7) and info["num_completed"].shape == (2,)
    assert np.array_equal(info["elapsed"], [4, 4])
    # resetting one env leaves the other where it is
    before = obs.copy()
    after = batch.reset(mask=np.array([True, False]))
    np.testing.assert_array_equal(after[1], before[1])
    assert batch.step(np.zeros((2, 9), np.float32))[4]["elapsed"].tolist() == [1, 5]


# -- experts ----------------------------------------------------------------------------------
def test_pregrasp_table_matches_the_plans():
    """The frozen configurations still solve each subtask's nominal pre-grasp pose and keep
    its whole plan trackable (regenerate with `benchmarks/kitchen_pregrasp_table.py`)."""
    env = FrankaKitchenEnv()
    scratch = mujoco.MjData(env.model)
    scratch.qpos[:] = env.initial_qpos
    mujoco.mj_forward(env.model, scratch)
    kin = ArmKinematics(env.model)
    assert set(PREGRASP_TABLE) == set(SUBTASKS)
    for name, (variant, q) in PREGRASP_TABLE.items():
        plan = plan_subtask(scratch, name, ExpertStyle(), None, variant)
        err = kin.pose_error(q, *plan.pregrasp)
        assert np.linalg.norm(err[:3]) < 2e-3 and np.linalg.norm(err[3:]) < 2e-2, name
        worst, _, _ = track_plan(kin, q, plan)
        assert worst < 4e-3, name


@pytest.mark.parametrize("name", SUBTASKS)
def test_each_expert_completes_its_subtask_from_reset(name):
    env = FrankaKitchenEnv(max_episode_steps=200)
    env.reset(seed=0)
    expert = KitchenExpert(env, [name], np.random.default_rng(0), ExpertStyle())
    steps, done = 0, False
    while not expert.done and steps < 200:
        action = expert.act()
        if expert.done:
            break
        _, _, _, _, info = env.step(action)
        steps += 1
        done = done or info["subtask_done"][name]
        assert expert.label == SUBTASKS.index(name)
    assert done, f"{name} not completed in {steps} steps"
    assert steps <= 130
    others = [n for n in SUBTASKS if n != name]
    assert not any(info["subtask_done"][n] for n in others)


def test_play_chains_are_never_the_evaluation_sequences():
    rng = np.random.default_rng(0)
    chains = [sample_play_subtasks(rng) for _ in range(3000)]
    assert all(c not in (MKBL, MLSH) for c in chains)
    assert {len(c) for c in chains} == {2, 3, 4}
    assert all(len(set(c)) == len(c) for c in chains)
    assert {n for c in chains for n in c} == set(SUBTASKS)


def test_episode_seeds_are_per_episode_and_attempt():
    seeds = {episode_seed(7, i, a) for i in range(20) for a in range(3)}
    assert len(seeds) == 60 and episode_seed(7, 4, 1) == episode_seed(7, 4, 1)
    assert episode_seed(7, 0) != episode_seed(8, 0)


def test_play_data_past_a_soft_joint_limit_fits_the_play_env():
    # Episode 37 of the seed-0 play data pushes the top-burner knob to 0.1023 rad, past its
    # joint range [-1.57, 0] by more than the 0.1 the bounds once allowed.
    episode = run_play_episode(episode_seed(0, 37, 0)).episode
    env = FrankaKitchenEnv(tasks=())
    low, high = env.observation_space.low, env.observation_space.high
    env.close()
    knob = NAMED_FEATURES.index("top_right_knob_angle")
    assert episode.observations[:, knob].max() > 0.1
    assert ((episode.observations >= low) & (episode.observations <= high)).all()


@pytest.fixture(scope="module")
def serial_play():
    """Two play episodes (seed 11) generated in this process."""
    return generate_kitchen_play_episodes(2, seed=11, workers=1)


def test_play_episodes_record_labels_and_are_deterministic(serial_play):
    episodes = serial_play
    (first_again,) = generate_kitchen_play_episodes(1, seed=11, workers=1)
    np.testing.assert_array_equal(episodes[0].actions, first_again.actions)
    np.testing.assert_array_equal(episodes[0].observations, first_again.observations)
    assert [ep.id for ep in episodes] == [0, 1]
    assert not np.array_equal(episodes[0].actions[:50], episodes[1].actions[:50])
    for ep in episodes:
        t = ep.length
        assert ep.observations.shape == (t + 1, 39) and ep.actions.shape == (t, 9)
        assert ep.observations.dtype == np.float32 and ep.actions.dtype == np.float32
        assert not ep.rewards.any() and not ep.terminations.any()
        assert ep.truncations[-1] and not ep.truncations[:-1].any()
        labels = ep.subtasks
        assert labels.shape == (t,) and labels.min() >= -1 and labels.max() < len(SUBTASKS)
        starts = [int(x) for i, x in enumerate(labels) if x >= 0 and (i == 0 or labels[i - 1] != x)]
        assert 2 <= len(starts) <= 4 and len(set(starts)) == len(starts)  # contiguous segments
        done = ep.extras["subtask_done"]
        assert done.shape == (t, len(SUBTASKS)) and np.all(done[1:] >= done[:-1])  # latched
        events = sorted(np.flatnonzero(done[-1]), key=lambda i: int(done[:, i].argmax()))
        assert 2 <= len(events) <= 4
        assert tuple(SUBTASKS[i] for i in events) not in (MKBL, MLSH)
        for i in events:  # each event happens while the expert pursues that subtask
            assert labels[int(done[:, i].argmax())] == i
        phase = ep.extras["phase"]
        assert phase.shape == (t,) and phase.max() < len(PHASES)
        assert PHASES.index("transit") in phase and PHASES.index("approach") in phase


def test_a_play_episodes_reset_seed_restarts_it_exactly(serial_play):
    # The reset seed restores what an observation cannot (object velocities, the noise stream
    # the servo re-bases on), so the recorded actions replay the recording bit for bit.
    episode = serial_play[0]
    env = FrankaKitchenEnv(tasks=())
    try:
        obs, _ = env.reset(seed=episode.reset_seed)
        np.testing.assert_array_equal(obs, episode.observations[0])
        done = []
        for action in episode.actions:
            obs, _, _, _, info = env.step(action)
            done.append([info["subtask_done"][name] for name in SUBTASKS])
        np.testing.assert_array_equal(obs, episode.observations[-1])
        np.testing.assert_array_equal(np.array(done), episode.extras["subtask_done"])
        assert episode.extras["subtask_done"][-1].sum() >= 2  # the recorded completions
    finally:
        env.close()


@pytest.mark.slow
def test_parallel_generation_equals_serial(serial_play):
    parallel = generate_kitchen_play_episodes(2, seed=11, workers=2)
    for a, b in zip(serial_play, parallel, strict=True):
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_array_equal(a.subtasks, b.subtasks)
        assert a.id == b.id
