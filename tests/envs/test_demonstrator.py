"""Scripted experts (success from random reachable states) and play-data properties."""

import numpy as np
import pytest

from skilltree.envs import minikitchen as mk
from skilltree.envs.minikitchen import (
    FORBIDDEN_SEQUENCES,
    PHASES,
    ExpertStyle,
    SubtaskExpert,
    completed_sequence,
    feasible,
    generate_play_episodes,
    run_expert_chain,
)


def random_reachable_state(env: mk.BatchedMiniKitchen, target: str, rng: np.random.Generator):
    """Reset, run 0-2 other random feasible subtasks, then wander with random grip actions."""
    env.reset(seed=int(rng.integers(1 << 31)))
    others = [s for s in mk.SUBTASKS if s != target]
    for name in rng.choice(others, size=int(rng.integers(0, 3)), replace=False):
        if feasible(env.observations()[0], name):
            run_expert_chain(env, [name], rng, ExpertStyle.sample(rng))
    if not feasible(env.observations()[0], target) and target in ("bottom burner", "top burner"):
        run_expert_chain(env, ["kettle"], rng, ExpertStyle.sample(rng))  # unblock the knob
    for _ in range(int(rng.integers(0, 15))):
        env.step(rng.uniform(-1, 1, (1, 3)))
    env.tracker.reset()  # count events from here on
    env.elapsed[:] = 0


@pytest.mark.parametrize("subtask", mk.SUBTASKS)
def test_expert_success_from_random_reachable_states(subtask):
    rng = np.random.default_rng(mk.SUBTASKS.index(subtask))
    env = mk.BatchedMiniKitchen(1, tasks=(), max_episode_steps=10_000)
    successes, steps, trials = [], [], 0
    while len(successes) < 40:
        trials += 1
        random_reachable_state(env, subtask, rng)
        if not feasible(env.observations()[0], subtask):
            continue
        result = run_expert_chain(env, [subtask], rng, ExpertStyle.sample(rng))
        successes.append(result.success[0])
        steps.append(result.steps[0])
    assert trials < 120
    assert np.mean(successes) >= 0.95, (subtask, np.mean(successes))
    assert np.mean(steps) < 70


def test_feasibility_follows_the_order_rules():
    env = mk.BatchedMiniKitchen(1, tasks=(), seed=0)
    obs = env.reset(seed=0)[0]
    assert not feasible(obs, "bottom burner")  # the kettle stands on it
    assert all(feasible(obs, s) for s in mk.SUBTASKS if s != "bottom burner")
    opened = obs.copy()
    opened[12] = 0.5
    assert not feasible(opened, "slide cabinet")
    moved = obs.copy()
    moved[6:8] = mk.KETTLE_GOAL
    assert feasible(moved, "bottom burner") and not feasible(moved, "kettle")  # kettle done
    batch = feasible(np.stack([obs, moved]), "bottom burner")
    assert batch.tolist() == [False, True]
    assert feasible(env.get_state(), "bottom burner").tolist() == [False]


def test_expert_chains_solve_mkbl_and_mlsh_within_the_episode():
    rng = np.random.default_rng(0)
    for tasks in (mk.MKBL, mk.MLSH):
        solved, lengths = 0, []
        for seed in range(10):
            env = mk.MiniKitchenEnv(tasks=tasks)
            env.reset(seed=seed)
            result = run_expert_chain(env, tasks, rng, ExpertStyle.sample(rng))
            solved += result.terminated and result.total_reward == 4.0
            lengths.append(len(result.actions))
        assert solved == 10, tasks
        assert max(lengths) < 230  # leaves room for slower learned skills in 280 steps


def test_expert_recovers_when_holding_something_else():
    env = mk.BatchedMiniKitchen(1, tasks=())
    env.reset(seed=3)
    state = env.get_state()
    state["gripper_pos"][0] = env.q[0, 1:3]  # on the kettle
    env.set_state(state)
    for _ in range(2):
        env.step(np.array([[0.0, 0.0, 1.0]]))
    assert env.held[0] == mk.KETTLE
    rng = np.random.default_rng(1)
    expert = SubtaskExpert("microwave", rng)
    phases = []
    obs = env.observations()[0]
    while not expert.done:
        a = expert.act(obs)
        phases.append(expert.phase)
        obs = env.step(a[None])[0][0]
    assert phases[0] == "release" and not expert.gave_up
    assert env.tracker.subtask_done[0, mk.MICROWAVE]
    assert set(phases) <= set(PHASES)


@pytest.fixture(scope="module")
def play():
    return generate_play_episodes(40, seed=123)


def test_play_episodes_structure(play):
    assert len(play) == 40 and [e.id for e in play] == list(range(40))
    orders = [completed_sequence(e) for e in play]  # recomputed by replaying the actions
    for e, order in zip(play, orders, strict=True):
        t = e.length
        assert 1 <= t <= mk.MAX_EPISODE_STEPS
        assert e.observations.shape == (t + 1, mk.OBS_DIM) and e.observations.dtype == np.float32
        assert e.actions.shape == (t, 3) and np.abs(e.actions).max() <= 1.0
        assert (e.rewards == 0).all() and not e.terminations.any()
        assert e.truncations[-1] and not e.truncations[:-1].any()
        assert e.subtasks.shape == (t,) and e.subtasks.min() >= -1 and e.subtasks.max() <= 6
        assert e.extras["phase"].shape == (t,)
        assert 2 <= len(order) <= 4
        assert order not in FORBIDDEN_SEQUENCES
        pursued = {mk.SUBTASKS[i] for i in e.subtasks if i >= 0}
        assert set(order) <= pursued  # no accidental completions in this sample
    # Variety: different lengths, orders and several distinct first subtasks.
    assert len(set(orders)) > 20
    assert len({o[0] for o in orders}) >= 5


def test_play_replays_exactly_from_first_observation(play):
    env = mk.BatchedMiniKitchen(1, tasks=())
    for e in play[:10]:
        env.reset_to_observations(e.observations[:1])
        obs = [env.step(a[None])[0][0] for a in e.actions]
        assert np.array_equal(np.array(obs), e.observations[1:])


def test_play_is_deterministic_and_independent_of_batching(play):
    again = generate_play_episodes(12, seed=123, num_envs=5)
    for a, b in zip(play[:12], again, strict=True):
        assert np.array_equal(a.observations, b.observations)
        assert np.array_equal(a.actions, b.actions)
        assert np.array_equal(a.subtasks, b.subtasks)
    other = generate_play_episodes(3, seed=124)
    assert not np.array_equal(other[0].observations[0], play[0].observations[0])
