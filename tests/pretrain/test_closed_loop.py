"""The closed-loop check replays its demonstrations in batches of envs: same report as one batch."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from skilltree.config.pretrain import PretrainConfig
from skilltree.data.episode import Episode
from skilltree.envs.minikitchen import (
    ACT_DIM,
    FEATURE_NAMES,
    OBS_DIM,
    SUBTASKS,
    generate_play_episodes,
)
from skilltree.envs.reset_seeding import PerEnvSeeding, StartObservationSeeding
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


class HiddenDriftEnv:
    """A batched env whose observation (the position x) hides a drift v drawn from the reset
    seed: only a seeded reset restores it. Subtask 0 is done once x > 3."""

    subtasks = ("far",)

    def __init__(self, num_envs: int):
        self.num_envs = num_envs
        self.x = np.zeros(num_envs)
        self.v = np.zeros(num_envs)

    @staticmethod
    def drift(seed: int) -> float:
        return float(np.random.default_rng(seed).uniform(0.5, 1.0))

    def _rows(self, mask):
        return np.flatnonzero(np.ones(self.num_envs, bool) if mask is None else mask)

    def reset_to_observations(self, obs, mask=None):
        for i in self._rows(mask):
            self.x[i], self.v[i] = obs[i, 0], 0.0
        return self.x[:, None].astype(np.float32)

    def reset_to_seeds(self, seeds, mask=None):
        for i in self._rows(mask):
            self.x[i], self.v[i] = 0.0, self.drift(int(seeds[i]))
        return self.x[:, None].astype(np.float32)

    def step(self, actions):
        self.x += actions[:, 0] + self.v
        done = (self.x > 3)[:, None]
        zeros = np.zeros(self.num_envs)
        return self.x[:, None].astype(np.float32), zeros, zeros, zeros, {"subtask_done": done}


def drift_demo(seed: int, start: float = 0.0, steps: int = 6) -> Episode:
    """Zero actions from x = start under the seed's drift, with its recorded completions."""
    x = start + HiddenDriftEnv.drift(seed) * np.arange(steps + 1)
    return Episode(observations=x[:, None].astype(np.float32),
                   actions=np.zeros((steps, 1), np.float32), rewards=np.zeros(steps, np.float32),
                   terminations=np.zeros(steps, bool), truncations=np.zeros(steps, bool),
                   extras={"subtask_done": (x[1:] > 3)[:, None]}, reset_seed=seed)


def test_recorded_reset_seeds_restart_demonstrations_exactly():
    demos = [drift_demo(1), drift_demo(2), replace(drift_demo(3), reset_seed=None),
             drift_demo(4, start=0.5)]  # the last one's seed does not give its first state
    policy = lambda obs, t, rows: np.zeros((rows.stop - rows.start, 1), np.float32)  # noqa: E731
    report = closed_loop.closed_loop_replay(demos, policy, env_factory=lambda n, s:
                                            HiddenDriftEnv(n))
    # Seeded demos 0 and 1 replay their drift; demo 2 has no seed and demo 3's seeded start
    # differs from its first observation: both restart from the observation, with no drift.
    assert report["exact_starts"] == 2
    assert report["recorded_completions"] == 4 and report["reference_recovers"] == 2
    assert report["demo_completions"] == 2 and report["reproduction_rate"] == 1.0
    unseeded = closed_loop.closed_loop_replay(
        [replace(d, reset_seed=None) for d in demos], policy,
        env_factory=lambda n, s: HiddenDriftEnv(n))
    assert unseeded["exact_starts"] == 0 and unseeded["reference_recovers"] == 0


def test_seeded_restarts_only_where_the_env_family_has_them():
    class Workers:  # a ParallelEnv's shape: `reset_to_seeds` plus the family's reset seeding
        def __init__(self, seeding):
            self.seeding = seeding

        def reset_to_seeds(self, seeds, mask=None):
            raise AssertionError("not called")

    assert closed_loop._has_seeded_reset(Workers(PerEnvSeeding()))
    assert not closed_loop._has_seeded_reset(Workers(StartObservationSeeding(lambda r, k: r)))
    assert closed_loop._has_seeded_reset(HiddenDriftEnv(1))
    assert not closed_loop._has_seeded_reset(closed_loop._default_env_factory(1, 5))


def test_reference_replays_the_executed_actions_where_the_labels_differ():
    # DART-style data: the recorded actions (labels) are zeros, the executed ones pushed x
    # past 3; the reference must replay what was executed to recover the recorded completion.
    x = np.arange(6, dtype=np.float32)
    executed = np.ones((5, 1), np.float32)
    demo = Episode(observations=x[:, None], actions=np.zeros((5, 1), np.float32),
                   rewards=np.zeros(5, np.float32), terminations=np.zeros(5, bool),
                   truncations=np.zeros(5, bool),
                   extras={"subtask_done": (x[1:] > 3)[:, None], "executed_actions": executed})
    policy = lambda obs, t, rows: np.zeros((rows.stop - rows.start, 1), np.float32)  # noqa: E731
    report = closed_loop.closed_loop_replay([demo], policy, env_factory=lambda n, s:
                                            HiddenDriftEnv(n))
    assert report["recorded_completions"] == 1 and report["reference_recovers"] == 1
    assert report["demo_completions"] == 1 and report["reproduced_completions"] == 0
    labels_only = {k: v for k, v in demo.extras.items() if k != "executed_actions"}
    plain = closed_loop.closed_loop_replay([replace(demo, extras=labels_only)], policy,
                                           env_factory=lambda n, s: HiddenDriftEnv(n))
    assert plain["reference_recovers"] == 0 and plain["demo_completions"] == 0
