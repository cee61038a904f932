"""Small fakes for Stage 2 tests: a skill model, a counting env and a two-skill bandit env.

They implement the same protocols as the real `SkillModel` and `BatchedMiniKitchen`, so the
collector and the trainer are tested before (and independently of) those modules.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch
from torch import nn

from skilltree.models.soft_tree import SoftDecisionTree


class FakeSkillModel(nn.Module):
    """codebook (K, Dz), prior tree over normalised obs, affine normalisation, a decoder.

    ``decoder="identity"`` acts with z itself (so a skill IS an action); ``"linear"`` is a
    parameterised decoder, used to check that Stage 2 never changes it.
    """

    def __init__(self, obs_dim: int, num_skills: int, code_dim: int, depth: int = 2,
                 horizon: int = 1, decoder: str = "identity", seed: int = 0,
                 codebook: torch.Tensor | None = None):
        super().__init__()
        torch.manual_seed(seed)
        self.horizon = horizon
        if codebook is None:
            codebook = torch.randn(num_skills, code_dim)
        self.codebook = nn.Parameter(codebook.clone().float())
        self.prior = SoftDecisionTree(obs_dim, num_skills, depth=depth)
        self.register_buffer("obs_mean", 0.1 * torch.randn(obs_dim))
        self.register_buffer("obs_std", 1.0 + 0.1 * torch.rand(obs_dim))
        self.decoder_kind = decoder
        self.decoder = nn.Linear(obs_dim + code_dim, code_dim)

    def normalize_obs(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_mean) / self.obs_std

    def decode(self, obs_raw: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        if self.decoder_kind == "identity":
            return z
        return torch.tanh(self.decoder(torch.cat([self.normalize_obs(obs_raw), z], -1)))


class CounterEnv:
    """obs = (elapsed, resets of this env); +1 reward per step, even after the env ended.

    Env i terminates when elapsed reaches ``term_at[i]`` (0 = never) and truncates at
    ``max_steps``. Records every action batch so tests can count decoder calls.
    """

    subtasks = ("a", "b")

    def __init__(self, num_envs: int, term_at: list[int] | None = None, max_steps: int = 10):
        self.num_envs = num_envs
        self.obs_dim, self.act_dim = 2, 2
        self.term_at = np.array(term_at if term_at is not None else [0] * num_envs)
        self.max_steps = max_steps
        self.elapsed = np.zeros(num_envs, dtype=np.int64)
        self.resets = np.zeros(num_envs, dtype=np.int64)
        self.actions: list[np.ndarray] = []
        self.reset_calls: list[tuple[int | None, np.ndarray | None]] = []

    def _obs(self) -> np.ndarray:
        return np.stack([self.elapsed, self.resets], 1).astype(np.float32)

    def reset(self, seed: int | None = None, mask: np.ndarray | None = None) -> np.ndarray:
        self.reset_calls.append((seed, None if mask is None else mask.copy()))
        mask = np.ones(self.num_envs, bool) if mask is None else mask
        self.elapsed[mask] = 0
        self.resets[mask] += 1
        return self._obs()

    def step(self, actions: np.ndarray):
        assert actions.shape == (self.num_envs, self.act_dim)
        self.actions.append(actions.copy())
        self.elapsed += 1
        terminated = (self.term_at > 0) & (self.elapsed == self.term_at)
        truncated = self.elapsed == self.max_steps
        info = {"num_completed": self.elapsed // 3,
                "subtask_done": np.stack([self.elapsed >= 3, self.elapsed >= 6], 1)}
        return self._obs(), np.ones(self.num_envs, np.float32), terminated, truncated, info

    def get_state(self) -> dict[str, Any]:
        return {"elapsed": self.elapsed.copy(), "resets": self.resets.copy()}

    def set_state(self, state: dict[str, Any]) -> None:
        self.elapsed = np.array(state["elapsed"])
        self.resets = np.array(state["resets"])


class TwoSkillEnv:
    """A contextual bandit in episodes: the right skill depends on the sign of one feature.

    obs = (f, noise, t / T) with f in {-1, +1} and noise ~ N(0, 1) redrawn every step. The
    action is 2-D; reward 1 when (a0 > a1) == (f > 0). With the one-hot codebook and the identity
    decoder, skill 0 is right iff f > 0. Episodes truncate after T steps; ``num_completed`` counts
    rewarded steps, so the optimal ACS is T and a uniform policy gets T / 2.
    """

    subtasks = ("first_step_right",)

    def __init__(self, num_envs: int, seed: int = 0, horizon_steps: int = 8):
        self.num_envs, self.T = num_envs, horizon_steps
        self.rng = np.random.default_rng(seed)
        self.f = np.ones(num_envs)
        self.noise = np.zeros(num_envs)
        self.t = np.zeros(num_envs, dtype=np.int64)
        self.score = np.zeros(num_envs, dtype=np.int64)
        self.first = np.zeros(num_envs, dtype=bool)

    def _draw(self, mask: np.ndarray) -> None:
        n = int(mask.sum())
        self.f[mask] = self.rng.choice([-1.0, 1.0], size=n)
        self.noise[mask] = self.rng.normal(size=n)

    def _obs(self) -> np.ndarray:
        return np.stack([self.f, self.noise, self.t / self.T], 1).astype(np.float32)

    def reset(self, seed: int | None = None, mask: np.ndarray | None = None) -> np.ndarray:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        mask = np.ones(self.num_envs, bool) if mask is None else mask
        self.t[mask] = 0
        self.score[mask] = 0
        self.first[mask] = False
        self._draw(mask)
        return self._obs()

    def step(self, actions: np.ndarray):
        right = (actions[:, 0] > actions[:, 1]) == (self.f > 0)
        self.first |= (self.t == 0) & right
        self.score += right
        self.t += 1
        self._draw(np.ones(self.num_envs, bool))
        truncated = self.t >= self.T
        info = {"num_completed": self.score.copy(), "subtask_done": self.first[:, None].copy()}
        return (self._obs(), right.astype(np.float32), np.zeros(self.num_envs, bool), truncated,
                info)

    def get_state(self) -> dict[str, Any]:
        return {"f": self.f.copy(), "noise": self.noise.copy(), "t": self.t.copy(),
                "score": self.score.copy(), "first": self.first.copy(),
                "rng": self.rng.bit_generator.state}

    def set_state(self, state: dict[str, Any]) -> None:
        for key in ("f", "noise", "t", "score", "first"):
            setattr(self, key, np.array(state[key]))
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = state["rng"]


@pytest.fixture
def fake_skill_model():
    return FakeSkillModel


@pytest.fixture
def counter_env():
    return CounterEnv


@pytest.fixture
def two_skill_env():
    return TwoSkillEnv


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Small networks on a shared 2-core machine: threads only add contention."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
