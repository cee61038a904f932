"""SAC over a bounded continuous action ``z = scale * tanh(u)``, ``u ~ N(mu(s), sigma(s))``, with
twin Q(s, z) critics and the regulariser ``d(s, z) = log pi(z|s) - log p(z|s)``.

p is the frozen skill prior; without a prior d is ``log pi``, i.e. ordinary max-entropy SAC
(used by BC+SAC). alpha is tuned so that the mean of d approaches ``config.delta`` (SPiRL:
delta = 5, scale = 2, the authors' values).

KL estimate: ``KL(pi(.|s) || p(.|s))`` between a tanh-squashed Gaussian and a Gaussian has no
closed form, so it is estimated by samples: for ``z ~ pi(.|s)``, ``log pi(z|s) - log p(z|s)`` is
an unbiased one-sample estimate. The critic target (at s'), the policy loss (at s, with the
reparameterised z) and the alpha loss (batch mean of the policy-loss sample) each use one sample
per state. pi lives on (-scale, scale)^D and p on R^D, so the KL is finite.

As in SPiRL, the policy network is initialised from the prior's weights (so u starts distributed
like the prior's z) and the warm-up transitions are sampled from that prior-initialised policy.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import nn

from skilltree.baselines.spirl.gaussian import squashed_gaussian_log_prob
from skilltree.baselines.spirl.model import GaussianMLP
from skilltree.config.baselines import SpirlConfig
from skilltree.config.train import TrainConfig, method_train_config
from skilltree.rl import losses
from skilltree.rl.critic import mlp, polyak_update
from skilltree.rl.replay import Batch
from skilltree.rl.sac import frozen


class SquashedGaussianSAC(nn.Module):
    """SAC with z = scale * tanh(u), twin Q(s, z) MLP critics and a KL (or entropy) regulariser.

    `policy` (copied) initialises the pre-squash Gaussian; `prior` (copied, frozen) is the
    Gaussian p(z|s) of the regulariser d = log pi - log p, or None for d = log pi. `normalize`
    maps raw states to the networks' inputs. Hyperparameters come from `config` (`TrainConfig`:
    learning rates, gamma per transition, tau, alpha_init, critic size and layer norm, `delta`
    as the target of d, `skill_horizon` as the env steps per transition for the discount of
    cut-short ones).
    """

    def __init__(self, policy: GaussianMLP, normalize: Callable[[Any], torch.Tensor],
                 config: TrainConfig, action_scale: float, prior: GaussianMLP | None = None,
                 seed: int = 0):
        super().__init__()
        self.config = config
        self.action_scale = float(action_scale)
        self.normalize = normalize
        self.policy = copy.deepcopy(policy).requires_grad_(True)
        self.prior = None if prior is None else copy.deepcopy(prior).requires_grad_(False)
        obs_dim, act_dim = policy.in_dim, policy.out_dim
        self.act_dim = act_dim
        self.critic = nn.ModuleList(
            [mlp(obs_dim + act_dim, config.critic_hidden, config.critic_layers, 1,
                 layer_norm=config.critic_layer_norm) for _ in range(2)])
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(config.alpha_init)))
        self._critic_params = list(self.critic.parameters())
        self._target_params = list(self.critic_target.parameters())
        self.policy_opt = torch.optim.Adam(self.policy.parameters(), lr=config.policy_lr)
        self.critic_opt = torch.optim.Adam(self._critic_params, lr=config.critic_lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=config.alpha_lr)
        self.generator = torch.Generator().manual_seed(seed)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    def q_values(self, critics: nn.ModuleList, obs_n: torch.Tensor, z: torch.Tensor
                 ) -> torch.Tensor:
        """min over the twin critics of Q(s, z), (B,)."""
        x = torch.cat([obs_n, z], dim=-1)
        return torch.minimum(critics[0](x), critics[1](x)).squeeze(-1)

    def sample(self, obs_n: torch.Tensor, eps: torch.Tensor | None = None
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised z ~ pi(.|s) and log pi(z|s) (change of variables included)."""
        mean, log_std = self.policy(obs_n)
        if eps is None:
            eps = torch.randn(mean.shape, generator=self.generator)
        u = mean + torch.exp(log_std) * eps
        return self.action_scale * torch.tanh(u), squashed_gaussian_log_prob(
            u, mean, log_std, self.action_scale)

    def divergence(self, obs_n: torch.Tensor, z: torch.Tensor, log_pi: torch.Tensor
                   ) -> torch.Tensor:
        """d(s, z) = log pi(z|s) - log p(z|s): a one-sample estimate of KL(pi || p), (B,)."""
        if self.prior is None:
            return log_pi
        return log_pi - self.prior.log_prob(obs_n, z)

    def update(self, batch: Batch, actions: np.ndarray) -> dict[str, float]:
        """One step of critics, policy and alpha, then Polyak targets; returns scalars to log."""
        cfg = self.config
        obs = self.normalize(torch.from_numpy(batch.obs)).detach()
        next_obs = self.normalize(torch.from_numpy(batch.next_obs)).detach()
        act = torch.from_numpy(np.asarray(actions, dtype=np.float32))
        reward = torch.from_numpy(np.asarray(batch.reward, dtype=np.float32))
        terminated = torch.from_numpy(np.asarray(batch.terminated))
        alpha = self.alpha

        with torch.no_grad():
            z_next, log_pi_next = self.sample(next_obs)
            v_next = (self.q_values(self.critic_target, next_obs, z_next)
                      - alpha * self.divergence(next_obs, z_next, log_pi_next))
            discount = losses.step_discount(cfg.gamma, torch.from_numpy(batch.n_steps),
                                            cfg.skill_horizon)
            target = reward + discount * (1.0 - terminated.float()) * v_next
        x = torch.cat([obs, act], dim=-1)
        q_taken = (self.critic[0](x).squeeze(-1), self.critic[1](x).squeeze(-1))
        critic_loss = losses.critic_loss(q_taken, target)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        z, log_pi = self.sample(obs)
        d = self.divergence(obs, z, log_pi)
        with frozen(self._critic_params):
            q_pi = self.q_values(self.critic, obs, z)
            policy_loss = (alpha * d - q_pi).mean()
            self.policy_opt.zero_grad(set_to_none=True)
            policy_loss.backward()
        self.policy_opt.step()

        alpha_loss = losses.alpha_loss(self.log_alpha, d.detach(), cfg.delta)
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()
        polyak_update(self._target_params, self._critic_params, cfg.tau)
        return {"losses/critic": float(critic_loss.detach()),
                "losses/policy": float(policy_loss.detach()),
                "losses/alpha": float(alpha_loss.detach()),
                "charts/alpha": float(alpha), "charts/divergence": float(d.detach().mean()),
                "charts/log_pi": float(log_pi.detach().mean()),
                "charts/q_taken": float(q_taken[0].detach().mean()),
                "charts/target": float(target.mean())}

    def act(self, obs_raw: np.ndarray, mode: str, rng: np.random.Generator | None = None
            ) -> np.ndarray:
        """(N, A) actions of the current policy (see `gaussian_act`); mode 'explore' takes each
        row's z from the prior instead with probability `config.prior_mix` (the prior's
        Gaussian sample clipped to the policy's range +-action_scale)."""
        if mode != "explore":
            return gaussian_act(self.policy, self.normalize, self.action_scale, obs_raw, mode,
                                rng)
        if self.prior is None or rng is None:
            raise ValueError("mode 'explore' needs a prior and an rng")
        z = gaussian_act(self.policy, self.normalize, self.action_scale, obs_raw, "sample", rng)
        with torch.no_grad():
            mean, log_std = self.prior(self.normalize(torch.as_tensor(np.asarray(obs_raw),
                                                                      dtype=torch.float32)))
        eps = rng.standard_normal(tuple(mean.shape)).astype(np.float32)
        z_prior = np.clip(mean.numpy() + np.exp(log_std.numpy()) * eps,
                          -self.action_scale, self.action_scale)
        take = rng.random(len(z)) < self.config.prior_mix
        return np.where(take[:, None], z_prior, z).astype(np.float32)


@torch.no_grad()
def gaussian_act(policy: GaussianMLP, normalize: Callable[[Any], torch.Tensor], scale: float,
                 obs_raw: np.ndarray, mode: str, rng: np.random.Generator | None = None
                 ) -> np.ndarray:
    """(N, A) float32 z = scale * tanh(u) for raw states: 'sample' draws u ~ N(mu, sigma) with
    noise from `rng`; 'deterministic' takes u = mu."""
    mean, log_std = policy(normalize(torch.as_tensor(np.asarray(obs_raw), dtype=torch.float32)))
    if mode == "deterministic":
        return (scale * torch.tanh(mean)).numpy()
    if mode != "sample" or rng is None:
        raise ValueError(f"mode must be 'sample' (with an rng) or 'deterministic', got {mode!r}")
    eps = torch.from_numpy(rng.standard_normal(tuple(mean.shape)).astype(np.float32))
    return (scale * torch.tanh(mean + torch.exp(log_std) * eps)).numpy()


def spirl_train_config(train: TrainConfig, spirl: SpirlConfig, seed: int) -> TrainConfig:
    """SPiRL's own SAC settings and target divergence on the run's shared budget and seed."""
    return method_train_config(train, spirl.sac, delta=spirl.delta, seed=seed)
