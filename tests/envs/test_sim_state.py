"""Snapshot helpers shared by the MuJoCo families (`skilltree.envs.sim_state`)."""

from __future__ import annotations

import numpy as np
import pytest

from skilltree.envs.sim_state import generator_words, restore_generator_words


def test_generator_words_restore_the_same_draws():
    rng = np.random.default_rng(123)
    rng.integers(0, 2**16, dtype=np.uint16)  # leaves half of a 64-bit draw buffered
    words = generator_words(rng)
    assert words.dtype == np.uint64 and words.shape == (6,) and words[4] == 1
    want = rng.uniform(size=5), rng.integers(0, 2**16, 3, dtype=np.uint16)
    other = np.random.default_rng(0)
    restore_generator_words(other, words)
    got = other.uniform(size=5), other.integers(0, 2**16, 3, dtype=np.uint16)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    stacked = np.stack([words, words])  # as a batched env stacks its envs' snapshots
    restore_generator_words(other, stacked[1])
    np.testing.assert_array_equal(other.uniform(size=5), want[0])


def test_only_pcg64_states_and_six_words():
    with pytest.raises(ValueError, match="PCG64"):
        generator_words(np.random.Generator(np.random.MT19937(0)))
    with pytest.raises(ValueError, match="6 words"):
        restore_generator_words(np.random.default_rng(0), np.zeros(5, np.uint64))
