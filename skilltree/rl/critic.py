"""Twin factorised skill critics: Q_j(s, z) = <phi_j(s), psi_j(z)> + b_j(s), j = 1, 2.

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

Why stacked. At these sizes (batch 256, width 256) an update on one CPU core is dominated by the
number of tensor operations, not their arithmetic, so the two critics are one module whose every
layer holds both members' weights, (2, in, out), and runs as one batched matmul: half the
operations, optimiser tensors and Polyak lerps of two separate networks. Each member is
initialised exactly like an `nn.Linear` stack, so the critics are still independent.

Why layer norm. Without it the TD fixed point was unstable: in long runs the critic loss grew
from ~1e-2 to ~1e6 and Q to ~5,000 (returns are at most 4) within ~50k env steps, and the policy
collapsed with it (the "late drops"). A layer norm before every hidden ReLU bounds what the
trunk can extrapolate, which is known to stabilise TD learning (e.g. Ball et al. 2023, RLPD;
Gallici et al. 2024, PQN).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


class StackedLinear(nn.Module):
    """``n`` independent linear layers over ``n`` stacked inputs, ``(n, B, in) -> (n, B, out)``."""

    def __init__(self, members: Sequence[nn.Linear]):
        super().__init__()
        self.weight = nn.Parameter(torch.stack([m.weight.detach().T for m in members]))
        self.bias = nn.Parameter(torch.stack([m.bias.detach() for m in members]).unsqueeze(1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:  # one input shared by all members: a broadcast view, not a copy
            x = x.expand(self.weight.shape[0], *x.shape)
        return torch.baddbmm(self.bias, x, self.weight)


class StackedLayerNorm(nn.Module):
    """Layer normalisation over the last dim, with its own gain and bias per stacked member."""

    def __init__(self, n: int, width: int, eps: float = 1e-5):
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(n, 1, width))
        self.bias = nn.Parameter(torch.zeros(n, 1, width))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.addcmul(self.bias, F.layer_norm(x, x.shape[-1:], eps=self.eps), self.weight)


def mlp(in_dim: int, hidden: int, layers: int, out_dim: int, layer_norm: bool = False
        ) -> nn.Sequential:
    """``layers`` hidden ReLU layers of width ``hidden`` (a layer norm before every ReLU if
    ``layer_norm``), then a linear output."""
    mods: list[nn.Module] = []
    d = in_dim
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), *([nn.LayerNorm(hidden)] if layer_norm else []),
                 nn.ReLU()]
        d = hidden
    mods.append(nn.Linear(d, out_dim))
    return nn.Sequential(*mods)


def _stack(nets: Sequence[nn.Sequential], layer_norm: bool = False) -> nn.Sequential:
    """One stacked network from ``n`` MLPs of the same shape (their current weights), with a
    layer norm before every hidden ReLU if ``layer_norm``."""
    mods: list[nn.Module] = []
    layers = list(zip(*nets, strict=True))
    for i, layer in enumerate(layers):
        if isinstance(layer[0], nn.Linear):
            mods.append(StackedLinear(layer))
            if layer_norm and i + 1 < len(layers):
                mods.append(StackedLayerNorm(len(nets), layer[0].out_features))
        else:
            mods.append(nn.ReLU())
    return nn.Sequential(*mods)


class TwinCritic(nn.Module):
    """Two factorised critics (clipped double-Q) in one stacked network.

    ``trunk(obs)`` is both phi outputs (2, B, E + 1), the last unit being b(s); ``combine``
    turns trunk outputs and codes into the (2, B, K) table; ``forward`` returns both (B, K)
    tables. Members are built, and so initialised, in the order critic 1 (phi, psi), critic 2.
    """

    def __init__(self, obs_dim: int, code_dim: int, hidden: int = 256, layers: int = 5,
                 embed_dim: int = 64, code_hidden: int = 64, layer_norm: bool = True):
        super().__init__()
        self.embed_dim = embed_dim
        members = [(mlp(obs_dim, hidden, layers, embed_dim + 1), mlp(code_dim, code_hidden, 1,
                                                                     embed_dim))
                   for _ in range(2)]
        self.phi = _stack([phi for phi, _ in members], layer_norm)
        self.psi = _stack([psi for _, psi in members], layer_norm)

    def trunk(self, obs: torch.Tensor) -> torch.Tensor:
        """phi_j(obs) for both critics, (2, B, E + 1)."""
        return self.phi(obs)

    def combine(self, trunk: torch.Tensor, codes: torch.Tensor) -> torch.Tensor:
        """Q for every (state, code) pair from trunk outputs (2, B, E + 1) and codes (K, Dz).

        The policy loss needs dQ/dZ only, which flows through psi alone: given the trunk
        outputs of the critic step (detached), it skips the trunk's forward and backward.
        """
        emb = self.psi(codes)  # (2, K, E)
        return torch.baddbmm(trunk[..., self.embed_dim:], trunk[..., : self.embed_dim],
                             emb.transpose(1, 2))

    def forward(self, obs: torch.Tensor, codes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both critics' Q tables for obs (B, D) and codes (K, Dz): two (B, K) tensors."""
        q = self.combine(self.trunk(obs), codes)
        return q[0], q[1]


@torch.no_grad()
def polyak_update(target: Sequence[torch.Tensor], source: Sequence[torch.Tensor],
                  tau: float) -> None:
    """``target <- (1 - tau) target + tau source``, in place, over matching parameter lists."""
    if len(target) != len(source):
        raise ValueError(f"polyak_update: {len(target)} target vs {len(source)} source tensors")
    torch._foreach_lerp_(list(target), list(source), tau)
