"""Replay buffer: ring order, seeded sampling, safetensors round trip, shape errors."""

from __future__ import annotations

import numpy as np
import pytest

from skilltree.checkpoint import Checkpoint, CheckpointStore
from skilltree.errors import ArtifactError
from skilltree.rl.replay import ReplayBuffer


def _add(buf: ReplayBuffer, start: int, n: int) -> None:
    ids = np.arange(start, start + n)
    buf.add(obs=np.stack([ids, -ids], 1).astype(np.float32), skill=ids % 3,
            reward=ids.astype(np.float32) / 10, next_obs=np.stack([ids + 1, -ids], 1),
            terminated=ids % 2 == 0, truncated=ids % 5 == 0, n_steps=np.full(n, 10))


def test_ring_buffer_keeps_the_newest_in_order() -> None:
    buf = ReplayBuffer(capacity=5, obs_dim=2, seed=0)
    _add(buf, 0, 3)
    assert len(buf) == 3 and buf.contents().obs[:, 0].tolist() == [0, 1, 2]
    _add(buf, 3, 4)  # wraps: 7 added, capacity 5
    c = buf.contents()
    assert len(buf) == 5
    assert c.obs[:, 0].tolist() == [2, 3, 4, 5, 6]
    assert c.skill.tolist() == [2, 0, 1, 2, 0]
    assert c.terminated.tolist() == [True, False, True, False, True]
    assert c.truncated.tolist() == [False, False, False, True, False]
    np.testing.assert_array_equal(c.next_obs[:, 0], c.obs[:, 0] + 1)


def test_sampling_is_seeded_and_uniform_over_filled_rows() -> None:
    a, b = ReplayBuffer(100, 2, seed=3), ReplayBuffer(100, 2, seed=3)
    _add(a, 0, 10)
    _add(b, 0, 10)
    sa, sb = a.sample(64), b.sample(64)
    np.testing.assert_array_equal(sa.obs, sb.obs)
    assert set(sa.obs[:, 0].astype(int)) <= set(range(10))  # never an empty row
    counts = np.bincount(a.sample(20_000).obs[:, 0].astype(int), minlength=10)
    assert counts.min() > 1_700 and counts.max() < 2_300
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(4, 2).sample(1)


def test_save_load_round_trip_continues_identically(tmp_path) -> None:
    buf = ReplayBuffer(8, 2, seed=1)
    _add(buf, 0, 6)
    _add(buf, 6, 5)  # wrapped: pos != size
    buf.sample(5)
    store = CheckpointStore(tmp_path)
    ckpt = Checkpoint(step=1)
    buf.put(ckpt)
    store.save(ckpt)
    other = ReplayBuffer.restore(store.load())
    assert (other.capacity, other.pos, other.size) == (buf.capacity, buf.pos, buf.size)
    for x, y in zip(buf.contents(), other.contents(), strict=True):
        np.testing.assert_array_equal(x, y)
        assert x.dtype == y.dtype
    for x, y in zip(buf.sample(7), other.sample(7), strict=True):
        np.testing.assert_array_equal(x, y)
    _add(buf, 20, 2)
    _add(other, 20, 2)
    np.testing.assert_array_equal(buf.contents().obs, other.contents().obs)
    short = store.load()
    short.arrays["replay.obs"] = short.arrays["replay.obs"][:-1]
    with pytest.raises(ArtifactError, match="'obs' missing or not 8 rows long"):
        ReplayBuffer.restore(short)


def test_add_rejects_bad_shapes_and_oversized_batches() -> None:
    buf = ReplayBuffer(8, 2)
    with pytest.raises(ValueError, match="capacity"):
        _add(buf, 0, 9)
    with pytest.raises(ValueError, match="obs has shape"):
        buf.add(np.zeros((2, 3)), np.zeros(2), np.zeros(2), np.zeros((2, 2)), np.zeros(2),
                np.zeros(2), np.zeros(2))
