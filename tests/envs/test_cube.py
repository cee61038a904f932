"""Office-like Cube family on OGBench `cube` and its oracle play data (the `ogbench` extra)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

pytest.importorskip("ogbench")

import gymnasium  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

from skilltree.envs import CUBE_IDS  # noqa: E402
from skilltree.envs.cube import (  # noqa: E402
    CONTAINERS,
    OFFICE,
    RELATIONAL_FEATURES,
    SUBTASKS,
    BatchedCubeEnv,
    CubeTaskEnv,
    relational_features,
    subtask_start,
)
from skilltree.envs.manipspace import ROBOT_FEATURES, quat_yaw  # noqa: E402
from skilltree.envs.ogbench_play import run_play_episode  # noqa: E402
from skilltree.errors import SkillTreeError  # noqa: E402

IDLE = np.zeros(5, dtype=np.float32)


@pytest.fixture(scope="module")
def office_env():
    env = CubeTaskEnv(OFFICE)
    yield env
    env.close()


def _move(env: CubeTaskEnv, cube: str, pos):
    """Write a cube's position into the simulator (a scripted state change), one idle step."""
    state = env.get_state()
    adr = env.model.joint(f"object_joint_{'ABC'.index(cube)}").qposadr[0]
    state["qpos"][adr : adr + 3] = pos
    env.set_state(state)
    return env.step(IDLE)


def _in(container: str):
    return [*CONTAINERS[container], 0.02]


@pytest.mark.parametrize("env_id", list(CUBE_IDS))
def test_env_checker_passes(env_id):
    env = gymnasium.make(env_id).unwrapped
    check_env(env, skip_render_check=True)
    assert len(env.feature_names) == env.observation_space.shape[0] == 39
    env.close()


def test_registered_ids_and_subtasks():
    assert gymnasium.spec("Cube-Office-v0").kwargs["tasks"] == OFFICE
    assert gymnasium.spec("Cube-v0").kwargs["tasks"] == ()
    assert set(OFFICE) <= set(SUBTASKS) and len(SUBTASKS) == 18


def test_start_keeps_cubes_apart_and_out_of_containers(office_env):
    for seed in range(5):
        office_env.reset(seed=seed)
        pos = office_env.cube_positions()
        gaps = [np.linalg.norm(pos[i, :2] - pos[j, :2]) for i in range(3) for j in range(i)]
        assert min(gaps) >= 0.07 and not office_env._relations()["in"].any()


def test_ordered_reward_on_scripted_state_changes(office_env):
    office_env.reset(seed=0)
    _, r, term, _, info = _move(office_env, "A", _in("A"))
    assert (r, term, info["tasks_completed"]) == (1.0, False, [OFFICE[0]])
    _, r, _, _, _ = _move(office_env, "B", _in("B"))
    assert r == 1.0
    _, r, term, _, info = _move(office_env, "C", _in("C"))
    assert (r, term, info["num_completed"]) == (1.0, True, 3)


def test_out_of_order_gives_zero(office_env):
    office_env.reset(seed=1)
    _, r, _, _, info = _move(office_env, "B", _in("B"))
    assert r == 0.0 and info["tasks_out_of_order"] == [OFFICE[1]]
    _, r, _, _, _ = _move(office_env, "A", _in("A"))
    assert r == 1.0
    _, r, term, _, info = _move(office_env, "C", _in("C"))  # B can never count now
    assert (r, term, info["num_completed"]) == (0.0, False, 1)


def test_take_out_and_stack_conditions(office_env):
    env = office_env  # completion events count for every subtask, whatever the task
    env.reset(seed=2, options={"start": {"cube_positions": [[0.32, -0.2, 0.02],
                                                              [0.32, 0.0, 0.02],
                                                              [0.32, 0.2, 0.02]]}})
    _, _, _, _, info = _move(env, "A", _in("C"))
    assert info["subtask_done"]["put cube A in container C"]
    assert not info["subtask_done"]["take cube A out"]
    _, _, _, _, info = _move(env, "A", [0.40, -0.1, 0.02])
    assert info["subtask_done"]["take cube A out"]
    _, _, _, _, info = _move(env, "B", [0.32, 0.2, 0.06])
    assert info["subtask_done"]["stack cube B on cube C"]
    assert not info["subtask_done"]["stack cube C on cube B"]


def test_quat_yaw_matches_ogbench_on_single_and_stacked_quaternions():
    from ogbench.manipspace import lie

    q = np.random.default_rng(0).normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    expected = [lie.SO3(wxyz=row).compute_yaw_radians() for row in q]
    np.testing.assert_allclose(quat_yaw(q), expected, atol=1e-12)
    assert quat_yaw(q[3]).shape == () and np.isclose(quat_yaw(q[3]), expected[3])


def test_relational_features_against_hand_computed_offsets():
    obs = np.zeros((1, len(ROBOT_FEATURES) + 21), np.float32)
    eff = ROBOT_FEATURES.index("effector_x")
    obs[0, eff:eff + 3] = [0.1, 0.2, 0.3]
    yaw = np.radians(10)  # gripper yaw 10 deg
    obs[0, ROBOT_FEATURES.index("effector_yaw_cos")] = np.cos(yaw)
    obs[0, ROBOT_FEATURES.index("effector_yaw_sin")] = np.sin(yaw)
    base = len(ROBOT_FEATURES)
    half = np.radians(100) / 2  # cube A at yaw 100 deg: 90 deg past the gripper = 0 folded
    obs[0, base:base + 7] = [0.3, -0.1, 0.02, np.cos(half), 0.0, 0.0, np.sin(half)]
    half = np.radians(-30) / 2  # cube B at yaw -30 deg: -40 deg from the gripper
    obs[0, base + 7:base + 14] = [0.4, 0.0, 0.02, np.cos(half), 0.0, 0.0, np.sin(half)]
    obs[0, base + 14:base + 21] = [0.35, 0.1, 0.06, 1.0, 0.0, 0.0, 0.0]  # cube C, yaw 0
    f = dict(zip(RELATIONAL_FEATURES, relational_features(obs)[0], strict=True))
    assert len(RELATIONAL_FEATURES) == 63 == len(set(RELATIONAL_FEATURES))

    def get(prefix):
        return [f[f"{prefix}_{a}"] for a in "xyz"]
    np.testing.assert_allclose(get("cube_b_from_effector"), [0.3, -0.2, -0.28], atol=1e-6)
    np.testing.assert_allclose([f["cube_a_turn_cos4"], f["cube_a_turn_sin4"], f["cube_a_turn"]],
                               [1.0, 0.0, 0.0], atol=1e-5)
    np.testing.assert_allclose([f["cube_b_turn_cos4"], f["cube_b_turn_sin4"], f["cube_b_turn"]],
                               [np.cos(np.radians(-160)), np.sin(np.radians(-160)),
                                np.radians(-40)], atol=1e-5)
    np.testing.assert_allclose(f["cube_c_turn"], np.radians(-10), atol=1e-5)
    np.testing.assert_allclose(get("container_c_from_cube_a"), [0.23, 0.25, 0.0], atol=1e-6)
    np.testing.assert_allclose(get("container_a_from_cube_c"), [0.18, -0.25, -0.04], atol=1e-6)
    np.testing.assert_allclose(get("above_cube_a_from_cube_b"), [-0.1, -0.1, 0.04], atol=1e-6)
    np.testing.assert_allclose(get("above_cube_b_from_cube_c"), [0.05, -0.1, 0.0], atol=1e-6)


def test_bad_start_is_a_clear_error():
    with pytest.raises(SkillTreeError, match="cube_positions"):
        CubeTaskEnv((), start={"cube_positions": [[0.3, 0.0, 0.02]]})


def test_same_seed_same_trajectory_and_exact_snapshots(office_env):
    actions = np.random.default_rng(0).uniform(-1, 1, (30, 5)).astype(np.float32)

    def roll(seed):
        obs = [office_env.reset(seed=seed)[0]]
        obs += [office_env.step(a)[0] for a in actions]
        return np.stack(obs)

    first = roll(3)
    np.testing.assert_array_equal(first, roll(3))
    office_env.reset(seed=3)
    for a in actions[:15]:
        office_env.step(a)
    snapshot = office_env.get_state()
    tail = np.stack([office_env.step(a)[0] for a in actions[15:]])
    office_env.set_state(snapshot)
    np.testing.assert_array_equal(tail, [office_env.step(a)[0] for a in actions[15:]])
    again = office_env.reset_to_observation(first[20], seed=0)
    np.testing.assert_allclose(again, first[20], atol=1e-5)


def test_simulator_fault_ends_the_episode_with_a_logged_reason(office_env, caplog):
    office_env.reset(seed=0)
    with caplog.at_level(logging.WARNING):
        _, _, term, trunc, info = _move(office_env, "C", [2.0, 0.0, 0.02])
    assert (term, trunc) == (False, True) and "cube C thrown out" in info["fault"]
    assert any("simulator fault" in rec.message for rec in caplog.records)


def test_oracle_completes_a_subtask_from_reset():
    result = run_play_episode("cube", seed=0, noise=0.0, chain=("put cube B in container B",))
    assert result.completed == (True,) and result.fault is None, result.events


def test_a_play_episodes_reset_seed_restarts_it_exactly_on_the_check_env():
    from skilltree.config.presets import resolve_preset
    from skilltree.envs.factory import make_env

    episode = run_play_episode("cube", seed=0, chain=("put cube B in container B",)).episode
    env = make_env(resolve_preset("office"), 1, seed=5, play=True,
                   max_episode_steps=episode.length + 1)  # the closed-loop check's env
    obs = env.reset_to_seeds(np.array([episode.reset_seed]))
    np.testing.assert_array_equal(obs[0], episode.observations[0])
    for action in episode.actions:
        obs = env.step(action[None])[0]
    np.testing.assert_array_equal(obs[0], episode.observations[-1])
    env.close()
    fixed = run_play_episode("cube", seed=0, chain=("put cube B in container B",),
                             start=subtask_start("put cube B in container B"), max_steps=5)
    assert fixed.episode.reset_seed is None  # a reset option the seed alone does not restore


def test_clean_labels_retrace_the_noisy_play_episode():
    chain = ("put cube B in container B",)
    noisy = run_play_episode("cube", seed=0, chain=chain)
    clean = run_play_episode("cube", seed=0, chain=chain, clean_actions=True)
    np.testing.assert_array_equal(clean.episode.observations, noisy.episode.observations)
    np.testing.assert_array_equal(clean.episode.extras["executed_actions"], noisy.episode.actions)
    assert clean.events == noisy.events and "executed_actions" not in noisy.episode.extras
    gap = clean.episode.actions - noisy.episode.actions
    np.testing.assert_array_equal(gap[:, 4], 0.0)  # the gripper command carries no noise
    idle = noisy.episode.subtasks < 0  # pauses are the idle action, noise-free either way
    assert not gap[idle].any() and np.abs(gap[~idle, :4]).mean() > 0.01


@pytest.mark.slow
@pytest.mark.parametrize("name", SUBTASKS)
def test_oracle_completes_every_subtask(name):
    """At least one of three seeds (success rates: benchmarks/bench_ogbench_play.py)."""
    start = subtask_start(name)
    results = [run_play_episode("cube", seed=s, noise=0.0, chain=(name,), start=start)
               for s in range(3)]
    assert any(r.completed == (True,) for r in results), [r.events for r in results]


@pytest.mark.slow
def test_office_chain_is_flagged_in_play_data():
    result = run_play_episode("cube", seed=0, noise=0.0, chain=OFFICE)
    assert result.completed == (True,) * 3 and result.evaluation_done and not result.valid


def test_office_preset_factory_and_batched_protocol():
    from skilltree.config.presets import resolve_preset
    from skilltree.envs.factory import make_env

    preset = resolve_preset("office")
    assert (preset.family, preset.env_id, preset.tasks) == ("office", "Cube-Office-v0", OFFICE)
    assert preset.max_episode_steps == 350
    assert preset.overrides["pretrain"]["num_skills"] == 16
    assert preset.overrides["distill"]["dc_threshold"] == 1
    env = make_env(preset, 2, seed=0)
    assert isinstance(env, BatchedCubeEnv) and env.envs[0].max_episode_steps == 350
    obs = env.reset(seed=1)
    obs2, reward, _, _, info = env.step(np.zeros((2, 5), np.float32))
    assert obs.shape == (2, 39) and info["subtask_done"].shape == (2, 18) and env.tasks == OFFICE
    np.testing.assert_allclose(env.reset_to_observations(obs2), obs2, atol=1e-5)
    env.close()
