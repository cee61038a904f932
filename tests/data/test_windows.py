"""WindowSampler and split_by_trajectory: shapes, real contiguous slices, uniform starts, seeds."""

from __future__ import annotations

import numpy as np
import pytest

from skilltree.data.episode import Episode
from skilltree.data.windows import WindowSampler, split_by_trajectory, window_at
from skilltree.errors import DatasetError


def labelled_episode(ep_id: int, length: int) -> Episode:
    """Observations (ep_id, t, t^2) and actions (ep_id, t): every value says where it came from."""
    t = np.arange(length + 1, dtype=np.float32)
    obs = np.stack([np.full_like(t, ep_id), t, t**2], axis=1)
    act = obs[:-1, :2].copy()
    zeros = np.zeros(length, dtype=np.float32)
    return Episode(obs, act, zeros, zeros.astype(bool), zeros.astype(bool), id=ep_id)


EPISODES = [labelled_episode(i, n) for i, n in enumerate([12, 30, 10, 25])]


def test_shapes_and_dtypes() -> None:
    sampler = WindowSampler(EPISODES, horizon=10, seed=0)
    obs, act = sampler.sample(7)
    assert obs.shape == (7, 11, 3) and act.shape == (7, 10, 2)
    assert obs.dtype == np.float32 and act.dtype == np.float32


def test_number_of_windows_is_sum_of_valid_starts() -> None:
    sampler = WindowSampler(EPISODES, horizon=10, seed=0)
    assert sampler.num_windows == (12 - 9) + (30 - 9) + (10 - 9) + (25 - 9)


def test_windows_are_contiguous_slices_of_one_episode() -> None:
    sampler = WindowSampler(EPISODES, horizon=10, seed=3)
    obs, act = sampler.sample(500)
    for o, a in zip(obs, act, strict=True):
        ep = int(o[0, 0])
        start = int(o[0, 1])
        source = EPISODES[ep]
        np.testing.assert_array_equal(o, source.observations[start : start + 11])
        np.testing.assert_array_equal(a, source.actions[start : start + 10])
        assert start + 10 <= source.length


def test_every_start_is_reachable_including_the_last() -> None:
    sampler = WindowSampler(EPISODES, horizon=10, seed=0)
    obs, _ = sampler.gather(np.arange(sampler.num_windows))
    pairs = {(int(o[0, 0]), int(o[0, 1])) for o in obs}
    expected = {(i, t) for i, ep in enumerate(EPISODES) for t in range(ep.length - 10 + 1)}
    assert pairs == expected
    # The last window of episode 2 (10 actions) ends on its final state s_T.
    assert (2, 0) in pairs
    last = obs[(sampler.start_episode_ == 1) & (sampler.start_time_ == 20)][0]
    assert last[-1, 1] == 30.0


def test_starts_are_uniform_over_windows_not_episodes() -> None:
    sampler = WindowSampler(EPISODES, horizon=10, seed=1)
    ids = sampler.sample_indices(200_000)
    counts = np.bincount(sampler.start_episode_[ids], minlength=4) / ids.size
    expected = np.array([3, 21, 1, 16]) / 41
    np.testing.assert_allclose(counts, expected, atol=0.006)


def test_same_seed_same_batches_and_state_resumes_the_stream() -> None:
    a, b = WindowSampler(EPISODES, 10, seed=5), WindowSampler(EPISODES, 10, seed=5)
    for _ in range(3):
        np.testing.assert_array_equal(a.sample(16)[0], b.sample(16)[0])
    other = WindowSampler(EPISODES, 10, seed=6)
    assert not np.array_equal(a.sample(16)[0], other.sample(16)[0])

    state = a.get_state()
    expected = [a.sample(8) for _ in range(2)]
    c = WindowSampler(EPISODES, 10, seed=123)
    c.set_state(state)
    for exp in expected:
        got = c.sample(8)
        np.testing.assert_array_equal(got[0], exp[0])
        np.testing.assert_array_equal(got[1], exp[1])


def test_short_episodes_are_skipped_with_a_warning() -> None:
    eps = [labelled_episode(0, 5), labelled_episode(1, 15), labelled_episode(2, 9)]
    with pytest.warns(UserWarning, match="skipped 2 of 3 episodes"):
        sampler = WindowSampler(eps, horizon=10)
    assert sampler.skipped_episodes_ == [0, 2]
    obs, _ = sampler.sample(50)
    assert set(obs[:, 0, 0].tolist()) == {1.0}
    with pytest.raises(DatasetError, match="no episode has at least horizon=10"):
        WindowSampler([labelled_episode(0, 3)], horizon=10)


def test_split_by_trajectory_is_disjoint_complete_and_seeded() -> None:
    eps = [labelled_episode(i, 12) for i in range(20)]
    train, val = split_by_trajectory(eps, 0.25, seed=0)
    assert len(val) == 5 and len(train) == 15
    train_ids, val_ids = {e.id for e in train}, {e.id for e in val}
    assert not train_ids & val_ids and train_ids | val_ids == set(range(20))
    again = split_by_trajectory(eps, 0.25, seed=0)
    assert [e.id for e in again[1]] == [e.id for e in val]
    assert [e.id for e in split_by_trajectory(eps, 0.25, seed=1)[1]] != [e.id for e in val]
    # Tiny datasets still get one episode on each side; 0 gives no validation.
    assert [len(p) for p in split_by_trajectory(eps[:2], 0.1, seed=0)] == [1, 1]
    assert len(split_by_trajectory(eps, 0.0, seed=0)[1]) == 0
    with pytest.raises(ValueError):
        split_by_trajectory(eps, 1.0, seed=0)


def test_a_longer_context_keeps_the_starts_and_repeats_the_episodes_last_step() -> None:
    short = WindowSampler(EPISODES, horizon=10, seed=5)
    long = WindowSampler(EPISODES, horizon=10, seed=5, steps=16)
    assert long.num_windows == short.num_windows  # the same starts t = 0 .. T - h
    ids = long.sample_indices(300)
    assert np.array_equal(ids, short.sample_indices(300))  # and the same draws
    obs, act = long.gather(ids)
    s_obs, s_act = short.gather(ids)
    assert obs.shape == (300, 17, 3) and act.shape == (300, 16, 2)
    assert np.array_equal(obs[:, :11], s_obs) and np.array_equal(act[:, :10], s_act)
    # episode 2 has 10 actions: its only window runs out after them, and the last state
    # (t = 10) and action (t = 9) repeat; (ep_id, t, t^2) say where each value came from
    only = int(np.flatnonzero(long.start_episode_ == 2)[0])
    o, a = long.gather(np.array([only]))
    assert o[0, :, 1].tolist() == [*range(11), *[10] * 6]
    assert a[0, :, 1].tolist() == [*range(10), *[9] * 6]
    assert (o[0, :, 0] == 2).all() and (a[0, :, 0] == 2).all()
    for row in (0, 5, 15):
        w_obs, w_act = window_at(EPISODES[2], 0, 16)
        assert np.array_equal(w_obs[row], o[0, row]) and np.array_equal(w_act[row], a[0, row])


def test_window_at_clamps_to_the_episode_and_a_short_context_is_refused() -> None:
    obs, act = window_at(EPISODES[0], 8, 6)  # 12 actions: t = 8 .. 13, clamped at 11 / 12
    assert obs[:, 1].tolist() == [8, 9, 10, 11, 12, 12, 12]
    assert act[:, 1].tolist() == [8, 9, 10, 11, 11, 11]
    with pytest.raises(ValueError, match="steps must be >= horizon=10"):
        WindowSampler(EPISODES, horizon=10, steps=5)
