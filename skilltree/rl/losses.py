"""Discrete SAC with a skill prior: the losses as pure tensor functions.

With K discrete skills every expectation over the high-level action is an exact sum over k, so no
loss here samples. Shapes: ``log_pi``, ``log_prior``, ``q`` are (B, K) (log-probabilities of the
policy and of the frozen prior, critic values for every skill); rewards and flags are (B,).

The regulariser is KL(pi || prior) as the paper writes it (the authors' code uses the reverse).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def kl_to_prior(log_pi: torch.Tensor, log_prior: torch.Tensor) -> torch.Tensor:
    """``KL(pi(.|s) || p(.|s)) = sum_k pi (log pi - log p)`` per state, (B,)."""
    return (log_pi.exp() * (log_pi - log_prior)).sum(-1)


def entropy(log_pi: torch.Tensor) -> torch.Tensor:
    """``H(pi(.|s)) = -sum_k pi log pi`` per state, (B,); logged to watch the policy sharpen."""
    return -(log_pi.exp() * log_pi).sum(-1)


def policy_loss(
    log_pi: torch.Tensor, log_prior: torch.Tensor, q: torch.Tensor, alpha: torch.Tensor | float
) -> torch.Tensor:
    """``E_s sum_k pi(k|s) [alpha (log pi(k|s) - log p(k|s)) - Q(s,k)]``, a scalar.

    Differentiable in ``log_pi`` (the tree) and in ``q`` (so the codebook can be fine-tuned
    through Q(s, Z[k])); pass a detached ``alpha``.
    """
    pi = log_pi.exp()
    return (pi * (alpha * (log_pi - log_prior) - q)).sum(-1).mean()


def soft_value(
    log_pi: torch.Tensor, log_prior: torch.Tensor, q: torch.Tensor, alpha: torch.Tensor | float
) -> torch.Tensor:
    """``V(s) = sum_k pi(k|s) [Q(s,k) - alpha (log pi(k|s) - log p(k|s))]``, (B,)."""
    pi = log_pi.exp()
    return (pi * (q - alpha * (log_pi - log_prior))).sum(-1)


def step_discount(
    gamma: float, n_steps: torch.Tensor, horizon: int
) -> torch.Tensor:
    """Discount of a high-level transition that ran ``n_steps`` of the skill's ``horizon`` steps.

    ``gamma`` is per high-level step (h env steps), as in the paper, so a full skill gets exactly
    ``gamma`` and a skill cut short after n < h env steps gets ``gamma ** (n / h)``: the same
    per-env-step rate. Only truncated transitions bootstrap, so this matters only when a time
    limit falls inside a skill.
    """
    return gamma ** (n_steps.to(torch.float32) / horizon)


def soft_target(
    reward: torch.Tensor,
    terminated: torch.Tensor,
    discount: torch.Tensor | float,
    log_pi_next: torch.Tensor,
    log_prior_next: torch.Tensor,
    q_next: torch.Tensor,
    alpha: torch.Tensor | float,
) -> torch.Tensor:
    """The critic target ``y = r + discount (1 - terminated) V(s')``, (B,).

    ``q_next`` is ``min_j Qtarg_j(s', k)`` for every k. Bootstraps on truncation (a time limit is
    not the end of the MDP) and not on termination. Call it under ``torch.no_grad()``.
    """
    not_done = 1.0 - terminated.to(reward.dtype)
    return reward + discount * not_done * soft_value(log_pi_next, log_prior_next, q_next, alpha)


def critic_loss(q_taken: tuple[torch.Tensor, ...], target: torch.Tensor) -> torch.Tensor:
    """Sum over the twin critics of the mean squared TD error to the shared target."""
    return sum(F.mse_loss(q, target) for q in q_taken)


def alpha_loss(log_alpha: torch.Tensor, kl: torch.Tensor, delta: float) -> torch.Tensor:
    """``log_alpha * (delta - KL).detach()``: gradient descent raises alpha when KL > delta.

    Optimising log alpha keeps alpha positive and makes its steps scale-free.
    """
    return log_alpha * (delta - kl.detach().mean())
