"""A factorised skill critic: Q(s, z) = <phi(s), psi(z)> + b(s), all K skills in one matmul.

Why this shape. The policy and target use exact expectations over the K skills, so every update
needs Q(s, k) for all k, and fine-tuning the codebook needs a gradient of Q with respect to the
code vector z = Z[k]. A paper-style critic MLP(cat(s, z)) gives the gradient but evaluates the
256-wide trunk K times per state; a K-headed critic Q(s) -> R^K is cheap but has no path to Z.
Here the trunk phi runs once per state and a small code network psi runs once per code:
``Q(S, Z) = phi(S) @ psi(Z).T + b(S)``, (B, K). With ``embed_dim >= K`` and linearly independent
psi(Z) rows, phi can reach any Q vector in R^K, so the critic is as expressive over the K skills
as the K-headed one while the gradient still reaches Z through psi. Measured update costs
(factorised ~ K-headed + 8%, ~16x cheaper than MLP(cat(s, z)) over K = 16) are in the module
docstring of `skilltree.rl.sac`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


def mlp(in_dim: int, hidden: int, layers: int, out_dim: int) -> nn.Sequential:
    """``layers`` hidden ReLU layers of width ``hidden``, then a linear output."""
    mods: list[nn.Module] = []
    d = in_dim
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.ReLU()]
        d = hidden
    mods.append(nn.Linear(d, out_dim))
    return nn.Sequential(*mods)


class FactorisedCritic(nn.Module):
    """One critic: state trunk phi (with a per-state bias head b) and code embedding psi."""

    def __init__(self, obs_dim: int, code_dim: int, hidden: int = 256, layers: int = 5,
                 embed_dim: int = 64, code_hidden: int = 64):
        super().__init__()
        self.embed_dim = embed_dim
        self.phi = mlp(obs_dim, hidden, layers, embed_dim + 1)  # last unit is b(s)
        self.psi = mlp(code_dim, code_hidden, 1, embed_dim)

    def forward(self, obs: torch.Tensor, codes: torch.Tensor) -> torch.Tensor:
        """Q for every (state, code) pair: obs (B, D), codes (K, Dz) -> (B, K)."""
        return self.combine(self.phi(obs), codes)

    def combine(self, trunk: torch.Tensor, codes: torch.Tensor) -> torch.Tensor:
        """Q from a precomputed trunk output phi(obs) (B, H + 1) and codes (K, Dz).

        The policy loss needs dQ/dZ only, which flows through psi alone: evaluating the trunk
        without gradient and combining here skips the trunk's backward pass.
        """
        return trunk[:, : self.embed_dim] @ self.psi(codes).T + trunk[:, self.embed_dim :]


class TwinCritic(nn.Module):
    """Two independent critics (clipped double-Q); ``forward`` returns both (B, K) tables."""

    def __init__(self, obs_dim: int, code_dim: int, hidden: int = 256, layers: int = 5,
                 embed_dim: int = 64, code_hidden: int = 64):
        super().__init__()
        self.q1 = FactorisedCritic(obs_dim, code_dim, hidden, layers, embed_dim, code_hidden)
        self.q2 = FactorisedCritic(obs_dim, code_dim, hidden, layers, embed_dim, code_hidden)

    def forward(self, obs: torch.Tensor, codes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.q1(obs, codes), self.q2(obs, codes)


@torch.no_grad()
def polyak_update(target: Sequence[torch.Tensor], source: Sequence[torch.Tensor],
                  tau: float) -> None:
    """``target <- (1 - tau) target + tau source``, in place, over matching parameter lists."""
    if len(target) != len(source):
        raise ValueError(f"polyak_update: {len(target)} target vs {len(source)} source tensors")
    torch._foreach_lerp_(list(target), list(source), tau)
