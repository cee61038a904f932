"""Figures printed as people read them, and a closed-loop check with nothing to reproduce."""

from __future__ import annotations

import numpy as np

from skilltree.data.episode import Episode
from skilltree.envs.minikitchen import BatchedMiniKitchen
from skilltree.models.skill_model import SkillModel, SkillModelConfig
from skilltree.pipeline.stages import percent
from skilltree.pretrain import closed_loop_check


def test_rates_print_as_percentages_or_say_why_not():
    assert percent(0.8499298737727911, "x") == "85.0%"
    assert percent(1.0, "x") == "100.0%"
    assert percent(0.0, "x") == "0.0%"
    assert percent(None, "the held-out demonstrations complete no subtask") == (
        "n/a (the held-out demonstrations complete no subtask)")


def test_demonstrations_that_complete_nothing_give_no_rate_not_a_perfect_one():
    env = BatchedMiniKitchen(3, tasks=(), seed=0)
    obs = [env.reset(seed=0)]
    for _ in range(20):  # standing still completes no subtask
        obs.append(env.step(np.zeros((3, 3), np.float32))[0])
    stacked = np.stack(obs, axis=1).astype(np.float32)
    demos = [Episode(stacked[i], np.zeros((20, 3), np.float32), np.zeros(20, np.float32),
                     np.zeros(20, bool), np.arange(20) == 19, id=i) for i in range(3)]
    model = SkillModel(SkillModelConfig(obs_dim=13, act_dim=3, num_skills=4, latent_dim=2,
                                        horizon=5, encoder_hidden=8, decoder_hidden=8,
                                        decoder_layers=1, prior_depth=1))
    report = closed_loop_check(model, demos, env_factory=lambda n, steps: BatchedMiniKitchen(
        n, tasks=(), max_episode_steps=steps, seed=0))
    assert report["demo_completions"] == 0
    assert report["reproduction_rate"] is None
    assert report["episodes_fully_reproduced"] is None  # 0 of 0 is not a success
