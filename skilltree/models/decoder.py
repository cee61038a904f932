"""The closed-loop skill decoder pi_l(a | s, z) shared by Stage 1 and the SPiRL baseline.

An MLP over cat(x, z), where x is the normalised state's decoder features (all of them, or the
`decoder_features` a config names) and z the skill's code: hidden layers of Linear, a norm and
LeakyReLU(0.2), then a Linear to the pre-tanh action. With `conditioning="bilinear"` the first
layer also adds a code-dependent linear map of x, sum_d z_d W_d x (zero at initialisation, so
training starts from the concatenating decoder): a code can then choose WHICH features drive
the action (the cube a subtask acts on, say) by a linear choice, where the concatenating MLP
has to build that multiplicative selection out of its hidden units.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import nn

Conditioning = Literal["concat", "bilinear"]


def decoder_norm(kind: str, width: int) -> nn.Module:
    """The decoder's normalisation layer: 'layer', 'batch' or 'none'."""
    if kind == "layer":
        return nn.LayerNorm(width)
    if kind == "batch":
        return nn.BatchNorm1d(width)
    if kind == "none":
        return nn.Identity()
    raise ValueError(f"decoder_norm must be 'layer', 'batch' or 'none', got {kind!r}")


class SkillDecoder(nn.Sequential):
    """(normalised states (N, obs_dim), codes (N, latent_dim)) -> (N, act_dim) pre-tanh actions.

    A `Sequential` of the layers (so its weights are named `0.weight`, `1.weight`, ... as the
    decoder always was), called with the state and the code instead of one input; `indices`
    picks the decoder's features out of the state (None: all of it)."""

    def __init__(self, obs_dim: int, latent_dim: int, act_dim: int, hidden: int, layers: int,
                 norm: str, indices: list[int] | None = None,
                 conditioning: Conditioning = "concat"):
        if conditioning not in ("concat", "bilinear"):
            raise ValueError(f"conditioning must be 'concat' or 'bilinear', got {conditioning!r}")
        if layers < 1:
            raise ValueError(f"the decoder needs at least one hidden layer, got {layers}")
        in_dim = obs_dim if indices is None else len(indices)
        modules: list[nn.Module] = []
        width = in_dim + latent_dim
        for _ in range(layers):
            modules += [nn.Linear(width, hidden), decoder_norm(norm, hidden), nn.LeakyReLU(0.2)]
            width = hidden
        modules.append(nn.Linear(width, act_dim))
        super().__init__(*modules)
        self.indices = indices
        self.conditioning = conditioning
        if conditioning == "bilinear":
            self.bilinear = nn.Parameter(torch.zeros(latent_dim, in_dim, hidden))

    def forward(self, obs_n: torch.Tensor, z: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        x = obs_n if self.indices is None else obs_n[..., self.indices]
        z = torch.as_tensor(z, dtype=x.dtype)
        layers = iter(self)
        h = next(layers)(torch.cat([x, z], -1))
        if self.conditioning == "bilinear":
            # the outer product z x^T times W: cheaper than forming one matrix per row
            outer = (z[..., :, None] * x[..., None, :]).flatten(-2)
            h = h + outer @ self.bilinear.flatten(0, 1)
        for layer in layers:
            h = layer(h)
        return h
