"""SPiRL's Gaussian math, pure functions: diagonal-Gaussian log-densities and KLs, and the
log-density of a tanh-squashed Gaussian with its change-of-variables correction.

Kept apart from the networks so each formula can be checked against hand-computed values.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

LOG_2PI = math.log(2.0 * math.pi)
LOG_STD_BOUNDS = (-10.0, 2.0)
"""Range of every Gaussian log-std here (posterior, prior, policy), applied by a smooth squash so
the gradient never vanishes; the prior must be able to match a sharp posterior."""


def squash_log_std(raw: torch.Tensor) -> torch.Tensor:
    """Map an unbounded output smoothly into `LOG_STD_BOUNDS` (the CleanRL SAC squash)."""
    lo, hi = LOG_STD_BOUNDS
    return lo + 0.5 * (hi - lo) * (torch.tanh(raw) + 1.0)


def gaussian_log_prob(x: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log N(x; mean, diag(exp(log_std)^2)), summed over the last dimension."""
    z = (x - mean) * torch.exp(-log_std)
    return (-0.5 * z.pow(2) - log_std - 0.5 * LOG_2PI).sum(-1)


def gaussian_kl(mean_q: torch.Tensor, log_std_q: torch.Tensor, mean_p: torch.Tensor,
                log_std_p: torch.Tensor) -> torch.Tensor:
    """Closed-form KL(q || p) of diagonal Gaussians, summed over the last dimension."""
    var_ratio = torch.exp(2.0 * (log_std_q - log_std_p))
    mahalanobis = (mean_q - mean_p).pow(2) * torch.exp(-2.0 * log_std_p)
    return (log_std_p - log_std_q + 0.5 * (var_ratio + mahalanobis) - 0.5).sum(-1)


def kl_to_standard_normal(mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """KL(N(mean, diag(sigma^2)) || N(0, I)) = 0.5 sum(sigma^2 + mean^2 - 1 - 2 log sigma)."""
    return 0.5 * (torch.exp(2.0 * log_std) + mean.pow(2) - 1.0 - 2.0 * log_std).sum(-1)


def log_abs_det_tanh_jacobian(u: torch.Tensor, scale: float) -> torch.Tensor:
    """log |dz/du| of z = scale * tanh(u), summed over the last dimension.

    ``log(scale (1 - tanh(u)^2)) = log scale + 2 (log 2 - u - softplus(-2u))``: the right-hand
    side never evaluates 1 - tanh^2, which underflows to 0 for |u| > ~9 in float32.
    """
    per_dim = math.log(scale) + 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
    return per_dim.sum(-1)


def squashed_gaussian_log_prob(u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor,
                               scale: float) -> torch.Tensor:
    """log pi(z) of z = scale * tanh(u), u ~ N(mean, sigma): log N(u) - log |dz/du|.

    Takes the pre-squash sample u (not z) so that no atanh of a value near the boundary is needed.
    """
    return gaussian_log_prob(u, mean, log_std) - log_abs_det_tanh_jacobian(u, scale)
