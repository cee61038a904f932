"""In-memory episode validation: every defect is refused with its one-line message."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from skilltree.data.episode import Episode
from skilltree.data.validate import (
    check_finite,
    check_space_shape,
    dataset_error,
    flat_dim,
    one_line,
    validate_episode,
    validate_episodes,
)
from skilltree.errors import DatasetError

OBS_SPACE = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
ACT_SPACE = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)


def episode(t: int = 5, **changes) -> Episode:
    rng = np.random.default_rng(t)
    base = Episode(
        observations=rng.standard_normal((t + 1, 3)).astype(np.float32),
        actions=rng.uniform(-2, 2, (t, 1)).astype(np.float32),
        rewards=np.zeros(t, np.float32),
        terminations=np.zeros(t, bool),
        truncations=np.arange(t) == t - 1,
        subtasks=np.array([0, 0, 1, -1, 2][:t] + [0] * max(0, t - 5)),
        extras={"phase": np.arange(t)},
    )
    return dataclasses.replace(base, **changes)


def refusal(ep: Episode, **kwargs) -> str:
    with pytest.raises(DatasetError) as e:
        validate_episode(ep, source="mem", index=4, **kwargs)
    return str(e.value)


def test_valid_episode_passes_with_spaces_and_labels() -> None:
    validate_episode(episode(), observation_space=OBS_SPACE, action_space=ACT_SPACE,
                     num_subtasks=3)
    validate_episodes([episode(3), episode(7)], observation_space=OBS_SPACE,
                      action_space=ACT_SPACE)


def with_value(field: str, index: tuple, value: float) -> Episode:
    ep = episode()
    array = getattr(ep, field).copy()
    array[index] = value
    return dataclasses.replace(ep, **{field: array})


@pytest.mark.parametrize(
    ("field", "index", "value", "problem"),
    [
        ("observations", (4, 1), np.nan, "contains NaN at step 4"),
        ("observations", (0, 2), np.inf, "contains inf at step 0"),
        ("actions", (2, 0), -np.inf, "contains inf at step 2"),
        ("rewards", (3,), np.nan, "contains NaN at step 3"),
    ],
)
def test_non_finite_values(field: str, index: tuple, value: float, problem: str) -> None:
    assert refusal(with_value(field, index, value)) == f"mem: episode 4: field '{field}': {problem}"


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"actions": np.zeros((0, 1), np.float32), "observations": np.zeros((1, 3), np.float32),
          "rewards": np.zeros(0), "terminations": np.zeros(0, bool),
          "truncations": np.zeros(0, bool), "subtasks": None, "extras": {}},
         "field 'actions': empty episode (0 actions)"),
        ({"observations": np.zeros((5, 3), np.float32)},
         "field 'observations': 5 steps, expected 6 (one more than the 5 actions)"),
        ({"observations": np.zeros((7, 3), np.float32)},
         "field 'observations': 7 steps, expected 6 (one more than the 5 actions)"),
        ({"observations": np.zeros(6, np.float32)},
         "field 'observations': shape (6,), expected 2-D (steps, features)"),
        ({"actions": np.zeros(5, np.float32)},
         "field 'actions': shape (5,), expected 2-D (steps, features)"),
        ({"rewards": np.zeros(4, np.float32)},
         "field 'rewards': length 4, expected 5 (one per action)"),
        ({"rewards": np.zeros((5, 1), np.float32)}, "field 'rewards': shape (5, 1), expected 1-D"),
        ({"terminations": np.zeros(6, bool)},
         "field 'terminations': length 6, expected 5 (one per action)"),
        ({"truncations": np.zeros(1, bool)},
         "field 'truncations': length 1, expected 5 (one per action)"),
        ({"subtasks": np.zeros(4, np.int64)},
         "field 'subtasks': length 4, expected 5 (one per action)"),
        ({"extras": {"phase": np.zeros(6)}},
         "field 'extras/phase': length 6, expected 5 (one per action)"),
        ({"subtasks": np.array([0, 1, -2, 0, 0])}, "field 'subtasks': label -2 below -1"),
        ({"subtasks": np.array([0.0, 1, 1, 0, 0])},
         "field 'subtasks': dtype float64, expected integer"),
    ],
)
def test_structural_defects(changes: dict, message: str) -> None:
    assert refusal(episode(**changes)) == f"mem: episode 4: {message}"


def test_shapes_against_spaces_and_label_range() -> None:
    box4 = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    assert refusal(episode(), observation_space=box4) == (
        "mem: episode 4: field 'observations': 3 features per step, expected 4 from the space")
    assert "field 'actions': 1 features per step, expected 2" in refusal(
        episode(), action_space=gym.spaces.Box(-1, 1, (2,), np.float32))
    # a Dict space describes the flattened vector: 2 + 1 = 3 features, so this passes
    goal = gym.spaces.Dict({"a": gym.spaces.Box(0, 1, (2,)), "b": gym.spaces.Box(0, 1, (1,))})
    validate_episode(episode(), observation_space=goal)
    assert refusal(episode(), num_subtasks=2) == (
        "mem: episode 4: field 'subtasks': label 2 out of range for 2 subtask names")


def test_validate_episodes_numbers_by_position_and_refuses_empty() -> None:
    eps = [episode(3), episode(4), with_value("actions", (1, 0), np.nan)]
    with pytest.raises(DatasetError, match=r"^x: episode 2: field 'actions': contains NaN at "
                       r"step 1$"):
        validate_episodes(eps, source="x")
    with pytest.raises(DatasetError, match=r"^x: no episodes$"):
        validate_episodes([], source="x")


def test_check_finite_reports_the_first_bad_step_and_ignores_integers() -> None:
    a = np.zeros((6, 2))
    a[4, 0] = np.nan
    a[2, 1] = -np.inf
    with pytest.raises(DatasetError, match=r"^f: episode 1: field 'q': contains inf at step 2$"):
        check_finite(a, source="f", episode=1, field="q")
    check_finite(np.array([1, 2, 3]), source="f", episode=0, field="q")
    check_finite(np.zeros((0, 3)), source="f", episode=0, field="q")


def test_check_space_shape_on_nested_dicts() -> None:
    goal = gym.spaces.Dict({"kettle": gym.spaces.Box(0, 1, (2,)), "light": gym.spaces.Box(0, 1,
                                                                                         (1,))})
    space = gym.spaces.Dict({"observation": gym.spaces.Box(0, 1, (4,)), "goal": goal})
    good = {"observation": np.zeros((3, 4)), "goal": {"kettle": np.zeros((3, 2)),
                                                      "light": np.zeros((3, 1))}}
    check_space_shape(good, space, source="f", episode=0, field="observations")
    bad = {"observation": np.zeros((3, 4)), "goal": {"kettle": np.zeros((3, 2))}}
    with pytest.raises(DatasetError, match=r"^f: episode 0: field 'observations/goal/light': "
                       r"missing$"):
        check_space_shape(bad, space, source="f", episode=0, field="observations")
    with pytest.raises(DatasetError, match=r"field 'observations': is a single array but the "
                       r"space is a Dict"):
        check_space_shape(np.zeros((3, 7)), space, source="f", episode=0, field="observations")
    with pytest.raises(DatasetError, match=r"step shape \(2, 2\), expected \(4,\)"):
        check_space_shape(np.zeros((3, 2, 2)), space["observation"], source="f", episode=0,
                          field="o")
    assert flat_dim(space) == 4 + 2 + 1
    assert flat_dim(gym.spaces.Box(0, 1, (2, 3))) == 6


def test_messages_are_one_line() -> None:
    err = dataset_error("file.h5", 3, "actions", "unreadable (line one\n  line two)")
    assert str(err) == "file.h5: episode 3: field 'actions': unreadable (line one line two)"
    assert str(dataset_error("meta.json", problem="not valid JSON")) == "meta.json: not valid JSON"
    assert one_line("a\n\tb  c") == "a b c"
