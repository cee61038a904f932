"""The state-feedback Franka Kitchen demonstrator (needs the `kitchen` extra)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

from skilltree.collect import collect  # noqa: E402
from skilltree.config.collect import CollectConfig  # noqa: E402
from skilltree.config.run import build_config, config_problems  # noqa: E402
from skilltree.envs.franka import (  # noqa: E402
    PHASES,
    ExpertStyle,
    FeedbackDriver,
    FeedbackExpert,
    FeedbackStyle,
    run_play_episode,
)
from skilltree.envs.franka.feedback import SUBTASK_BUDGET  # noqa: E402
from skilltree.envs.kitchen import SUBTASKS, FrankaKitchenEnv  # noqa: E402
from skilltree.errors import SkillTreeError  # noqa: E402


def _record(chain, style, steps, seed=0):
    """Run a FeedbackDriver; return (observation, label, action) per step."""
    env = FrankaKitchenEnv(tasks=(), max_episode_steps=1000)
    obs, _ = env.reset(seed=seed)
    driver = FeedbackDriver(env, chain, np.random.default_rng(seed), style)
    rows = []
    for _ in range(steps):
        action = driver.act(obs)
        if driver.done:
            break
        rows.append((obs.copy(), driver.label, action))
        obs, *_ = env.step(action)
    env.close()
    return rows


def test_action_is_a_function_of_observation_subtask_and_style():
    # No action noise: the action is then exactly a function of (obs, subtask, style).
    style = FeedbackStyle(ExpertStyle(speed=0.9, clearance=0.05, amount=0.3), plan_seed=7)
    rows = _record(("microwave", "kettle"), style, steps=110)
    assert {label for _, label, _ in rows} >= {0, 1}
    other_env = FrankaKitchenEnv(tasks=())  # another simulator with no history of its own
    other = FeedbackExpert(other_env.model, other_env.dt, other_env.initial_qpos)
    for obs, label, action in rows[::-1]:  # backwards: no state carried between calls
        if label < 0:
            continue
        again, _ = other.action(obs, SUBTASKS[label], style)
        np.testing.assert_array_equal(again, action)
    # ...and the style matters: another plan seed moves the grasp point, so the action differs.
    moved = FeedbackStyle(style.expert, plan_seed=8)
    obs, label, action = next(r for r in rows if r[1] == 0)
    assert not np.array_equal(other.action(obs, SUBTASKS[label], moved)[0], action)
    other_env.close()


def test_noise_comes_only_from_the_given_generator():
    style = FeedbackStyle(ExpertStyle(action_noise=0.05), plan_seed=1)
    env = FrankaKitchenEnv(tasks=())
    obs, _ = env.reset(seed=0)
    expert = FeedbackExpert(env.model, env.dt, env.initial_qpos)
    a1, _ = expert.action(obs, "slide cabinet", style, np.random.default_rng(5))
    a2, _ = expert.action(obs, "slide cabinet", style, np.random.default_rng(5))
    clean, _ = expert.action(obs, "slide cabinet", style)
    np.testing.assert_array_equal(a1, a2)
    assert not np.array_equal(a1, clean)
    np.testing.assert_array_equal(a1[7:], clean[7:])  # the fingers get no noise
    env.close()


@pytest.mark.parametrize("name", SUBTASKS)
def test_each_feedback_expert_completes_its_subtask_from_reset(name):
    env = FrankaKitchenEnv(tasks=(), max_episode_steps=1000)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(SUBTASKS.index(name))
    driver = FeedbackDriver(env, [name], rng, FeedbackStyle.sample(rng, 0.05))
    done, steps = False, 0
    while True:
        action = driver.act(obs)
        if driver.done:
            break
        obs, _, _, _, info = env.step(action)
        steps += 1
        done = done or info["subtask_done"][name]
        assert driver.label in (-1, SUBTASKS.index(name))  # -1: the pause before it
    env.close()
    assert done, f"{name} not completed in {steps} steps"
    assert steps < SUBTASK_BUDGET, f"{name}: the driver never saw the subtask finished"
    assert not any(info["subtask_done"][n] for n in SUBTASKS if n != name)


def test_feedback_play_episode_is_deterministic_and_labelled():
    chain = ("light switch", "slide cabinet")
    a = run_play_episode(123, chain=chain, demonstrator="feedback")
    b = run_play_episode(123, chain=chain, demonstrator="feedback")
    np.testing.assert_array_equal(a.episode.observations, b.episode.observations)
    np.testing.assert_array_equal(a.episode.actions, b.episode.actions)
    assert a.completed == (True, True) and a.events == chain
    labels = set(np.unique(a.episode.subtasks).tolist())
    assert labels <= {-1, *(SUBTASKS.index(n) for n in chain)}
    assert {SUBTASKS.index(n) for n in chain} <= labels
    phases = {PHASES[i] for i in a.episode.extras["phase"]}
    assert {"transit", "approach", "operate", "retreat"} <= phases
    with pytest.raises(ValueError, match="unknown Kitchen demonstrator 'scripted'"):
        run_play_episode(123, chain=chain, demonstrator="scripted")


def test_demonstrator_option_names_the_dataset_and_is_kitchen_only():
    assert CollectConfig(episodes=600).resolved_dataset_id("kitchen") == "kitchen/play-600ep-s0-v0"
    fb = CollectConfig(episodes=600, demonstrator="feedback")
    assert fb.resolved_dataset_id("kitchen") == "kitchen/play-600ep-s0-feedback-v0"
    feedback = {"collect": {"demonstrator": "feedback"}}
    cfg = build_config("minikitchen", file_overrides=feedback)
    assert any("collect.demonstrator=feedback is for Franka Kitchen only" in p
               for p in config_problems(cfg))
    kitchen = build_config("kitchen-mkbl", file_overrides=feedback)
    assert not any("demonstrator" in p for p in config_problems(kitchen))
    # The library refuses it too, before writing data under a `-feedback` id it did not make.
    with pytest.raises(SkillTreeError, match="collect.demonstrator=feedback is for Franka "
                                             "Kitchen only; minikitchen has one demonstrator"):
        collect(fb, "minikitchen", progress=False)
