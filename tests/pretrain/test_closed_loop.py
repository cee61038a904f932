"""The closed-loop check replays its demonstrations in batches of envs: same report as one batch."""

from __future__ import annotations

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
