"""SPiRL (Pertsch et al. 2020): continuous skills, a Gaussian skill prior, SAC over z.

Reads top to bottom:

1. Pure Gaussian math: the KL of two diagonal Gaussians (closed form) and the log-density of a
   tanh-squashed Gaussian with its change-of-variables correction.
2. `SpirlSkillModel`: SkillTree's window encoder and closed-loop decoder (both modules are built
   by `SkillModel` itself from the same `SkillModelConfig`, so the architecture is identical by
   construction), except that the encoder outputs a diagonal Gaussian posterior q(z | window)
   over z in R^D (D = 10) regularised by ``kl_weight * KL(q || N(0, I))`` (5e-4) instead of being
   quantised. A Gaussian MLP prior p(z | s_0) is trained jointly on ``KL(sg[q] || p)``: the
   posterior is detached, so, as in SkillTree, the prior's loss never reaches the encoder.
   `pretrain_spirl` is the loop (same windows, optimiser and schedule as Stage 1).
3. `SquashedGaussianSAC`: SAC over a bounded continuous action ``z = scale * tanh(u)``,
   ``u ~ N(mu(s), sigma(s))``, twin Q(s, z) critics, and the regulariser
   ``d(s, z) = log pi(z|s) - log p(z|s)`` (p = the frozen skill prior; without a prior d is
   ``log pi``, i.e. ordinary max-entropy SAC, used by BC+SAC). alpha is tuned so that the mean
   of d approaches ``config.delta`` (SPiRL: delta = 5, scale = 2, the authors' values).

   KL estimate. ``KL(pi(.|s) || p(.|s))`` between a tanh-squashed Gaussian and a Gaussian has no
   closed form, so it is estimated by samples: for ``z ~ pi(.|s)``, ``log pi(z|s) - log p(z|s)``
   is an unbiased one-sample estimate. The critic target (at s'), the policy loss (at s, with the
   reparameterised z) and the alpha loss (batch mean of the policy-loss sample) each use one
   sample per state. pi lives on (-scale, scale)^D and p on R^D, so the KL is finite.

   As in SPiRL, the policy network is initialised from the prior's weights (so u starts
   distributed like the prior's z) and the warm-up transitions are sampled from that
   prior-initialised policy.
4. Glue shared with the other continuous baselines: `ContinuousSelector` (lets the index-based
   `HierarchicalCollector` / `evaluate_policy` run a continuous policy), `ActionReplay` and
   `ContinuousLearner` (the interface `skilltree.rl.loop.train_online` drives).
"""

from __future__ import annotations

import contextlib
import copy
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from skilltree.config.baselines import SpirlConfig
from skilltree.data.episode import Episode
from skilltree.data.windows import WindowSampler, split_by_trajectory
from skilltree.errors import ArtifactError, DatasetError
from skilltree.io import load_tensors, read_json, save_tensors, write_json
from skilltree.models.skill_model import SkillModel, SkillModelConfig
from skilltree.pretrain import PretrainConfig, learning_rate
from skilltree.rl import losses
from skilltree.rl.critic import mlp, polyak_update
from skilltree.rl.replay import Batch, ReplayBuffer
from skilltree.rl.rollout import Selector
from skilltree.rl.sac import TrainConfig, frozen, load_agent_state, save_agent_state
from skilltree.runs import MetricsLogger, RunDir

LOG_2PI = math.log(2.0 * math.pi)
LOG_STD_BOUNDS = (-10.0, 2.0)
"""Range of every Gaussian log-std here (posterior, prior, policy), applied by a smooth squash so
the gradient never vanishes; the prior must be able to match a sharp posterior."""


# -- 1. Gaussian math (pure functions) -----------------------------------------------------------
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


# -- 2. networks ---------------------------------------------------------------------------------
class GaussianMLP(nn.Module):
    """x -> (mean, log_std) of a diagonal Gaussian over `out_dim` values (ReLU MLP trunk).

    The SPiRL prior p(z|s), the pre-squash SAC policy, and the BC policy are all this module, so
    a policy can be initialised by copying a prior's (or a BC policy's) weights.
    """

    def __init__(self, in_dim: int, out_dim: int, hidden: int = 128, layers: int = 5):
        super().__init__()
        self.in_dim, self.out_dim, self.hidden, self.layers = in_dim, out_dim, hidden, layers
        self.net = mlp(in_dim, hidden, layers, 2 * out_dim)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, raw = self.net(x).chunk(2, dim=-1)
        return mean, squash_log_std(raw)

    def log_prob(self, x: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        """log N(value; mean(x), sigma(x)), (B,)."""
        mean, log_std = self(x)
        return gaussian_log_prob(value, mean, log_std)

    def spec(self) -> dict[str, int]:
        return {"in_dim": self.in_dim, "out_dim": self.out_dim, "hidden": self.hidden,
                "layers": self.layers}


class ObsNormalizer(nn.Module):
    """(obs - mean) / std with dataset statistics, clipped to +-``clip`` like SkillTree's
    (`SkillModelConfig.obs_clip`); near-constant features are only centred."""

    def __init__(self, obs_dim: int, eps: float = 1e-4, clip: float | None = 10.0):
        super().__init__()
        self.eps, self.clip = eps, clip
        self.register_buffer("mean", torch.zeros(obs_dim))
        self.register_buffer("std", torch.ones(obs_dim))

    @torch.no_grad()
    def fit(self, observations: np.ndarray) -> ObsNormalizer:
        obs = torch.as_tensor(np.asarray(observations), dtype=torch.float64)
        mean, std = obs.mean(0), obs.std(0, unbiased=False)
        self.mean.copy_(mean.float())
        self.std.copy_(torch.where(std < self.eps, torch.ones_like(std), std).float())
        return self

    def forward(self, obs: torch.Tensor | np.ndarray) -> torch.Tensor:
        z = (torch.as_tensor(obs, dtype=torch.float32) - self.mean) / self.std
        return z if self.clip is None else z.clamp(-self.clip, self.clip)


@dataclass(frozen=True)
class SpirlModelConfig:
    """Architecture of the SPiRL skill model; shared fields mean what they mean in Stage 1."""

    obs_dim: int
    """Observation dimension (from the dataset)."""
    act_dim: int
    """Action dimension (from the dataset)."""
    latent_dim: int = SkillModelConfig.latent_dim
    """D, the dimension of z (paper: 10). This and the fields down to `decoder_norm` default to
    `SkillModelConfig`'s values and mean the same."""
    horizon: int = SkillModelConfig.horizon
    """h, actions per window and env steps per skill."""
    encoder: Literal["lstm", "mlp"] = SkillModelConfig.encoder
    """Window encoder type."""
    encoder_hidden: int = SkillModelConfig.encoder_hidden
    """Encoder width."""
    decoder_hidden: int = SkillModelConfig.decoder_hidden
    """Decoder hidden width."""
    decoder_layers: int = SkillModelConfig.decoder_layers
    """Decoder hidden layers."""
    decoder_norm: Literal["layer", "batch", "none"] = SkillModelConfig.decoder_norm
    """Decoder normalisation."""
    prior_hidden: int = 128
    """Width of the Gaussian prior MLP."""
    prior_layers: int = 5
    """Hidden layers of the Gaussian prior MLP."""
    kl_weight: float = 5e-4
    """Weight of KL(q || N(0, I))."""
    feature_names: tuple[str, ...] | None = None
    """Observation feature names (kept for reports)."""

    @classmethod
    def from_configs(cls, pretrain: PretrainConfig, spirl: SpirlConfig, obs_dim: int,
                     act_dim: int, feature_names: Sequence[str] | None) -> SpirlModelConfig:
        return cls(obs_dim=obs_dim, act_dim=act_dim, latent_dim=pretrain.latent_dim,
                   horizon=pretrain.horizon, encoder=pretrain.encoder,
                   encoder_hidden=pretrain.encoder_hidden, decoder_hidden=pretrain.decoder_hidden,
                   decoder_layers=pretrain.decoder_layers, decoder_norm=pretrain.decoder_norm,
                   prior_hidden=spirl.prior_hidden, prior_layers=spirl.prior_layers,
                   kl_weight=spirl.kl_weight,
                   feature_names=None if feature_names is None else tuple(feature_names))

    def skill_model_config(self, latent_dim: int) -> SkillModelConfig:
        """The Stage-1 config whose encoder/decoder modules this model reuses."""
        return SkillModelConfig(
            obs_dim=self.obs_dim, act_dim=self.act_dim, num_skills=2, latent_dim=latent_dim,
            horizon=self.horizon, encoder=self.encoder, encoder_hidden=self.encoder_hidden,
            decoder_hidden=self.decoder_hidden, decoder_layers=self.decoder_layers,
            decoder_norm=self.decoder_norm, prior_depth=1, feature_names=self.feature_names,
        )


_MODEL_FORMAT = "skilltree.spirl_skill_model"


class SpirlSkillModel(nn.Module):
    """Gaussian-posterior skill model with SkillTree's encoder/decoder and a Gaussian prior.

    Public API (all observations RAW): `encode(obs_win, act_win) -> (mean, log_std)`,
    `decode(obs, z) -> action in [-1, 1]`, `prior` (a `GaussianMLP` over NORMALISED states),
    `normalize_obs`, `compute_losses`, `save` / `load`.
    """

    def __init__(self, config: SpirlModelConfig):
        super().__init__()
        self.config = config
        d = config.latent_dim
        # SkillModel builds the modules; an encoder with 2D outputs gives the posterior's mean
        # and log-std, the decoder is exactly Stage 1's pi_l(a | s, z).
        self.encoder = SkillModel(config.skill_model_config(2 * d)).encoder
        self.decoder = SkillModel(config.skill_model_config(d)).decoder
        self.prior = GaussianMLP(config.obs_dim, d, config.prior_hidden, config.prior_layers)
        self.normalizer = ObsNormalizer(config.obs_dim)

    def normalize_obs(self, obs: torch.Tensor | np.ndarray) -> torch.Tensor:
        return self.normalizer(obs)

    def encode(self, obs_win: torch.Tensor, act_win: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior (mean, log_std), each (B, D), from (B, >= h, obs) states, (B, h, act)."""
        act_win = torch.as_tensor(act_win, dtype=torch.float32).clamp(-1.0, 1.0)
        obs = self.normalize_obs(obs_win)[:, : act_win.shape[1]]
        mean, raw = self.encoder(torch.cat([obs, act_win], dim=-1)).chunk(2, dim=-1)
        return mean, squash_log_std(raw)

    def decode(self, obs_raw: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """pi_l(s, z): (N, act_dim) actions in [-1, 1] (same form as `SkillModel.decode`)."""
        x = torch.cat([self.normalize_obs(obs_raw), torch.as_tensor(z, dtype=torch.float32)], -1)
        return torch.tanh(self.decoder(x))

    def compute_losses(self, obs_win: torch.Tensor, act_win: torch.Tensor,
                       generator: torch.Generator) -> dict[str, torch.Tensor]:
        """recon + kl_weight * KL(q || N(0, I)) + KL(sg[q] || p(.|s_0)) on a batch of windows.

        Returns the scalars total, recon, kl (to N(0, I)) and prior_kl.
        """
        obs_win = torch.as_tensor(obs_win, dtype=torch.float32)
        act_win = torch.as_tensor(act_win, dtype=torch.float32)
        b, h, _ = act_win.shape
        mean, log_std = self.encode(obs_win, act_win)
        eps = torch.randn(mean.shape, generator=generator)
        z = mean + torch.exp(log_std) * eps  # reparameterised posterior sample
        z_steps = z[:, None, :].expand(b, h, z.shape[-1]).reshape(b * h, -1)
        pred = self.decode(obs_win[:, :h].reshape(b * h, -1), z_steps)
        recon = F.mse_loss(pred, act_win.reshape(b * h, -1).clamp(-1.0, 1.0))
        kl = kl_to_standard_normal(mean, log_std).mean()
        prior_mean, prior_log_std = self.prior(self.normalize_obs(obs_win[:, 0]).detach())
        prior_kl = gaussian_kl(mean.detach(), log_std.detach(), prior_mean, prior_log_std).mean()
        total = recon + self.config.kl_weight * kl + prior_kl
        return {"total": total, "recon": recon, "kl": kl, "prior_kl": prior_kl}

    def save(self, prefix: str | Path) -> None:
        save_tensors(f"{prefix}.safetensors", self.state_dict(), metadata={"format": _MODEL_FORMAT})
        write_json(f"{prefix}.json", {"format": _MODEL_FORMAT, "config": asdict(self.config)})

    @classmethod
    def load(cls, prefix: str | Path) -> SpirlSkillModel:
        meta = read_json(f"{prefix}.json")
        if meta.get("format") != _MODEL_FORMAT:
            raise ArtifactError(f"{prefix}.json: not a SPiRL skill model "
                                f"(format {meta.get('format')!r})")
        raw = {k: v for k, v in meta["config"].items()
               if k in {f.name for f in fields(SpirlModelConfig)}}
        if raw.get("feature_names") is not None:
            raw["feature_names"] = tuple(raw["feature_names"])
        model = cls(SpirlModelConfig(**raw))
        try:
            model.load_state_dict(load_tensors(f"{prefix}.safetensors"), strict=True)
        except RuntimeError as exc:
            raise ArtifactError(f"{prefix}.safetensors: weights do not match the config "
                                f"({str(exc).splitlines()[0]})") from None
        return model.eval()


# -- 2b. the skill-learning loop -----------------------------------------------------------------
def pretrain_spirl(pretrain: PretrainConfig, spirl: SpirlConfig, episodes: Sequence[Episode],
                   feature_names: Sequence[str] | None, run_dir: RunDir, progress: bool = True,
                   stage: str = "pretrain") -> tuple[SpirlSkillModel, dict[str, Any]]:
    """Learn the SPiRL skill model on Stage 1's windows, split, optimiser and schedule.

    Same trajectory split, `WindowSampler`, RAdam, learning-rate schedule, batch size and number
    of steps as `skilltree.pretrain.pretrain`, so the two skill models see the same data and
    compute. No mid-run checkpoint: an interrupted run restarts this stage.
    """
    if not episodes:
        raise DatasetError("pretrain_spirl: no episodes given")
    obs_dim, act_dim = int(episodes[0].observations.shape[1]), int(episodes[0].actions.shape[1])
    train_eps, val_eps = split_by_trajectory(episodes, pretrain.val_fraction, pretrain.seed)
    sampler = WindowSampler(train_eps, pretrain.horizon, seed=pretrain.seed)
    val_source = [ep for ep in val_eps if ep.length >= pretrain.horizon] or train_eps
    val_obs, val_act = WindowSampler(val_source, pretrain.horizon,
                                     seed=pretrain.seed + 1).sample(pretrain.val_windows)

    torch.manual_seed(pretrain.seed)
    model = SpirlSkillModel(SpirlModelConfig.from_configs(pretrain, spirl, obs_dim, act_dim,
                                                          feature_names))
    model.normalizer.fit(np.concatenate([ep.observations for ep in train_eps]))
    model.train()
    opt = torch.optim.RAdam(model.parameters(), lr=pretrain.lr)
    gen = torch.Generator().manual_seed(pretrain.seed + 2)
    val_gen_seed = pretrain.seed + 3

    @torch.no_grad()
    def validate() -> dict[str, float]:
        model.eval()
        out = model.compute_losses(val_obs, val_act, torch.Generator().manual_seed(val_gen_seed))
        model.train()
        return {k: float(v) for k, v in out.items()}

    sums: dict[str, float] = {}
    count, last_val = 0, {}
    start = time.perf_counter()
    with MetricsLogger(run_dir, stage) as logger, _bar(progress, "pretrain SPiRL",
                                                        pretrain.steps) as advance:
        logger.truncate_after(-1)
        for step in range(pretrain.steps):
            obs, act = sampler.sample(pretrain.batch_size)
            out = model.compute_losses(torch.from_numpy(obs), torch.from_numpy(act), gen)
            for group in opt.param_groups:
                group["lr"] = learning_rate(pretrain, step)
            opt.zero_grad(set_to_none=True)
            out["total"].backward()
            opt.step()
            for key, value in out.items():
                sums[key] = sums.get(key, 0.0) + float(value.detach())
            count += 1
            done = step + 1
            if done % pretrain.log_every == 0 or done == pretrain.steps:
                logger.log(done, {k: v / count for k, v in sums.items()}, prefix="train/")
                sums, count = {}, 0
            if done % pretrain.eval_every == 0 or done == pretrain.steps:
                last_val = validate()
                logger.log(done, last_val, prefix="val/")
            advance(f"recon {float(out['recon'].detach()):.4f}")
    model.eval()
    summary = {"steps": pretrain.steps, "wall_time_s": time.perf_counter() - start,
               "train_episodes": len(train_eps), "val_episodes": len(val_eps),
               **{f"val_{k}": v for k, v in last_val.items()}}
    return model, summary


@contextlib.contextmanager
def _bar(enabled: bool, description: str, total: int) -> Iterator[Callable[[str], None]]:
    """A rich progress bar; yields `advance(info)` (a no-op when disabled)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (TextColumn(description), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
               TextColumn("{task.fields[info]}"))
    with Progress(*columns, disable=not enabled) as bar:
        task = bar.add_task(description, total=total, info="")
        yield lambda info: bar.update(task, advance=1, info=info)


# -- 3. SAC over a tanh-squashed Gaussian --------------------------------------------------------
class SquashedGaussianSAC(nn.Module):
    """SAC with z = scale * tanh(u), twin Q(s, z) MLP critics and a KL (or entropy) regulariser.

    `policy` (copied) initialises the pre-squash Gaussian; `prior` (copied, frozen) is the
    Gaussian p(z|s) of the regulariser d = log pi - log p, or None for d = log pi. `normalize`
    maps raw states to the networks' inputs. Hyperparameters come from `config` (`TrainConfig`:
    learning rates, gamma per transition, tau, alpha_init, critic size, `delta` as the target of
    d, `skill_horizon` as the env steps per transition for the discount of cut-short ones).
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
            [mlp(obs_dim + act_dim, config.critic_hidden, config.critic_layers, 1)
             for _ in range(2)])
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
        """(N, A) actions of the current policy (see `gaussian_act`)."""
        return gaussian_act(self.policy, self.normalize, self.action_scale, obs_raw, mode, rng)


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


# -- 4. glue for the collector, the replay and the training loop ---------------------------------
class ContinuousSelector:
    """Run a continuous policy through the index-based `HierarchicalCollector`.

    The collector (and `evaluate_policy`) calls ``select(obs) -> indices`` and then looks the
    indices up in a codebook it was given. This selector owns an (N, D) table that it passes as
    that codebook: each call writes every env's freshly chosen z (or raw action) into row i and
    returns ``arange(N)``, so env i executes exactly its own row. N must be the env's num_envs.
    """

    def __init__(self, act: Callable[[np.ndarray], np.ndarray], num_envs: int, dim: int):
        self.act = act
        self.table = torch.zeros(num_envs, dim)
        self._rows = np.arange(num_envs)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if len(obs) != len(self._rows):
            raise ValueError(f"ContinuousSelector built for {len(self._rows)} envs got "
                             f"{len(obs)} observations")
        self.table.copy_(torch.as_tensor(self.act(obs), dtype=torch.float32))
        return self._rows


class ActionReplay:
    """`ReplayBuffer` plus a continuous action per transition.

    The buffer's integer `skill` field stores the slot each transition occupies, and the action
    sits in a parallel array at that slot, so sampling, capacity and FIFO order are the
    `ReplayBuffer`'s own.
    """

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, seed: int = 0):
        self.buffer = ReplayBuffer(capacity, obs_dim, seed=seed)
        self.actions = np.zeros((self.buffer.capacity, act_dim), dtype=np.float32)

    def __len__(self) -> int:
        return len(self.buffer)

    def add(self, batch: Batch, actions: np.ndarray) -> None:
        n = len(batch.skill)
        slots = (self.buffer.pos + np.arange(n)) % self.buffer.capacity
        self.actions[slots] = actions
        self.buffer.add(batch.obs, slots, batch.reward, batch.next_obs, batch.terminated,
                        batch.truncated, batch.n_steps)

    def sample(self, batch_size: int) -> tuple[Batch, np.ndarray]:
        batch = self.buffer.sample(batch_size)
        return batch, self.actions[batch.skill]

    def save(self, directory: Path) -> None:
        self.buffer.save(directory)
        save_tensors(directory / "replay_actions.safetensors",
                     {"actions": self.actions[: len(self.buffer)]})

    @classmethod
    def load(cls, directory: Path) -> ActionReplay:
        buffer = ReplayBuffer.load(directory)
        actions = load_tensors(directory / "replay_actions.safetensors", as_numpy=True)["actions"]
        replay = cls(buffer.capacity, buffer.obs_dim, actions.shape[1])
        replay.buffer = buffer
        replay.actions[: len(actions)] = actions
        return replay


class ContinuousLearner:
    """What `train_online` needs, for a `SquashedGaussianSAC` acting through `decode`.

    Modes: warm-up and training both sample from the current policy (prior- or BC-initialised);
    evaluation logs the sampled policy under ``eval/`` and its deterministic version under
    ``eval_deterministic/``.
    """

    warmup_mode = "sample"
    train_mode = "sample"
    eval_modes = {"": "sample", "deterministic": "deterministic"}

    def __init__(self, agent: SquashedGaussianSAC, decode: Callable, horizon: int,
                 replay: ActionReplay):
        self.agent, self.decode, self.horizon, self.replay = agent, decode, horizon, replay

    def selector(self, mode: str, num_envs: int, rng: np.random.Generator
                 ) -> tuple[Selector, torch.Tensor]:
        select = ContinuousSelector(lambda obs: self.agent.act(obs, mode, rng), num_envs,
                                    self.agent.act_dim)
        return select, select.table

    def store(self, batch: Batch, codebook: torch.Tensor) -> None:
        self.replay.add(batch, codebook.numpy()[batch.skill])

    def learn(self, batch_size: int) -> dict[str, float]:
        return self.agent.update(*self.replay.sample(batch_size))

    def policy_state(self) -> dict[str, torch.Tensor]:
        return {k: v.clone() for k, v in self.agent.policy.state_dict().items()}

    def load_policy_state(self, state: dict[str, torch.Tensor]) -> None:
        self.agent.policy.load_state_dict(state)

    def progress_info(self) -> str:
        return f"alpha {float(self.agent.alpha):.3g}"

    def _optimizers(self) -> dict[str, torch.optim.Optimizer]:
        a = self.agent
        return {"policy": a.policy_opt, "critic": a.critic_opt, "alpha": a.alpha_opt}

    def save(self, directory: Path) -> None:
        """Networks, optimisers, the policy's noise generator and the replay (for `--resume`)."""
        save_agent_state(directory, self.agent, self._optimizers(),
                         {"generator": self.agent.generator.get_state()})
        self.replay.save(directory)

    def load(self, directory: Path) -> None:
        extra = load_agent_state(directory, self.agent, self._optimizers())
        self.agent.generator.set_state(extra["generator"])
        self.replay = ActionReplay.load(directory)


# -- policy artifacts ----------------------------------------------------------------------------
_POLICY_FORMAT = "skilltree.gaussian_policy"


def save_policy(prefix: str | Path, policy: GaussianMLP, action_scale: float,
                normalizer: ObsNormalizer | None = None) -> None:
    """Write a (pre-squash) Gaussian policy, its tanh scale and optional normaliser."""
    tensors = {f"policy.{k}": v for k, v in policy.state_dict().items()}
    if normalizer is not None:
        tensors |= {f"normalizer.{k}": v for k, v in normalizer.state_dict().items()}
    save_tensors(f"{prefix}.safetensors", tensors, metadata={"format": _POLICY_FORMAT})
    write_json(f"{prefix}.json", {"format": _POLICY_FORMAT, "spec": policy.spec(),
                                  "action_scale": action_scale,
                                  "has_normalizer": normalizer is not None})


def load_policy(prefix: str | Path) -> tuple[GaussianMLP, float, ObsNormalizer | None]:
    """Read `save_policy` output: (policy, action_scale, normalizer or None)."""
    meta = read_json(f"{prefix}.json")
    if meta.get("format") != _POLICY_FORMAT:
        raise ArtifactError(f"{prefix}.json: not a Gaussian policy (format {meta.get('format')!r})")
    tensors = load_tensors(f"{prefix}.safetensors")
    policy = GaussianMLP(**meta["spec"])
    policy.load_state_dict({k[7:]: v for k, v in tensors.items() if k.startswith("policy.")})
    normalizer = None
    if meta["has_normalizer"]:
        normalizer = ObsNormalizer(policy.in_dim)
        normalizer.load_state_dict({k[11:]: v for k, v in tensors.items()
                                    if k.startswith("normalizer.")})
    return policy.eval(), float(meta["action_scale"]), normalizer


def spirl_train_config(train: TrainConfig, spirl: SpirlConfig, seed: int) -> TrainConfig:
    """Stage 2's SAC settings with SPiRL's target divergence and the run's seed."""
    return replace(train, delta=spirl.delta, seed=seed)
