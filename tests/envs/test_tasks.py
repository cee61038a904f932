"""Ordered-subtask bookkeeping: events, in-order reward, out-of-order rule, termination."""

import numpy as np
import pytest

from skilltree.envs.tasks import OrderedTaskTracker, subtask_indices
from skilltree.errors import SkillTreeError

NAMES = ("a", "b", "c", "d")


def cond(*names: str, n: int = 1) -> np.ndarray:
    out = np.zeros((n, len(NAMES)), dtype=bool)
    for name in names:
        out[:, NAMES.index(name)] = True
    return out


def test_in_order_rewards_and_termination():
    tr = OrderedTaskTracker(NAMES, ("b", "a", "c"), num_envs=1)
    assert tr.update(cond("b"))[0].tolist() == [1.0]
    # b still holds: no second event, no reward; d is outside the task: recorded only.
    reward, events = tr.update(cond("b", "d"))
    assert reward.tolist() == [0.0] and events[0].tolist() == [False, False, False, True]
    assert not tr.all_done[0]
    # a and c in the same step, both in order.
    assert tr.update(cond("a", "c"))[0].tolist() == [2.0]
    assert tr.all_done[0] and tr.progress[0] == 3
    assert tr.completed_names(0) == ["b", "a", "c"] and tr.out_of_order_names(0) == []
    assert tr.subtask_done[0].tolist() == [True, True, True, True]


def test_out_of_order_is_never_rewarded():
    tr = OrderedTaskTracker(NAMES, ("a", "b", "c"), num_envs=1)
    assert tr.update(cond("b"))[0][0] == 0.0  # b before a
    assert tr.out_of_order_names(0) == ["b"]
    assert tr.update(cond("a"))[0][0] == 1.0  # a is next: rewarded
    # b's condition holding again is no new event, so the task is stuck at progress 1.
    assert tr.update(cond("b"))[0][0] == 0.0
    assert tr.update(cond("c"))[0][0] == 0.0  # c comes before its turn (b never done in order)
    assert tr.progress[0] == 1 and not tr.all_done[0]
    assert tr.out_of_order_names(0) == ["b", "c"]
    assert tr.completed_in_order[0].tolist() == [True, False, False, False]


def test_condition_that_stops_holding_keeps_its_event():
    tr = OrderedTaskTracker(NAMES, ("a", "b"), num_envs=1)
    tr.update(cond("a"))
    tr.update(cond())
    assert tr.subtask_done[0, 0] and tr.progress[0] == 1


def test_empty_task_never_rewards_or_terminates():
    tr = OrderedTaskTracker(NAMES, (), num_envs=2)
    reward, events = tr.update(cond("a", "b", "c", "d", n=2))
    assert reward.tolist() == [0.0, 0.0] and events.all()
    assert not tr.all_done.any() and tr.progress.tolist() == [0, 0]
    assert tr.out_of_order.sum() == 0


def test_batched_rows_are_independent_and_reset_by_mask():
    tr = OrderedTaskTracker(NAMES, ("a", "b"), num_envs=3)
    c = np.zeros((3, 4), dtype=bool)
    c[0, 0] = True  # env 0: a (in order)
    c[1, 1] = True  # env 1: b (out of order)
    reward, _ = tr.update(c)
    assert reward.tolist() == [1.0, 0.0, 0.0]
    state = tr.get_state()
    tr.reset(np.array([True, False, False]))
    assert tr.progress.tolist() == [0, 0, 0] and not tr.subtask_done[0].any()
    assert tr.out_of_order[1, 1]
    tr.set_state(state)
    assert tr.progress.tolist() == [1, 0, 0] and tr.subtask_done[0, 0]


def test_bad_task_names_are_user_errors():
    with pytest.raises(SkillTreeError, match="unknown subtask"):
        subtask_indices(NAMES, ("a", "kettle"))
    with pytest.raises(SkillTreeError, match="repeat"):
        subtask_indices(NAMES, ("a", "a"))
    assert subtask_indices(NAMES, ("d", "a")).tolist() == [3, 0]
    with pytest.raises(ValueError, match="shape"):
        OrderedTaskTracker(NAMES, ("a",), 2).update(np.zeros((1, 4), dtype=bool))
