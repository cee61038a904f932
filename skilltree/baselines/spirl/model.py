"""SPiRL's networks: a Gaussian MLP, an observation normaliser, and `SpirlSkillModel`.

`SpirlSkillModel` is SkillTree's window encoder and closed-loop decoder (both built by
`SkillModel` itself from the same `SkillModelConfig`, so the architecture is identical by
construction), except that the encoder outputs a diagonal Gaussian posterior q(z | window) over
z in R^D regularised by ``kl_weight * KL(q || N(0, I))`` instead of being quantised. A Gaussian
MLP prior p(z | s_0) is trained jointly on ``KL(sg[q] || p)``: the posterior is detached, so, as
in SkillTree, the prior's loss never reaches the encoder.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import nn

from skilltree.baselines.spirl.gaussian import (
    gaussian_kl,
    gaussian_log_prob,
    kl_to_standard_normal,
    squash_log_std,
)
from skilltree.config.baselines import SpirlConfig
from skilltree.config.pretrain import PretrainConfig
from skilltree.errors import ArtifactError
from skilltree.io import read_json, write_json
from skilltree.models.decoder import Conditioning
from skilltree.models.encoder import (
    add_action_statistics,
    dataset_moments,
    encoder_actions,
    fit_action_statistics,
)
from skilltree.models.features import match_features
from skilltree.models.skill_model import (
    SkillModel,
    SkillModelConfig,
    config_dict,
    config_from_json,
    reconstruction_loss,
)
from skilltree.models.slots import binding_slots
from skilltree.rl.critic import mlp
from skilltree.tensorfiles import load_tensors, save_tensors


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
        mean, std = dataset_moments(observations, self.mean.shape[0], self.eps, "observations")
        self.mean.copy_(mean)
        self.std.copy_(std)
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
    action_norm: Literal["none", "std"] = SkillModelConfig.action_norm
    """Actions standardised for the encoder and the reconstruction loss, as in Stage 1."""
    feature_names: tuple[str, ...] | None = None
    """Observation feature names (kept for reports)."""
    decoder_features: tuple[str, ...] | None = None
    """Names of the observation features the decoder reads (None = all), as in Stage 1."""
    decoder_conditioning: Conditioning = "concat"
    """How the decoder reads the code, as in Stage 1."""
    decoder_slots: tuple[tuple[str, ...], ...] | None = None
    """The object bindings the decoder attends over (None = none), as in Stage 1."""

    @classmethod
    def from_configs(cls, pretrain: PretrainConfig, spirl: SpirlConfig, obs_dim: int,
                     act_dim: int, feature_names: Sequence[str] | None) -> SpirlModelConfig:
        return cls(obs_dim=obs_dim, act_dim=act_dim, latent_dim=pretrain.latent_dim,
                   horizon=pretrain.horizon, encoder=pretrain.encoder,
                   encoder_hidden=pretrain.encoder_hidden, decoder_hidden=pretrain.decoder_hidden,
                   decoder_layers=pretrain.decoder_layers, decoder_norm=pretrain.decoder_norm,
                   prior_hidden=spirl.prior_hidden, prior_layers=spirl.prior_layers,
                   kl_weight=spirl.kl_weight, action_norm=pretrain.action_norm,
                   feature_names=None if feature_names is None else tuple(feature_names),
                   decoder_features=None if pretrain.decoder_features is None else
                   match_features(pretrain.decoder_features, feature_names,
                                  "pretrain.decoder_features"),
                   decoder_conditioning=pretrain.decoder_conditioning,
                   decoder_slots=binding_slots(feature_names, "pretrain.decoder_slots")
                   if pretrain.decoder_slots else None)

    def skill_model_config(self, latent_dim: int) -> SkillModelConfig:
        """The Stage-1 config whose encoder/decoder modules this model reuses."""
        return SkillModelConfig(
            obs_dim=self.obs_dim, act_dim=self.act_dim, num_skills=2, latent_dim=latent_dim,
            horizon=self.horizon, encoder=self.encoder, encoder_hidden=self.encoder_hidden,
            decoder_hidden=self.decoder_hidden, decoder_layers=self.decoder_layers,
            decoder_norm=self.decoder_norm, prior_depth=1, feature_names=self.feature_names,
            decoder_features=self.decoder_features,
            decoder_conditioning=self.decoder_conditioning,
            decoder_slots=self.decoder_slots,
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
        stage1 = config.skill_model_config(d)
        self.decoder = SkillModel(stage1).decoder
        self.prior = GaussianMLP(config.obs_dim, d, config.prior_hidden, config.prior_layers)
        self.normalizer = ObsNormalizer(config.obs_dim)
        add_action_statistics(self, config.act_dim, config.action_norm)

    @torch.no_grad()
    def fit_normalization(self, observations: np.ndarray, actions: np.ndarray) -> None:
        """Observation statistics, and with `action_norm='std'` those of the actions clipped to
        [-1, 1], from the training data (the same statistics Stage 1's model takes)."""
        self.normalizer.fit(observations)
        if self.config.action_norm == "std":
            fit_action_statistics(self, actions, self.config.act_dim, self.normalizer.eps)

    def normalize_obs(self, obs: torch.Tensor | np.ndarray) -> torch.Tensor:
        return self.normalizer(obs)

    def encode(self, obs_win: torch.Tensor, act_win: torch.Tensor
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior (mean, log_std), each (B, D), from (B, >= h, obs) states, (B, h, act)."""
        act_win = encoder_actions(self, act_win, self.config.action_norm)
        obs = self.normalize_obs(obs_win)[:, : act_win.shape[1]]
        mean, raw = self.encoder(torch.cat([obs, act_win], dim=-1)).chunk(2, dim=-1)
        return mean, squash_log_std(raw)

    def decode(self, obs_raw: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """pi_l(s, z): (N, act_dim) actions in [-1, 1] (same form as `SkillModel.decode`)."""
        return torch.tanh(self.decoder(self.normalize_obs(obs_raw), z))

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
        recon = reconstruction_loss(pred, act_win.reshape(b * h, -1).clamp(-1.0, 1.0),
                                    self.act_std if self.config.action_norm == "std" else None)
        kl = kl_to_standard_normal(mean, log_std).mean()
        prior_mean, prior_log_std = self.prior(self.normalize_obs(obs_win[:, 0]).detach())
        prior_kl = gaussian_kl(mean.detach(), log_std.detach(), prior_mean, prior_log_std).mean()
        total = recon + self.config.kl_weight * kl + prior_kl
        return {"total": total, "recon": recon, "kl": kl, "prior_kl": prior_kl}

    def save(self, prefix: str | Path) -> None:
        save_tensors(f"{prefix}.safetensors", self.state_dict(), metadata={"format": _MODEL_FORMAT})
        write_json(f"{prefix}.json", {"format": _MODEL_FORMAT, "config": config_dict(self.config)})

    @classmethod
    def load(cls, prefix: str | Path) -> SpirlSkillModel:
        meta = read_json(f"{prefix}.json")
        if meta.get("format") != _MODEL_FORMAT:
            raise ArtifactError(f"{prefix}.json: not a SPiRL skill model "
                                f"(format {meta.get('format')!r})")
        model = cls(SpirlModelConfig(**config_from_json(meta["config"], SpirlModelConfig)))
        try:
            model.load_state_dict(load_tensors(f"{prefix}.safetensors"), strict=True)
        except RuntimeError as exc:
            raise ArtifactError(f"{prefix}.safetensors: weights do not match the config "
                                f"({str(exc).splitlines()[0]})") from None
        return model.eval()
