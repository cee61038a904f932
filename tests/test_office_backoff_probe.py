"""`benchmarks/office_backoff_probe.py`: cube offsets and commands of cube-labelled steps, split at
the subtask's completion."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ogbench")

from skilltree.data.episode import Episode  # noqa: E402
from skilltree.subtasks import CUBE_SUBTASKS  # noqa: E402
from tests.benchmark_scripts import load_benchmark  # noqa: E402

probe = load_benchmark("office_backoff_probe")


def test_offsets_take_the_labelled_cube_and_split_at_its_completion():
    s = CUBE_SUBTASKS.index("put cube B in container B")
    t, obs_dim = 4, 18 + 3 * 7
    obs = np.zeros((t + 1, obs_dim), np.float32)
    obs[:, probe.EFFECTOR] = [0.1, 0.2, 0.3, 0.4, 0.5]  # effector x
    obs[:, 18 + 7 + 0] = 1.0  # cube B's x (cube A's stays 0)
    done = np.zeros((t, len(CUBE_SUBTASKS)), bool)
    done[2:, s] = True  # completed after step 2
    ep = Episode(observations=obs, actions=np.full((t, 5), 2.0, np.float32),
                 rewards=np.zeros(t, np.float32), terminations=np.zeros(t, bool),
                 truncations=np.arange(t) == t - 1, subtasks=np.array([-1, s, s, s]),
                 extras={"subtask_done": done})
    off, act, before = probe.offsets([ep])
    np.testing.assert_allclose(off[:, 0], [0.8, 0.7, 0.6])  # steps 1-3, cube B minus effector
    assert act.max() == 1.0  # clipped to the executed range
    assert before.tolist() == [True, True, False]


def test_line_fit_recovers_a_slope_and_its_residual():
    x = np.linspace(-0.05, 0.05, 11)
    fit = probe.line_fit(x, 11.0 * x + 0.01)
    assert fit["slope"] == pytest.approx(11.0) and fit["intercept"] == pytest.approx(0.01)
    assert fit["residual_std"] == pytest.approx(0.0, abs=1e-9) and fit["steps"] == 11
