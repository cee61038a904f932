"""MiniKitchen: API, determinism, physics rules, ordered reward, batching."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import skilltree.envs  # noqa: F401  (registers the ids)
from skilltree.envs import minikitchen as mk
from skilltree.envs.minikitchen import (
    FEATURE_NAMES,
    MKBL,
    MLSH,
    SUBTASKS,
    BatchedMiniKitchen,
    MiniKitchenEnv,
    holding_from_observation,
)

ZERO = np.array([[0.0, 0.0, -1.0]])


def random_actions(rng: np.random.Generator, t: int, n: int) -> np.ndarray:
    return rng.uniform(-1, 1, (t, n, 3)).astype(np.float32)


def set_objects(env: BatchedMiniKitchen, **values: float) -> None:
    """Edit object-state columns (by feature name) and the gripper of env 0 via set_state."""
    state = env.get_state()
    for name, value in values.items():
        if name == "gripper":
            state["gripper_pos"][0] = value
            state["gripper_vel"][0] = 0.0
        else:
            state["objects"][0, FEATURE_NAMES.index(name) - 5] = value
    env.set_state(state)


def test_constants_and_registration():
    assert SUBTASKS == (
        "microwave",
        "kettle",
        "bottom burner",
        "top burner",
        "light switch",
        "slide cabinet",
        "hinge cabinet",
    )
    assert len(FEATURE_NAMES) == 13 and FEATURE_NAMES[5] == "microwave_angle"
    for env_id, tasks in [
        ("MiniKitchen-v0", ()),
        ("MiniKitchen-MKBL-v0", MKBL),
        ("MiniKitchen-MLSH-v0", MLSH),
    ]:
        env = gym.make(env_id)
        assert env.unwrapped.tasks == tasks
        assert env.unwrapped.feature_names == FEATURE_NAMES
        assert env.spec.max_episode_steps is None  # no TimeLimit: the env truncates itself
        env.close()
    custom = gym.make("MiniKitchen-v0", tasks=["kettle", "microwave"])
    assert custom.unwrapped.tasks == ("kettle", "microwave")


@pytest.mark.parametrize("env_id", ["MiniKitchen-MKBL-v0", "MiniKitchen-MLSH-v0"])
def test_check_env_passes_without_warnings(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    frame = env.unwrapped.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8


def test_render_shows_state_changes():
    env = MiniKitchenEnv(render_mode="rgb_array", image_size=96)
    obs, _ = env.reset(seed=0)
    before = env.render()
    opened = obs.copy()
    opened[5] = 1.2
    env.reset(options={"observation": opened})
    after = env.render()
    assert before.shape == (96, 96, 3) and (before != after).any()


def test_same_seed_same_trajectory_and_different_seed_different_start():
    rng = np.random.default_rng(1)
    acts = random_actions(rng, 300, 1)
    runs = []
    for _ in range(2):
        env = gym.make("MiniKitchen-MKBL-v0")
        obs, _ = env.reset(seed=7)
        traj = [obs]
        for a in acts:
            obs, _, term, trunc, _ = env.step(a[0])
            traj.append(obs)
            if term or trunc:
                break
        runs.append(np.array(traj))
    assert runs[0].shape == runs[1].shape and np.array_equal(runs[0], runs[1])
    env = gym.make("MiniKitchen-MKBL-v0")
    assert not np.array_equal(env.reset(seed=7)[0], env.reset(seed=8)[0])
    # The first row of a seeded batch equals the single env reset with that seed.
    assert np.array_equal(BatchedMiniKitchen(4, seed=7).reset(seed=7)[0], runs[0][0])


def test_reset_to_observations_replays_exactly():
    rng = np.random.default_rng(2)
    acts = random_actions(rng, 200, 6)
    env = BatchedMiniKitchen(6, seed=3)
    first = env.reset(seed=11)
    assert first.dtype == np.float32 and first.shape == (6, 13)
    traj1 = [env.step(a)[0] for a in acts]
    other = BatchedMiniKitchen(6, seed=99)
    assert np.array_equal(other.reset_to_observations(first), first)
    traj2 = [other.step(a)[0] for a in acts]
    assert np.array_equal(np.array(traj1), np.array(traj2))


def test_get_set_state_round_trip():
    rng = np.random.default_rng(3)
    env = BatchedMiniKitchen(3, tasks=MKBL, seed=0)
    for a in random_actions(rng, 50, 3):
        env.step(a)
    state = env.get_state()
    acts = random_actions(rng, 60, 3)
    out1 = [env.step(a) for a in acts]
    env.set_state(state)
    out2 = [env.step(a) for a in acts]
    for (o1, r1, *_, i1), (o2, r2, *_, i2) in zip(out1, out2, strict=True):
        assert np.array_equal(o1, o2) and np.array_equal(r1, r2)
        assert np.array_equal(i1["subtask_done"], i2["subtask_done"])


def test_masked_reset_only_touches_masked_rows():
    env = BatchedMiniKitchen(4, seed=0)
    for a in random_actions(np.random.default_rng(0), 20, 4):
        env.step(a)
    before = env.observations()
    mask = np.array([False, True, False, True])
    after = env.reset(mask=mask)
    assert np.array_equal(after[~mask], before[~mask])
    assert not np.array_equal(after[mask], before[mask])
    assert env.elapsed.tolist() == [20, 0, 20, 0]
    assert (after[mask, 2:5] == 0).all()  # at rest, grip open


def test_velocity_and_grip_dynamics_hand_computed():
    env = BatchedMiniKitchen(1, tasks=())
    set_objects(env, gripper=[0.5, 0.5])
    obs = env.step(np.array([[1.0, 0.0, 1.0]]))[0][0]
    # v = 0 + 0.5 (1 * 0.02 - 0) = 0.01; g = 0 + 0.5 (1 - 0) = 0.5 (not yet closed)
    assert obs[[0, 1, 2, 3, 4]] == pytest.approx([0.51, 0.5, 0.01, 0.0, 0.5])
    obs = env.step(np.array([[1.0, -1.0, 1.0]]))[0][0]
    # v = (0.01 + 0.5 (0.02 - 0.01), 0 + 0.5 (-0.02)) = (0.015, -0.01); g = 0.75
    assert obs[[0, 1, 2, 3, 4]] == pytest.approx([0.525, 0.49, 0.015, -0.01, 0.75])
    for _ in range(60):
        obs = env.step(np.array([[1.0, 1.0, -1.0]]))[0][0]
    assert obs[0] == pytest.approx(1.0) and obs[2] == 0.0  # clipped at the wall, no velocity


def close_grip(env: BatchedMiniKitchen, steps: int = 2) -> dict:
    info = {}
    for _ in range(steps):
        *_, info = env.step(np.array([[0.0, 0.0, 1.0]]))
    return info


def test_microwave_door_follows_the_arc():
    env = BatchedMiniKitchen(1, tasks=())
    env.reset(seed=0)
    set_objects(env, gripper=[0.27 + 0.01, 0.80], microwave_angle=0.0)
    assert close_grip(env)["held"][0] == mk.MICROWAVE
    assert np.allclose(env.p[0], [0.27, 0.80])  # snapped onto the handle
    for _ in range(40):
        obs, *_, info = env.step(np.array([[-0.3, -1.0, 1.0]]))
        assert np.hypot(*(obs[0, :2] - mk.ROT_PIVOT[0])) == pytest.approx(0.22, abs=1e-6)
    assert obs[0, 5] > 0.8 and info["subtask_done"][0, mk.MICROWAVE]
    # Released, the door stays where it was left.
    angle = obs[0, 5]
    for _ in range(5):
        obs, *_ = env.step(np.array([[1.0, 1.0, -1.0]]))
    assert obs[0, 5] == angle and holding_from_observation(obs)[0] == -1


def test_kettle_blocks_the_bottom_burner_until_moved():
    env = BatchedMiniKitchen(1, tasks=())
    env.reset(seed=0)
    knob_handle = mk.ROT_PIVOT[mk.BOTTOM] + [0.0, -0.05]
    set_objects(env, gripper=knob_handle)
    assert close_grip(env)["held"][0] == -1  # the kettle covers the knob
    env.step(np.array([[0.0, 0.0, -1.0]]))
    env.step(np.array([[0.0, 0.0, -1.0]]))
    set_objects(env, gripper=knob_handle, kettle_x=0.62, kettle_y=0.58)
    assert close_grip(env)["held"][0] == mk.BOTTOM
    # The top burner is blocked the same way when the kettle stands on it.
    env.reset(seed=0)
    set_objects(env, gripper=mk.ROT_PIVOT[mk.TOP] + [0.0, -0.05], kettle_x=0.62, kettle_y=0.33)
    assert close_grip(env)["held"][0] == -1


def test_open_hinge_door_blocks_the_slide_cabinet():
    env = BatchedMiniKitchen(1, tasks=())
    env.reset(seed=0)
    set_objects(env, gripper=[mk.SLIDE_X0, mk.SLIDE_Y], hinge_cabinet_angle=0.5)
    assert close_grip(env)["held"][0] == -1
    env.step(np.array([[0.0, 0.0, -1.0]]))
    set_objects(env, gripper=[mk.SLIDE_X0, mk.SLIDE_Y], hinge_cabinet_angle=0.0)
    assert close_grip(env)["held"][0] == mk.SLIDE
    for _ in range(30):
        obs, *_ = env.step(np.array([[1.0, 0.3, 1.0]]))
    assert obs[0, 11] == pytest.approx(mk.SLIDE_MAX) and obs[0, 1] == pytest.approx(mk.SLIDE_Y)


def test_light_switch_needs_a_closed_gripper_from_the_plus_x_side():
    env = BatchedMiniKitchen(1, tasks=())
    env.reset(seed=0)
    start = [mk.LIGHT_X0 + 0.06, mk.LIGHT_Y]
    set_objects(env, gripper=start, light_switch_pos=0.0)
    for _ in range(20):  # open gripper passes through
        obs, *_ = env.step(np.array([[-1.0, 0.0, -1.0]]))
    assert obs[0, 10] == 0.0 and obs[0, 0] < mk.LIGHT_X0 - 0.1
    set_objects(env, gripper=start, light_switch_pos=0.0)
    close_grip(env)
    for _ in range(20):
        obs, *_, info = env.step(np.array([[-1.0, 0.0, 1.0]]))
    assert obs[0, 10] == pytest.approx(mk.LIGHT_MAX)  # pushed to its limit
    assert obs[0, 0] == pytest.approx(mk.LIGHT_X0 - mk.LIGHT_MAX + mk.LIGHT_CONTACT)  # stopped
    assert info["subtask_done"][0, mk.LIGHT]
    # From the -x side a closed gripper pushes it back toward +x.
    env.step(np.array([[0.0, 1.0, 1.0]]))
    set_objects(env, gripper=[mk.LIGHT_X0 - 0.3, mk.LIGHT_Y])
    for _ in range(20):
        obs, *_ = env.step(np.array([[1.0, 0.0, 1.0]]))
    assert obs[0, 10] < 0.05


def test_ordered_reward_via_scripted_state_changes():
    env = BatchedMiniKitchen(1, tasks=MKBL)
    env.reset(seed=0)
    set_objects(env, light_switch_pos=0.12)  # last subtask first: out of order
    _, r, term, _, info = env.step(ZERO)
    assert r[0] == 0 and info["subtask_done"][0, mk.LIGHT] and info["out_of_order"][0, mk.LIGHT]
    rewards = []
    for change in (
        {"microwave_angle": 1.0},
        {"kettle_x": 0.62, "kettle_y": 0.58},
        {"bottom_burner_angle": 1.3},
    ):
        set_objects(env, **change)
        _, r, term, _, info = env.step(ZERO)
        rewards.append(float(r[0]))
        assert not term[0]
    assert rewards == [1.0, 1.0, 1.0] and info["num_completed"][0] == 3
    set_objects(env, light_switch_pos=0.0)
    env.step(ZERO)
    set_objects(env, light_switch_pos=0.14)  # doing it again later is never rewarded
    _, r, term, _, info = env.step(ZERO)
    assert r[0] == 0 and not term[0] and info["num_completed"][0] == 3
    assert info["completed_in_order"][0].tolist() == [True, True, True, False, False, False, False]


def test_in_order_completion_terminates_and_info_of_the_gym_env():
    env = MiniKitchenEnv(tasks=MLSH)
    env.reset(seed=4)
    core = env.core
    total = 0.0
    for change in (
        {"microwave_angle": 0.9},
        {"top_burner_angle": 1.5},
        {"light_switch_pos": 0.11},
        {"slide_cabinet_pos": 0.2},
        {"hinge_cabinet_angle": 1.0},
    ):
        set_objects(core, **change)
        _, r, term, trunc, info = env.step(np.array([0.0, 0.0, -1.0], dtype=np.float32))
        total += r
    assert total == 4.0 and term and not trunc
    assert info["tasks_completed"] == list(MLSH) and info["num_completed"] == 4
    assert info["tasks_out_of_order"] == []
    assert info["subtask_done"] == {n: n != "kettle" and n != "bottom burner" for n in SUBTASKS}


def test_truncation_at_280_steps_and_play_never_terminates():
    env = gym.make("MiniKitchen-v0")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for t in range(1, 281):
        _, r, term, trunc, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        assert r == 0.0 and not term
        assert trunc == (t == 280)


def test_batched_step_equals_single_env_steps():
    n = 8
    rng = np.random.default_rng(5)
    batched = BatchedMiniKitchen(n, tasks=MKBL, seed=0)
    obs = batched.reset(seed=21)
    singles = [MiniKitchenEnv(tasks=MKBL) for _ in range(n)]
    for i, env in enumerate(singles):
        env.reset(options={"observation": obs[i]})
    # Biased random actions with the grip often closed, so grasps and contacts happen.
    acts = random_actions(rng, 250, n)
    acts[..., 2] += 0.6
    holds = 0
    for a in acts:
        bo, br, bte, btr, binfo = batched.step(a)
        holds += int((binfo["held"] >= 0).sum())
        for i, env in enumerate(singles):
            so, sr, ste, strunc, sinfo = env.step(a[i])
            assert np.array_equal(so, bo[i])
            assert sr == br[i] and ste == bte[i] and strunc == btr[i]
            assert sinfo["num_completed"] == binfo["num_completed"][i]
    assert holds > 0


def test_holding_is_recoverable_from_observations():
    rng = np.random.default_rng(6)
    env = BatchedMiniKitchen(16, tasks=(), seed=1)
    acts = random_actions(rng, 300, 16)
    acts[..., 2] += 0.8
    held_steps = 0
    for a in acts:
        obs, *_, info = env.step(a)
        assert np.array_equal(holding_from_observation(obs), info["held"])
        held_steps += int((info["held"] >= 0).sum())
    assert held_steps > 0


def test_bad_inputs_raise():
    env = BatchedMiniKitchen(2)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full((2, 3), np.nan))
    with pytest.raises(ValueError, match="shape"):
        env.reset_to_observations(np.zeros((2, 12)))
