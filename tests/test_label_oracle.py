"""`benchmarks/label_oracle.py`'s labels timed by the policy's own completions: a
demonstration's completed subtasks in turn (`progress`), or its own labels on its clock held at
each completion event until the policy's env reports that subtask done (`synced`)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from skilltree.baselines.spirl import ObsNormalizer
from skilltree.data.episode import Episode
from tests.benchmark_scripts import load_benchmark

label_oracle = load_benchmark("label_oracle")

S = 3  # subtasks; the one-hot's last column is idle


def demo(labels: list[int], events: dict[int, int]) -> Episode:
    """An episode pursuing `labels` step by step, subtask j's completion event after step
    events[j] (cumulative, as the play env records it)."""
    t = len(labels)
    done = np.zeros((t, S), dtype=bool)
    for j, step in events.items():
        done[step:, j] = True
    return Episode(observations=np.zeros((t + 1, 2), np.float32),
                   actions=np.zeros((t, 1), np.float32), rewards=np.zeros(t, np.float32),
                   terminations=np.zeros(t, bool), truncations=np.arange(t) == t - 1,
                   subtasks=np.asarray(labels), extras={"subtask_done": done})


def test_completed_pursuits_drop_idle_failed_attempts_and_completions_outside_their_run():
    # subtask 2 tried and failed, idle, subtask 0 done at the end of its run, subtask 1 done
    # one step after its run ended (the label switched as the event came).
    ep = demo([2, 2, -1, 0, 0, 0, 1, 1, -1], events={0: 5, 1: 8})
    assert label_oracle.completed_pursuits(ep) == [0, 1]
    # done by accident while pursuing another subtask: not a pursuit of its own
    assert label_oracle.completed_pursuits(demo([0, 0, 0, 1, 1], events={2: 1, 1: 4})) == [1]


class ScriptedEnv:
    """Reports subtask j done from the step given in `when[row][j]` on (the policy's own pace)."""

    def __init__(self, when: list[dict[int, int]]) -> None:
        self.when, self.t = when, 0
        self.extra_attribute = "passed through"

    def step(self, actions):
        done = np.array([[row.get(j, 10**9) <= self.t for j in range(S)] for row in self.when])
        self.t += 1
        return None, None, None, None, {"subtask_done": done}


def told(labels, env, steps: int, rows: slice) -> list[int]:
    """The label index told at each step (S = idle), stepping `env` after each."""
    out = []
    for t in range(steps):
        one_hot = labels.label(t, rows)
        assert one_hot.sum(1).tolist() == [1.0] * (rows.stop - rows.start)
        out.append(one_hot.argmax(1).tolist())
        env.step(None)
    return out


def test_progress_labels_follow_the_policys_completions_not_the_demonstrations_clock():
    demos = [demo([0, 0, 1, 1], events={0: 1, 1: 3}), demo([1, 1, 2, 2], events={1: 1, 2: 3})]
    labels = label_oracle.EventLabels(demos, S, "progress")
    # The policy is slower than demo 0 (subtask 0 done only after step 3) and does demo 1's
    # second subtask first, by accident, then its first.
    env = labels.wrap(ScriptedEnv([{0: 3, 1: 5}, {2: 0, 1: 2}]))
    assert env.extra_attribute == "passed through"
    got = told(labels, env, 7, slice(0, 2))
    assert [g[0] for g in got] == [0, 0, 0, 0, 1, 1, S]  # 0 until done after step 3, then 1
    assert [g[1] for g in got] == [1, 1, 1, S, S, S, S]  # 2 already done when 1 is
    # A new batch starts each row's order again.
    env = labels.wrap(ScriptedEnv([{}]))
    assert told(labels, env, 2, slice(1, 2)) == [[1], [1]]


def test_synced_labels_hold_the_demonstrations_clock_until_the_policy_completes_its_subtask():
    # idle 1 step, subtask 0 (event after step 2, then 1 more step of it), idle 2, subtask 1
    # (event after step 7), idle.
    ep = demo([-1, 0, 0, 0, -1, -1, 1, 1, -1], events={0: 2, 1: 7})
    labels = label_oracle.EventLabels([ep], S, "synced")
    # Slow on both: subtask 0 done after step 4 (the demonstration: 2), subtask 1 after step 9.
    env = labels.wrap(ScriptedEnv([{0: 4, 1: 9}]))
    got = [g[0] for g in told(labels, env, 11, slice(0, 1))]
    i = S  # idle
    # clock 0 1 2 | held at 2 (t = 3, 4) | 3 4 5 6 7 | held at 7 (t = 9) | past 7: 8 (idle)
    assert got == [i, 0, 0, 0, 0, 0, i, i, 1, 1, i]
    # Fast on both: subtask 0 done after step 1, so the clock jumps from 2 to 3 (the rest of the
    # pursuit, then idle); subtask 1 done after step 5, the step it was first told: to 8.
    env = labels.wrap(ScriptedEnv([{0: 1, 1: 5}]))
    got = [g[0] for g in told(labels, env, 8, slice(0, 1))]
    assert got == [i, 0, 0, i, i, 1, i, i]


def test_previous_action_input_is_the_executed_action_one_step_before():
    ep = demo([0, 0, 1], events={})
    ep.observations[:] = np.arange(8, dtype=np.float32).reshape(4, 2)
    ep.actions[:, 0] = [5.0, 6.0, 7.0]
    np.testing.assert_array_equal(label_oracle.with_previous_action(ep),
                                  [[0, 1, 0], [2, 3, 5], [4, 5, 6]])
    # With DART-style labels the input is what was executed, not the clean label.
    ep.extras["executed_actions"] = np.array([[-5.0], [-6.0], [-7.0]], np.float32)
    np.testing.assert_array_equal(label_oracle.with_previous_action(ep)[:, 2], [0, -5, -6])
    obs, act, lab = label_oracle.steps_of([ep, ep], S, previous_action=True)
    assert obs.shape == (6, 3) and act.shape == (6, 1) and lab.shape == (6, S + 1)


def test_office_target_features_pick_the_labelled_cube_and_its_target():
    pytest.importorskip("ogbench")
    from skilltree.envs.manipspace import ROBOT_FEATURES
    from skilltree.subtasks import CUBE_SUBTASKS

    obs = np.zeros((3, len(ROBOT_FEATURES) + 21), np.float32)
    eff = ROBOT_FEATURES.index("effector_x")
    obs[:, eff:eff + 3] = [0.1, 0.2, 0.3]
    obs[:, ROBOT_FEATURES.index("effector_yaw_cos")] = 1.0  # gripper yaw 0
    a, b = len(ROBOT_FEATURES), len(ROBOT_FEATURES) + 7
    obs[:, a:a + 7] = [0.3, -0.1, 0.02, 1.0, 0.0, 0.0, 0.0]  # cube A, yaw 0
    half = np.radians(120) / 2  # cube B at yaw 120 deg: 30 deg past a quarter turn
    obs[:, b:b + 7] = [0.4, 0.0, 0.02, np.cos(half), 0.0, 0.0, np.sin(half)]
    labels = np.array([CUBE_SUBTASKS.index("put cube B in container C"),
                       CUBE_SUBTASKS.index("stack cube B on cube A"), -1])
    f = label_oracle.office_target_features(obs, labels)
    np.testing.assert_allclose(f[0, :3], [0.3, -0.2, -0.28], atol=1e-6)  # cube B - effector
    np.testing.assert_allclose(f[0, 3:6], [np.cos(np.radians(480)), np.sin(np.radians(480)),
                                           np.radians(30)], atol=1e-5)
    np.testing.assert_allclose(f[0, 6:9], [0.43, -0.05, -0.28], atol=1e-6)  # container C
    np.testing.assert_allclose(f[0, 9:], [0.13, 0.15, 0.0], atol=1e-6)
    np.testing.assert_allclose(f[1, 6:9], [0.2, -0.3, -0.24], atol=1e-6)  # on top of cube A
    assert not f[2].any()  # idle


def test_label_index_inverts_the_one_hot():
    labels = np.array([2, -1, 0, 1])
    np.testing.assert_array_equal(label_oracle.label_index(label_oracle.label_one_hot(labels, S)),
                                  labels)


def test_gated_policy_reads_only_its_labels_first_layer():
    torch.manual_seed(0)
    obs = np.random.default_rng(0).normal(size=(8, 5)).astype(np.float32)
    policy = label_oracle.BCPolicy(ObsNormalizer(5).fit(obs), 3, 2, hidden=16, layers=2,
                                   gated=True)
    labels = torch.from_numpy(label_oracle.label_one_hot(np.array([0, 1] * 4), 2))
    before = policy(obs, labels).detach()
    with torch.no_grad():
        policy.first_w[2] += 1.0  # the idle label's weights: no row here uses them
        policy.first_b[2] += 1.0
    torch.testing.assert_close(policy(obs, labels), before)
    with torch.no_grad():
        policy.first_w[1] += 1.0
    after = policy(obs, labels).detach()
    torch.testing.assert_close(after[0::2], before[0::2])  # label 0's rows unchanged
    assert not torch.allclose(after[1::2], before[1::2])


def test_bilinear_policy_adds_the_labels_own_linear_map_of_the_observation() -> None:
    torch.manual_seed(0)
    policy = label_oracle.BCPolicy(ObsNormalizer(2), extra_dim=3, act_dim=1, hidden=4, layers=2,
                                   bilinear=True)
    obs, label = torch.tensor([[1.0, -2.0]]), torch.tensor([[0.0, 1.0, 0.0]])
    plain = torch.tanh(policy.net(policy.first(torch.cat([obs, label], -1))))
    torch.testing.assert_close(policy(obs, label), plain)  # zero-initialised: concatenation
    with torch.no_grad():
        policy.first_w[1, 0, 2] = 1.0  # label 1 x obs dim 0 -> hidden unit 2
        policy.first_w[1, 1, 0] = 0.5  # label 1 x obs dim 1 -> hidden unit 0
        policy.first_w[0, 0, 1] = 9.0  # another label's map: not read
    hand = policy.first(torch.cat([obs, label], -1)) + torch.tensor([[0.5 * -2.0, 0.0, 1.0, 0.0]])
    torch.testing.assert_close(policy(obs, label), torch.tanh(policy.net(hand)))
