"""The window encoders of Stage 1 and the dataset statistics they read.

A skill model's encoder maps a window of steps cat(s_t, a_t) to z_e in R^D: `MLPEncoder` flattens
the window (a fixed length), `LSTMEncoder` runs the authors' LSTM over it (any length). The
actions it reads are clipped to the executed range and, with `action_norm='std'`, standardised
with the dataset's statistics, held as buffers on the model so they travel with its weights;
SkillTree's and SPiRL's skill models share all of it.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


def make_encoder(kind: str, step_dim: int, window: int, hidden: int, out_dim: int) -> nn.Module:
    """The encoder named `kind` ('mlp' or 'lstm') over windows of `window` steps."""
    if kind == "lstm":
        return LSTMEncoder(step_dim, hidden, out_dim)
    if kind == "mlp":
        return MLPEncoder(step_dim, window, hidden, out_dim)
    raise ValueError(f"encoder must be 'lstm' or 'mlp', got {kind!r}")


def dataset_moments(x: np.ndarray | torch.Tensor, dim: int, eps: float,
                    what: str = "values") -> tuple[torch.Tensor, torch.Tensor]:
    """Per-feature float32 mean and std of (N, dim) data, computed in float64; a std below `eps`
    becomes 1, so a near-constant feature is only centred."""
    x = torch.as_tensor(np.asarray(x), dtype=torch.float64)
    if x.dim() != 2 or x.shape[1] != dim:
        raise ValueError(f"expected (N, {dim}) {what}, got {tuple(x.shape)}")
    mean, std = x.mean(0), x.std(0, unbiased=False)
    std = torch.where(std < eps, torch.ones_like(std), std)
    return mean.float(), std.float()


def add_action_statistics(module: nn.Module, act_dim: int, action_norm: str) -> None:
    """Register `act_mean` / `act_std` (act_dim,) on a skill model whose encoder reads
    standardised actions (`action_norm='std'`); only then, so models saved without them keep
    loading strictly."""
    if action_norm == "std":
        module.register_buffer("act_mean", torch.zeros(act_dim))
        module.register_buffer("act_std", torch.ones(act_dim))


@torch.no_grad()
def fit_action_statistics(module: nn.Module, actions: np.ndarray | torch.Tensor, act_dim: int,
                          eps: float) -> None:
    """Set `module`'s action mean/std from (M, act_dim) dataset actions clipped to [-1, 1], as
    the model reads them (float64 statistics)."""
    act = torch.as_tensor(np.asarray(actions), dtype=torch.float64).clamp(-1.0, 1.0)
    mean, std = dataset_moments(act, act_dim, eps, "actions")
    module.act_mean.copy_(mean)
    module.act_std.copy_(std)


def encoder_actions(module: nn.Module, act_win: torch.Tensor, action_norm: str) -> torch.Tensor:
    """The actions a skill encoder reads: clipped to [-1, 1], the range environments execute,
    and standardised with `module`'s statistics when `action_norm='std'` (float32)."""
    act_win = torch.as_tensor(act_win, dtype=torch.float32).clamp(-1.0, 1.0)
    if action_norm == "std":
        act_win = (act_win - module.act_mean) / module.act_std
    return act_win


class LSTMEncoder(nn.Module):
    """Per-step Linear, one LSTM layer, then Linear-LeakyReLU-Linear on the last step's output."""

    def __init__(self, in_dim: int, hidden: int, out_dim: int):
        super().__init__()
        self.embed = nn.Linear(in_dim, hidden)
        self.lstm = nn.LSTM(hidden, hidden, batch_first=True)
        self.head = nn.Sequential(
            nn.Linear(hidden, hidden), nn.LeakyReLU(0.2), nn.Linear(hidden, out_dim)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out, _ = self.lstm(self.embed(x))
        return self.head(out[:, -1])


class MLPEncoder(nn.Module):
    """The whole window flattened into a 2-hidden-layer MLP (needs a fixed window length)."""

    def __init__(self, in_dim: int, horizon: int, hidden: int, out_dim: int):
        super().__init__()
        self.horizon = horizon
        self.net = nn.Sequential(
            nn.Linear(in_dim * horizon, hidden),
            nn.LeakyReLU(0.2),
            nn.Linear(hidden, hidden),
            nn.LeakyReLU(0.2),
            nn.Linear(hidden, out_dim),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[1] != self.horizon:
            raise ValueError(
                f"the MLP encoder needs windows of {self.horizon} steps, got {x.shape[1]}"
            )
        return self.net(x.reshape(x.shape[0], -1))
