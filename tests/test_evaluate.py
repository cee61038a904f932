"""Out-of-order rates and the results table, on hand-built episodes."""

import numpy as np
import pytest

from skilltree.evaluate import (
    PolicyResult,
    depth_sweep_table,
    out_of_order_rates,
    results_table,
    smallest_within,
)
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


def test_an_unavailable_row_stays_in_the_table_with_its_reason() -> None:
    common = dict(acs_std=0.5, leaves=7, success={t: 1.0 for t in TASKS}, length_mean=12.0,
                  episodes=4)
    rows = [PolicyResult("SkillTree D", 2.0, **common),
            PolicyResult.not_available("SkillTree DC+D", "0 of 8 roll-outs completed more than 2")]
    lines = results_table(rows, TASKS, "t").splitlines()
    assert lines[5] == "| SkillTree DC+D | n/a (0 of 8 roll-outs completed more than 2) | - | - " \
                       "| - | - | - | - |"
    assert "over 4 episodes" in lines[-1]
    d = rows[1].to_dict()
    assert d["acs_mean"] is None and d["unavailable"].startswith("0 of 8")
    assert PolicyResult(**d) == rows[1]  # results.json round-trips
    assert "unavailable" not in rows[0].to_dict()  # only a row that has it


def test_smallest_within_on_hand_made_numbers() -> None:
    acs = {1: 1.0, 2: 2.5, 3: 3.3, 4: 3.5, 5: 3.2, 6: 3.6}
    # 95% of 3.5 = 3.325: depth 3 (3.30) misses it, depth 4 (3.50) is the first at or above.
    assert smallest_within(acs, 3.5) == 4
    assert smallest_within(acs, 3.4) == 3  # 95% of 3.4 = 3.23 <= 3.30
    assert smallest_within(acs, 3.5, tolerance=0.3) == 2  # 70% of 3.5 = 2.45
    assert smallest_within(acs, 4.0) is None  # 3.8 needed, none reach it
    assert smallest_within({1: None, 2: 3.0}, 3.0) == 2  # an n/a depth never counts
    assert smallest_within(acs, None) is None
    assert smallest_within({3: 1.0, 1: 1.0}, 1.0) == 1  # the smallest, whatever the order


def test_depth_sweep_table_names_the_smallest_tree_within_5_percent() -> None:
    rows = [{"depth": d, "leaves": 2 ** d, "acs_mean": a, "acs_std": 0.1, "fidelity": f,
             "unavailable": None} for d, a, f in ((1, 1.0, 0.4), (2, 3.4, 0.6), (3, 3.5, None))]
    text = depth_sweep_table(rows, "SkillTree", 3.5, smallest_within(
        {r["depth"]: r["acs_mean"] for r in rows}, 3.5))
    lines = text.splitlines()
    assert lines[0] == "| Depth | Leaves | ACS | Held-out fidelity |"
    assert lines[2:5] == ["| 1 | 2 | 1.00 ± 0.10 | 40.0% |", "| 2 | 4 | 3.40 ± 0.10 | 60.0% |",
                          "| 3 | 8 | 3.50 ± 0.10 | n/a |"]
    assert lines[-1] == ("Smallest tree within 5% of SkillTree's ACS (3.50, so at least 3.325): "
                         "depth 2 (4 leaves, ACS 3.40).")
    na = [{"depth": d, "unavailable": "too few passed"} for d in (1, 2)]
    assert depth_sweep_table(na, "SkillTree", 3.5, None) == "Every depth n/a: too few passed.\n"
