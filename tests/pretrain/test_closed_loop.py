"""The closed-loop check replays its demonstrations in batches of envs: same report as one batch."""

from __future__ import annotations

import numpy as np
import torch

from skilltree.config.pretrain import PretrainConfig
from skilltree.envs.minikitchen import (
    ACT_DIM,
    FEATURE_NAMES,
    OBS_DIM,
    SUBTASKS,
    generate_play_episodes,
)
from skilltree.models.skill_model import SkillModel, SkillModelConfig
from skilltree.pretrain import closed_loop


def test_batches_of_envs_give_the_same_report(monkeypatch):
    demos = generate_play_episodes(4, seed=3)
    torch.manual_seed(0)
    config = SkillModelConfig.from_pretrain(PretrainConfig(num_skills=4), OBS_DIM, ACT_DIM,
                                            FEATURE_NAMES)
    model = SkillModel(config)
    whole = closed_loop.closed_loop_check(model, demos, subtask_names=SUBTASKS)
    made = []

    def factory(n, steps):
        made.append(n)
        return closed_loop._default_env_factory(n, steps)

    monkeypatch.setattr(closed_loop, "MAX_ENVS", 3)
    batched = closed_loop.closed_loop_check(model, demos, env_factory=factory,
                                            subtask_names=SUBTASKS)
    assert made == [3, 1] * 2  # demonstrations, then skills, 3 envs at a time
    assert batched == whole and whole["demo_completions"] > 0


def test_replay_scores_any_policy_against_the_demonstrations(monkeypatch):
    demos = generate_play_episodes(5, seed=4)
    monkeypatch.setattr(closed_loop, "MAX_ENVS", 3)
    seen = []

    def own_actions(obs, t, rows):
        seen.append((rows.start, rows.stop, t))
        return np.stack([demos[i].actions[min(t, demos[i].length - 1)]
                         for i in range(rows.start, rows.stop)])

    same = closed_loop.closed_loop_replay(demos, own_actions, subtask_names=SUBTASKS)
    assert same["demo_completions"] > 0
    assert same["reproduction_rate"] == 1.0 and same["episodes_fully_reproduced"] == 1.0
    assert {(lo, hi) for lo, hi, _ in seen} == {(0, 3), (3, 5)}
    still = closed_loop.closed_loop_replay(
        demos, lambda obs, t, rows: np.zeros((rows.stop - rows.start, ACT_DIM), np.float32),
        subtask_names=SUBTASKS)
    assert still["demo_completions"] == same["demo_completions"]
    assert still["reproduction_rate"] == 0.0 and still["extra_completions"] == 0
    assert still["rate_by_completion_order"] == [0.0] * len(same["rate_by_completion_order"])
