"""DART-style Franka Kitchen play data (`collect.clean_actions`): the noisy action is executed,
the expert's action before its noise is recorded (needs the `kitchen` extra)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

from skilltree.collect import collect  # noqa: E402
from skilltree.config.collect import CollectConfig  # noqa: E402
from skilltree.config.run import build_config, config_problems  # noqa: E402
from skilltree.data.minari_read import load_dataset  # noqa: E402
from skilltree.envs.franka import ARM, FeedbackExpert, FeedbackStyle, run_play_episode  # noqa: E402
from skilltree.envs.franka.play import DEFAULT_NOISE  # noqa: E402
from skilltree.envs.kitchen import SUBTASKS, FrankaKitchenEnv  # noqa: E402
from skilltree.errors import SkillTreeError  # noqa: E402

CHAIN = ("light switch", "slide cabinet")


@pytest.mark.parametrize("demonstrator", ["plan", "feedback"])
def test_clean_labels_leave_the_executed_trajectory_unchanged(demonstrator):
    noisy = run_play_episode(123, chain=CHAIN, demonstrator=demonstrator)
    clean = run_play_episode(123, chain=CHAIN, demonstrator=demonstrator, clean_actions=True)
    # The same draws and the same executed actions: the same states and completions.
    np.testing.assert_array_equal(clean.episode.observations, noisy.episode.observations)
    np.testing.assert_array_equal(clean.episode.extras["executed_actions"], noisy.episode.actions)
    assert clean.events == noisy.events == CHAIN and "executed_actions" not in noisy.episode.extras
    # The labels differ from the executed actions by the arm noise alone (clipping aside).
    gap = clean.episode.actions - noisy.episode.actions
    np.testing.assert_array_equal(gap[:, ARM:], 0.0)
    assert 0.5 * DEFAULT_NOISE < gap[:, :ARM].std() < 2.0 * DEFAULT_NOISE


def test_feedback_clean_label_is_the_noise_free_action_of_the_observation():
    result = run_play_episode(123, chain=CHAIN, demonstrator="feedback", clean_actions=True)
    ep = result.episode
    rng = np.random.default_rng(123)  # run_play_episode's draws: the style, with the chain given
    style = FeedbackStyle.sample(rng, DEFAULT_NOISE)
    env = FrankaKitchenEnv(tasks=())
    expert = FeedbackExpert(env.model, env.dt, env.initial_qpos)
    steps = [t for t in range(0, ep.length, 3) if ep.subtasks[t] >= 0]
    assert len(steps) > 20
    for t in steps:
        again, _ = expert.action(ep.observations[t], SUBTASKS[ep.subtasks[t]], style)
        np.testing.assert_array_equal(again, ep.actions[t])
    env.close()


def test_clean_dataset_round_trips_and_is_named_apart(tmp_path):
    cfg = CollectConfig(episodes=1, workers=1, clean_actions=True)
    info = collect(cfg, "kitchen", root=tmp_path, progress=False)
    assert info["dataset_id"] == "kitchen/play-1ep-s0-clean-v0" and not info["skipped"]
    (ep,) = load_dataset(info["dataset_id"], root=tmp_path).episodes
    assert ep.extras["executed_actions"].shape == ep.actions.shape
    assert not np.array_equal(ep.extras["executed_actions"], ep.actions)
    assert collect(cfg, "kitchen", root=tmp_path, progress=False)["skipped"]
    # A dataset written under an explicit id is not reused for other settings.
    plain = CollectConfig(episodes=1, workers=1, dataset_id=info["dataset_id"])
    with pytest.raises(SkillTreeError, match=r"clean_actions=True, not collect.clean_actions="
                                             r"False; pass --collect.overwrite"):
        collect(plain, "kitchen", root=tmp_path, progress=False)


def test_clean_actions_is_refused_on_minikitchen():
    cfg = build_config("minikitchen", file_overrides={"collect": {"clean_actions": True}})
    assert any("collect.clean_actions is for the MuJoCo families" in p
               for p in config_problems(cfg))
    with pytest.raises(SkillTreeError, match="collect.clean_actions is for the MuJoCo families"):
        collect(CollectConfig(episodes=1, clean_actions=True), "minikitchen", progress=False)
    kitchen = build_config("kitchen-mkbl", file_overrides={"collect": {"noise": None}})
    assert not any("clean_actions" in p for p in config_problems(kitchen))
    assert kitchen.dataset_ref() == "kitchen/play-600ep-s0-clean-v0"
