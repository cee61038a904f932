"""Out-of-order rates and the results table, on hand-built episodes."""

import numpy as np
import pytest

from skilltree.evaluate import PolicyResult, out_of_order_rates, results_table
from skilltree.rl.rollout import EpisodeStats

SUBTASKS = ("a", "b", "c", "d", "e")
TASKS = ("b", "c", "d")


def _episode(completed: int, events: str) -> EpisodeStats:
    done = np.array([s in events for s in SUBTASKS])
    return EpisodeStats(completed, 10, float(completed), completed == len(TASKS), done)


def test_out_of_order_rates_by_hand() -> None:
    episodes = [
        _episode(3, "bcd"),  # the whole task in order
        _episode(1, "bd"),  # b, then d before c: d spent, c never done
        _episode(0, "ce"),  # c before b (e is outside the task)
        _episode(2, "bcd"),  # b, c in order, and d's event without it counting: before c
    ]
    rates = out_of_order_rates(episodes, TASKS, SUBTASKS)
    assert rates == pytest.approx({"b": 0.0, "c": 0.25, "d": 0.5})


def test_out_of_order_needs_subtask_names() -> None:
    eps = [_episode(1, "b")]
    assert out_of_order_rates(eps, TASKS, None) == {}
    assert out_of_order_rates(eps, TASKS, SUBTASKS[:3]) == {}  # width mismatch
    assert out_of_order_rates(eps, ("b", "z"), SUBTASKS) == {}  # unknown task name


def test_results_table_lists_only_nonzero_out_of_order() -> None:
    common = dict(acs_std=0.0, leaves=4, success={t: 0.0 for t in TASKS}, length_mean=10.0,
                  episodes=4)
    rows = [PolicyResult("Early", 1.0, out_of_order={"b": 0.0, "c": 0.25, "d": 0.5}, **common),
            PolicyResult("Clean", 1.0, out_of_order={"b": 0.0, "c": 0.0, "d": 0.0}, **common)]
    lines = results_table(rows, TASKS, "t").splitlines()
    assert lines[2].endswith("| Ep. length | Out of order |")
    assert lines[4].endswith("| 10 | c 0.25, d 0.50 |")
    assert lines[5].endswith("| 10 | - |")
