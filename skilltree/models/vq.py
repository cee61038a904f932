"""Vector quantisation as pure tensor functions (van den Oord et al. 2017; SkillTree Stage 1).

Kept free of module state so every piece can be checked against hand-computed values: nearest
code, the straight-through estimator, the two VQ loss terms, codebook-usage statistics and the
revival of dead codes.

Loss scale: both VQ terms are means over batch and latent dimensions (``F.mse_loss``), like the
reconstruction term of the skill model, so the loss size does not depend on D or h. This differs
from the paper's squared norms only by constant factors.
"""

from __future__ import annotations

import torch


def squared_distances(z_e: torch.Tensor, codebook: torch.Tensor) -> torch.Tensor:
    """(B, K) squared Euclidean distances between encoder outputs (B, D) and codes (K, D).

    Computed as an explicit difference rather than ``|z|^2 - 2 z.e + |e|^2``, which cancels
    catastrophically for nearby points and can flip the argmin; B * K * D is small here.
    """
    return (z_e[:, None, :] - codebook[None, :, :]).pow(2).sum(-1)


def nearest_code(z_e: torch.Tensor, codebook: torch.Tensor) -> torch.Tensor:
    """(B,) long index of the nearest code, k = argmin_j ||z_e - e_j|| (ties: lowest index)."""
    with torch.no_grad():
        return squared_distances(z_e, codebook).argmin(dim=1)


def straight_through(z_e: torch.Tensor, z_q: torch.Tensor) -> torch.Tensor:
    """Forward value z_q, backward identity to z_e (the codebook gets no gradient this way).

    The decoder's gradient with respect to its latent input is copied to the encoder output; the
    codebook learns only from `codebook_loss`.
    """
    return z_e + (z_q - z_e).detach()


def codebook_loss(z_e: torch.Tensor, z_q: torch.Tensor) -> torch.Tensor:
    """||sg[z_e] - e_k||^2 (mean): moves the selected codes toward the encoder outputs."""
    return (z_e.detach() - z_q).pow(2).mean()


def commitment_loss(z_e: torch.Tensor, z_q: torch.Tensor) -> torch.Tensor:
    """||z_e - sg[e_k]||^2 (mean), unweighted: keeps the encoder close to its code (times beta)."""
    return (z_e - z_q.detach()).pow(2).mean()


def code_counts(indices: torch.Tensor, num_codes: int) -> torch.Tensor:
    """(K,) how often each code was selected."""
    return torch.bincount(indices.reshape(-1), minlength=num_codes)


def perplexity(indices: torch.Tensor, num_codes: int) -> torch.Tensor:
    """exp(entropy of the code-usage histogram): K when all codes are used equally, 1 if one is.

    The effective number of codes in use, a standard measure of codebook collapse.
    """
    counts = code_counts(indices, num_codes).to(torch.float64)
    p = counts / counts.sum().clamp_min(1.0)
    entropy = -(p * torch.log(p.clamp_min(1e-300))).sum()
    return torch.exp(entropy).to(torch.float32)


def revive_dead_codes(
    codebook: torch.Tensor,
    steps_since_used: torch.Tensor,
    candidates: torch.Tensor,
    dead_after: int,
    noise_std: float,
    generator: torch.Generator,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reset every code unused for more than `dead_after` steps to a random candidate + noise.

    A code that no encoder output selects never receives a gradient again (the codebook loss
    touches selected codes only), so it stays dead forever; moving it onto a recent encoder
    output puts it where the data is, and the small noise separates it from the code currently
    holding that output. Candidates are drawn without replacement when there are enough of them,
    so two revived codes do not land on the same point.

    Returns (new codebook, (K,) bool mask of revived codes). Pure: inputs are not modified.
    """
    dead = steps_since_used > dead_after
    new = codebook.detach().clone()
    n_dead = int(dead.sum())
    if n_dead == 0 or candidates.shape[0] == 0:
        return new, torch.zeros_like(dead)
    if candidates.shape[0] >= n_dead:
        pick = torch.randperm(candidates.shape[0], generator=generator)[:n_dead]
    else:
        pick = torch.randint(0, candidates.shape[0], (n_dead,), generator=generator)
    noise = noise_std * torch.randn(n_dead, codebook.shape[1], generator=generator)
    new[dead] = candidates.detach()[pick].to(new.dtype) + noise.to(new.dtype)
    return new, dead
