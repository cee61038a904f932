"""The closed-loop skill decoder pi_l(a | s, z) shared by Stage 1 and the SPiRL baseline.

An MLP over cat(x, z), where x is the normalised state's decoder features (all of them, or the
`decoder_features` a config names) and z the skill's code: hidden layers of Linear, a norm and
LeakyReLU(0.2), then a Linear to the pre-tanh action. With `conditioning="bilinear"` the first
layer also adds a code-dependent linear map of x, sum_d z_d W_d x (zero at initialisation, so
training starts from the concatenating decoder): a code can then choose WHICH features drive
the action (the cube a subtask acts on, say) by a linear choice, where the concatenating MLP
has to build that multiplicative selection out of its hidden units. With `slots` (index lists
of equal length, e.g. the object bindings of `skilltree.models.slots`) the decoder also reads
their softmax-weighted sum, the weights a linear function of z (uniform at initialisation):
the code attends to the binding its skill acts on.
"""

from __future__ import annotations

from collections.abc import Sequence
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
                 conditioning: Conditioning = "concat",
                 slots: Sequence[Sequence[int]] | None = None):
        if conditioning not in ("concat", "bilinear"):
            raise ValueError(f"conditioning must be 'concat' or 'bilinear', got {conditioning!r}")
        if layers < 1:
            raise ValueError(f"the decoder needs at least one hidden layer, got {layers}")
        in_dim = obs_dim if indices is None else len(indices)
        slot_index = None if slots is None else torch.as_tensor(
            [list(s) for s in slots], dtype=torch.long)
        if slot_index is not None and (slot_index.dim() != 2 or slot_index.numel() == 0):
            raise ValueError("slots must be a non-empty list of equal-length index lists")
        modules: list[nn.Module] = []
        width = in_dim + latent_dim + (0 if slot_index is None else slot_index.shape[1])
        for _ in range(layers):
            modules += [nn.Linear(width, hidden), decoder_norm(norm, hidden), nn.LeakyReLU(0.2)]
            width = hidden
        modules.append(nn.Linear(width, act_dim))
        super().__init__(*modules)
        self.indices = indices
        self.conditioning = conditioning
        if conditioning == "bilinear":
            self.bilinear = nn.Parameter(torch.zeros(latent_dim, in_dim, hidden))
        self.slot_index = slot_index  # positions in the WHOLE state, not a weight
        if slot_index is not None:
            self.slot_query = nn.Parameter(torch.zeros(len(slot_index), latent_dim))
            self.slot_bias = nn.Parameter(torch.zeros(len(slot_index)))

    def attention(self, z: torch.Tensor) -> torch.Tensor:
        """(N, slots) the weights of the slots for codes z (N, latent_dim)."""
        return torch.softmax(z @ self.slot_query.T + self.slot_bias, dim=-1)

    def forward(self, obs_n: torch.Tensor, z: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        x = obs_n if self.indices is None else obs_n[..., self.indices]
        z = torch.as_tensor(z, dtype=x.dtype)
        inputs = [x, z]
        if self.slot_index is not None:
            weights = self.attention(z)  # (N, S) over slots of obs_n[..., slot_index] (N, S, F)
            inputs.insert(1, (weights[..., None] * obs_n[..., self.slot_index]).sum(-2))
        layers = iter(self)
        h = next(layers)(torch.cat(inputs, -1))
        if self.conditioning == "bilinear":
            # the outer product z x^T times W: cheaper than forming one matrix per row
            outer = (z[..., :, None] * x[..., None, :]).flatten(-2)
            h = h + outer @ self.bilinear.flatten(0, 1)
        for layer in layers:
            h = layer(h)
        return h
