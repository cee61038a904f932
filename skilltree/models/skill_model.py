"""The discrete skill model of Stage 1: window encoder, VQ codebook, closed-loop decoder, prior.

- Encoder q(s_{t:t+h}, a_{t:t+h}) -> z_e in R^D over the h steps cat(s_t, a_t) of a window
  (or a longer context, `encoder_steps`): a flat MLP by default, or the authors' LSTM
  (`skilltree.models.encoder`; the MLP does better in the closed-loop check, per step and per
  second; docs/design.md, "Where we depart from the authors' code").
- Codebook of K codes in R^D, nearest-code quantisation, straight-through gradient.
- Decoder = low-level policy pi_l(a_t | s_t, z): an MLP applied at EVERY step to cat(s_t, z)
  (closed loop), with a tanh output, in training and in execution alike (the authors' code
  trained without tanh and executed with it).
- Skill prior p(k | s_t): a soft decision tree over the window's first state, trained by cross
  entropy to the encoder's (detached) index.

Observations are standardised with the dataset's mean and std, stored as buffers so every later
stage (RL, distillation) applies exactly the same transform through `normalize_obs`. The prior
and the decoder see normalised states; `decode` and the other public methods take RAW states.

Files: `save(prefix)` writes `<prefix>.safetensors` (weights and normalisation buffers) and
`<prefix>.json` (the config); `SkillModel.load(prefix)` rebuilds it. Nothing is pickled.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from skilltree.config.pretrain import PretrainConfig
from skilltree.errors import ArtifactError
from skilltree.io import read_json, write_json
from skilltree.models import vq
from skilltree.models.decoder import Conditioning, SkillDecoder
from skilltree.models.encoder import (
    add_action_statistics,
    dataset_moments,
    encoder_actions,
    fit_action_statistics,
    make_encoder,
)
from skilltree.models.features import feature_indices, match_features
from skilltree.models.slots import binding_slots
from skilltree.models.soft_tree import SoftDecisionTree
from skilltree.tensorfiles import load_tensors, save_tensors

_FORMAT = "skilltree.skill_model"
_VERSION = 1


@dataclass(frozen=True)
class SkillModelConfig:
    """Architecture of the skill model; `obs_dim`/`act_dim` come from the dataset."""

    obs_dim: int = 0
    """Observation dimension (0 = not set yet; `pretrain` fills it from the data)."""
    act_dim: int = 0
    """Action dimension (0 = not set yet; `pretrain` fills it from the data)."""
    num_skills: int = 16
    """K, the codebook size (paper: 16 for Kitchen and Office, 8 for CALVIN)."""
    latent_dim: int = 10
    """D, the dimension of a skill embedding (paper: 10)."""
    horizon: int = 10
    """h, actions per skill window and env steps per skill in execution (paper: 10)."""
    encoder: Literal["lstm", "mlp"] = "mlp"
    """Window encoder: a flat 'mlp' over the h steps (default: better in the closed-loop check
    and cheaper per step) or 'lstm' (authors' code: Linear, one LSTM layer, then 2 Linear)."""
    encoder_hidden: int = 128
    """Width of the encoder (LSTM hidden size / MLP width)."""
    encoder_steps: int = 0
    """Steps the encoder reads from a window's start; 0 = h (`encoder_window`)."""
    decode_context: bool = False
    """Train the decoder on the whole encoder window, not only its first h steps."""
    effect_weight: float = 0.0
    """Weight of the effect loss (the state change over the encoder window from the first
    state and the code); 0 = no effect head."""
    effect_features: tuple[str, ...] | None = None
    """Names of the features whose change the effect head predicts, in observation order;
    None = all."""
    decoder_hidden: int = 128
    """Width of each decoder hidden layer (authors' code: 128)."""
    decoder_layers: int = 5
    """Number of decoder hidden layers (authors' code: 5)."""
    decoder_norm: Literal["layer", "batch", "none"] = "layer"
    """Normalisation in the decoder. 'layer' (default) acts the same on a batch of 1 env and of
    1280 training rows; 'batch' (the authors' BatchNorm) differs between train and eval mode."""
    prior_depth: int = 6
    """Depth of the soft-decision-tree skill prior (paper: 6, i.e. 64 leaves)."""
    beta: float = 0.25
    """Weight of the commitment loss (paper: 0.25)."""
    norm_eps: float = 1e-4
    """A feature whose dataset std is below this is treated as constant: centred, divided by 1
    (dividing by a near-zero std would blow up any state that differs from the data)."""
    obs_clip: float | None = 10.0
    """Normalised states are clipped to [-obs_clip, obs_clip] (None: no clip), as Gymnasium's
    NormalizeObservation / SB3's VecNormalize do. Every stage reads states through this model's
    normalisation, so the decoder, prior, policy, critic and distillation all see the same
    clipped values. Why: RL visits states the play data never shows (a tipped kettle on Franka
    Kitchen), and a critic extrapolating that far from the data diverges (docs/design.md,
    "Critic stability: clipped states and layer norm"). Play data within the clip is unchanged."""
    action_norm: Literal["none", "std"] = "none"
    """'std': the encoder reads actions standardised with the dataset's per-dimension mean and
    std, and the reconstruction error of each action dimension is divided by its variance, so a
    wide-ranged dimension (a binary gripper) does not dominate what the codes encode. 'none':
    raw actions (the paper). The decoder's output is a raw action either way."""
    feature_names: tuple[str, ...] | None = None
    """Names of the observation features (used by the prior's explanations)."""
    decoder_features: tuple[str, ...] | None = None
    """Names of the observation features the decoder reads, in observation order; None = all.
    The encoder and the prior always read the whole state."""
    decoder_conditioning: Conditioning = "concat"
    """How the decoder reads the code: 'concat' (the paper) or 'bilinear' (also a
    code-dependent linear map of the state; `skilltree.models.decoder`)."""
    decoder_slots: tuple[tuple[str, ...], ...] | None = None
    """Feature names of the object bindings the decoder attends over, chosen by the code
    (`skilltree.models.slots`); None = no attention."""

    @classmethod
    def from_pretrain(cls, config: PretrainConfig, obs_dim: int, act_dim: int,
                      feature_names: Sequence[str] | None) -> SkillModelConfig:
        """The architecture part of a Stage-1 config, with the data's dimensions."""
        return cls(
            obs_dim=obs_dim,
            act_dim=act_dim,
            num_skills=config.num_skills,
            latent_dim=config.latent_dim,
            horizon=config.horizon,
            encoder=config.encoder,
            encoder_hidden=config.encoder_hidden,
            encoder_steps=config.encoder_steps,
            decode_context=config.decode_context,
            effect_weight=config.effect_weight,
            effect_features=None if config.effect_features is None else match_features(
                config.effect_features, feature_names, "pretrain.effect_features"),
            decoder_hidden=config.decoder_hidden,
            decoder_layers=config.decoder_layers,
            decoder_norm=config.decoder_norm,
            prior_depth=config.prior_depth,
            obs_clip=config.obs_clip,
            beta=config.beta,
            action_norm=config.action_norm,
            feature_names=None if feature_names is None else tuple(feature_names),
            decoder_features=None if config.decoder_features is None else match_features(
                config.decoder_features, feature_names, "pretrain.decoder_features"),
            decoder_conditioning=config.decoder_conditioning,
            decoder_slots=binding_slots(feature_names, "pretrain.decoder_slots")
            if config.decoder_slots else None,
        )

    @classmethod
    def preset(cls, env_family: str, **overrides: Any) -> SkillModelConfig:
        """The paper's per-environment defaults (`SKILL_MODEL_PRESETS`), with overrides."""
        if env_family not in SKILL_MODEL_PRESETS:
            valid = ", ".join(sorted(SKILL_MODEL_PRESETS))
            raise ValueError(f"no skill-model preset for {env_family!r}; valid: {valid}")
        return cls(**{**SKILL_MODEL_PRESETS[env_family], **overrides})

    def validate(self) -> SkillModelConfig:
        if self.obs_dim < 1 or self.act_dim < 1:
            raise ValueError(
                f"obs_dim and act_dim must be set (got {self.obs_dim}, {self.act_dim})"
            )
        if self.num_skills < 2 or self.latent_dim < 1 or self.horizon < 1:
            raise ValueError("num_skills must be >= 2, latent_dim and horizon >= 1")
        if self.encoder_steps and self.encoder_steps < self.horizon:
            raise ValueError(f"encoder_steps must be 0 or >= horizon={self.horizon}, "
                             f"got {self.encoder_steps}")
        if self.effect_weight < 0:
            raise ValueError(f"effect_weight must be >= 0, got {self.effect_weight}")
        if self.action_norm not in ("none", "std"):
            raise ValueError(f"action_norm must be 'none' or 'std', got {self.action_norm!r}")
        if self.feature_names is not None and len(self.feature_names) != self.obs_dim:
            raise ValueError(
                f"feature_names has {len(self.feature_names)} names, obs_dim is {self.obs_dim}"
            )
        if self.decoder_features is not None:
            if self.feature_names is None or not self.decoder_features:
                raise ValueError("decoder_features needs feature_names and at least one name")
            feature_indices(self.decoder_features, self.feature_names)
        if self.effect_features is not None:
            if self.feature_names is None or not self.effect_features:
                raise ValueError("effect_features needs feature_names and at least one name")
            feature_indices(self.effect_features, self.feature_names)
        return self

    @property
    def encoder_window(self) -> int:
        """Actions per window the encoder reads (h unless `encoder_steps` says more)."""
        return self.encoder_steps or self.horizon

    @property
    def decoder_window(self) -> int:
        """Steps per window on which the decoder is trained (h unless `decode_context`)."""
        return self.encoder_window if self.decode_context else self.horizon

    def decoder_slot_indices(self) -> list[list[int]] | None:
        """Positions of each attention slot's features in the observation; None = no slots."""
        if self.decoder_slots is None:
            return None
        return [feature_indices(slot, self.feature_names or ()) for slot in self.decoder_slots]

    def effect_indices(self) -> list[int] | None:
        """Positions of the effect head's target features; None = all of them."""
        if self.effect_features is None:
            return None
        return feature_indices(self.effect_features, self.feature_names or ())

    def decoder_obs_indices(self) -> list[int] | None:
        """Positions of the decoder's features in the observation; None = all of them."""
        if self.decoder_features is None:
            return None
        return feature_indices(self.decoder_features, self.feature_names or ())


def config_dict(config: Any) -> dict[str, Any]:
    """A model config as written to its JSON file: `encoder_steps`, `decode_context`,
    `effect_weight`, `effect_features`, `decoder_features`, `decoder_conditioning` and
    `decoder_slots` only when not at their defaults, so a model of the default architecture is
    written exactly as before the options existed."""
    out = asdict(config)
    for key, default in _OMITTED_AT_DEFAULT:
        if key in out and out[key] == default:  # SPiRL's config has only some of them
            out.pop(key)
    return out


_OMITTED_AT_DEFAULT = (("encoder_steps", 0), ("decode_context", False), ("effect_weight", 0.0),
                       ("effect_features", None), ("decoder_features", None),
                       ("decoder_conditioning", "concat"), ("decoder_slots", None))
"""(field, default) of the model-file fields written only when not at their defaults."""


def config_from_json(stored: dict[str, Any], config_cls: type) -> dict[str, Any]:
    """The fields of `config_cls` in a model file's config (`config_dict`'s output), the name
    lists back as the tuples the frozen config holds (JSON has only lists)."""
    known = {f.name for f in fields(config_cls)}
    raw = {k: v for k, v in stored.items() if k in known}
    for key in ("feature_names", "decoder_features", "effect_features"):
        if raw.get(key) is not None:
            raw[key] = tuple(raw[key])
    if raw.get("decoder_slots") is not None:
        raw["decoder_slots"] = tuple(tuple(slot) for slot in raw["decoder_slots"])
    return raw


SKILL_MODEL_PRESETS: dict[str, dict[str, Any]] = {
    "minikitchen": {"num_skills": 16, "latent_dim": 10, "horizon": 10},
    "kitchen": {"num_skills": 16, "latent_dim": 10, "horizon": 10},
    "office": {"num_skills": 16, "latent_dim": 10, "horizon": 10},
    "calvin": {"num_skills": 8, "latent_dim": 10, "horizon": 10},
}
"""Paper values per environment family (K = 16 Kitchen/Office, 8 CALVIN; D = 10, h = 10)."""


class SkillLosses(NamedTuple):
    """One batch's Stage-1 losses and the quantities the training loop logs."""

    total: torch.Tensor
    """recon + codebook + beta * commitment + prior_ce (+ effect_weight * effect); the prior's
    term reaches only the prior."""
    recon: torch.Tensor
    """Mean squared action error of the decoder over the window's `decoder_window` steps."""
    codebook: torch.Tensor
    commitment: torch.Tensor
    """Unweighted commitment term (`total` multiplies it by beta)."""
    prior_ce: torch.Tensor
    prior_acc: torch.Tensor
    """Fraction of windows whose prior argmax equals the encoder's index."""
    z_e: torch.Tensor
    """(B, D) encoder outputs (for dead-code revival)."""
    indices: torch.Tensor
    """(B,) long code indices."""
    effect: torch.Tensor | None = None
    """Mean squared error of the predicted state change (None without an effect head)."""


def reconstruction_loss(pred: torch.Tensor, target: torch.Tensor,
                        act_std: torch.Tensor | None = None) -> torch.Tensor:
    """Mean squared action error over rows and dimensions; with `act_std` (act_dim,) each
    dimension's error is divided by its variance (the error of standardised actions)."""
    if act_std is None:
        return F.mse_loss(pred, target)  # the same kernel as before the option, bit for bit
    return (((pred - target) / act_std) ** 2).mean()


class SkillModel(nn.Module):
    """VQ skill model. Public API used by later stages (all inputs are RAW observations):

    `codebook` (K, D) parameter; `prior` (SoftDecisionTree over NORMALISED observations);
    `normalize_obs`; `decode(obs, z) -> action in [-1, 1]`; `encode`, `quantize`, `skill_index`;
    `prior_log_probs(obs)`; `save` / `load`.
    """

    def __init__(self, config: SkillModelConfig):
        super().__init__()
        self.config = config.validate()
        c = config
        self.register_buffer("obs_mean", torch.zeros(c.obs_dim))
        self.register_buffer("obs_std", torch.ones(c.obs_dim))
        add_action_statistics(self, c.act_dim, c.action_norm)
        step_dim = c.obs_dim + c.act_dim
        self.encoder = make_encoder(c.encoder, step_dim, c.encoder_window, c.encoder_hidden,
                                    c.latent_dim)
        # Small uniform init as in the VQ-VAE reference code; `pretrain` re-initialises the codes
        # from encoder outputs of the first batch, so this only matters for untrained models.
        self.codebook = nn.Parameter(
            torch.empty(c.num_skills, c.latent_dim).uniform_(
                -1.0 / c.num_skills, 1.0 / c.num_skills
            )
        )
        self.decoder = SkillDecoder(c.obs_dim, c.latent_dim, c.act_dim, c.decoder_hidden,
                                    c.decoder_layers, c.decoder_norm, c.decoder_obs_indices(),
                                    c.decoder_conditioning, c.decoder_slot_indices())
        self.prior = SoftDecisionTree(
            c.obs_dim, c.num_skills, depth=c.prior_depth, feature_names=c.feature_names
        )
        if c.effect_weight > 0:  # only then, so models without it keep loading strictly
            self.effect_index = c.effect_indices()
            out_dim = c.obs_dim if self.effect_index is None else len(self.effect_index)
            self.effect_head = nn.Sequential(
                nn.Linear(c.obs_dim + c.latent_dim, c.decoder_hidden), nn.LeakyReLU(0.2),
                nn.Linear(c.decoder_hidden, c.decoder_hidden), nn.LeakyReLU(0.2),
                nn.Linear(c.decoder_hidden, out_dim),
            )

    # -- normalisation --------------------------------------------------------------------------
    @torch.no_grad()
    def set_normalization(
        self,
        observations: np.ndarray | torch.Tensor,
        actions: np.ndarray | torch.Tensor | None = None,
    ) -> SkillModel:
        """Set the observation mean/std from (N, obs_dim) dataset states (float64 statistics),
        and, with `action_norm='std'` (where they are required), the action mean/std from
        (M, act_dim) dataset actions clipped to [-1, 1] as the model reads them."""
        eps = self.config.norm_eps
        mean, std = dataset_moments(observations, self.config.obs_dim, eps, "observations")
        self.obs_mean.copy_(mean)
        self.obs_std.copy_(std)
        if self.config.action_norm == "std":
            if actions is None:
                raise ValueError("action_norm='std' needs the dataset's actions")
            fit_action_statistics(self, actions, self.config.act_dim, eps)
        return self

    def normalize_obs(self, obs: torch.Tensor) -> torch.Tensor:
        """(obs - mean) / std with the dataset statistics; any leading shape, last dim obs_dim."""
        obs = torch.as_tensor(obs, dtype=self.obs_mean.dtype)
        if obs.shape[-1] != self.config.obs_dim:
            raise ValueError(
                f"observation last dim {obs.shape[-1]} != obs_dim {self.config.obs_dim}"
            )
        z = (obs - self.obs_mean) / self.obs_std
        clip = self.config.obs_clip
        return z if clip is None else z.clamp(-clip, clip)

    # -- the VQ-VAE pieces ----------------------------------------------------------------------
    def encode(self, obs_win: torch.Tensor, act_win: torch.Tensor) -> torch.Tensor:
        """z_e (B, D) from (B, >= h', obs_dim) raw states and (B, h', act_dim) actions.

        Only the first h' states are used (the state after the last action is not an input);
        with `encoder_steps` set, windows must hold at least that many actions and the encoder
        reads the first `encoder_window`. Actions are clipped to [-1, 1], the range environments
        execute.
        """
        if self.config.encoder_steps:
            if act_win.shape[1] < self.config.encoder_steps:
                raise ValueError(f"the encoder reads {self.config.encoder_steps} steps per "
                                 f"window, got {act_win.shape[1]}")
            act_win = act_win[:, : self.config.encoder_steps]
        act_win = encoder_actions(self, act_win, self.config.action_norm)
        steps = act_win.shape[1]
        obs = self.normalize_obs(obs_win)[:, :steps]
        if obs.shape[1] != steps:
            raise ValueError(f"need at least {steps} states per window, got {obs.shape[1]}")
        return self.encoder(torch.cat([obs, act_win], dim=-1))

    def quantize(self, z_e: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(z_q with straight-through gradient to z_e, (B,) long code index)."""
        idx = vq.nearest_code(z_e, self.codebook)
        return vq.straight_through(z_e, self.codebook[idx]), idx

    @torch.no_grad()
    def skill_index(self, obs_win: torch.Tensor, act_win: torch.Tensor) -> torch.Tensor:
        """(B,) long index of the nearest code to each window's encoding."""
        return vq.nearest_code(self.encode(obs_win, act_win), self.codebook)

    def decode(self, obs_raw: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """pi_l(s, z): (N, act_dim) actions in [-1, 1] from (N, obs_dim) raw states, (N, D) z
        (the decoder reads the state's `decoder_features` only)."""
        return torch.tanh(self.decoder(self.normalize_obs(obs_raw), z))

    def prior_log_probs(self, obs_raw: torch.Tensor) -> torch.Tensor:
        """log p(k | s), (N, K), from raw states (normalised here, as the prior expects)."""
        return self.prior.log_probs(self.normalize_obs(obs_raw))

    # -- training objective ---------------------------------------------------------------------
    def compute_losses(
        self,
        obs_win: torch.Tensor,
        act_win: torch.Tensor,
        decoder_steps: torch.Tensor | None = None,
    ) -> SkillLosses:
        """Stage-1 losses on a batch of windows, (B, c+1, obs_dim) states and (B, c, act_dim)
        actions, c = `encoder_window` (h unless the encoder reads further); the decoder is
        scored on the first `decoder_window` steps (h, or all c with `decode_context`).

        `decoder_steps` (B, m) long, optional: score the decoder on these m steps of each window
        instead of all h (an unbiased estimate of the same mean action error; consecutive steps
        of a window are nearly redundant, so more windows with fewer steps each learn more per
        unit of compute).

        Action targets are clipped to the tanh range [-1, 1] (environments clip actions anyway).
        The prior's input is a data state and its target a detached index, so its cross entropy
        has no path into the encoder or the codebook.
        """
        obs_win = torch.as_tensor(obs_win, dtype=self.obs_mean.dtype)
        act_win = torch.as_tensor(act_win, dtype=self.obs_mean.dtype)
        b, h = act_win.shape[0], self.config.decoder_window
        z_e = self.encode(obs_win, act_win)
        z_q_st, idx = self.quantize(z_e)
        z_q = self.codebook[idx]
        obs_steps, act_steps = obs_win[:, :h], act_win[:, :h]
        if decoder_steps is not None:
            rows = torch.arange(b)[:, None]
            obs_steps, act_steps = obs_steps[rows, decoder_steps], act_win[rows, decoder_steps]
        m = act_steps.shape[1]
        z_steps = z_q_st[:, None, :].expand(b, m, z_q_st.shape[-1]).reshape(b * m, -1)
        pred = self.decode(obs_steps.reshape(b * m, -1), z_steps)
        recon = reconstruction_loss(pred, act_steps.reshape(b * m, -1).clamp(-1.0, 1.0),
                                    self.act_std if self.config.action_norm == "std" else None)
        cb, commit = vq.codebook_loss(z_e, z_q), vq.commitment_loss(z_e, z_q)
        target = idx.detach()
        log_p = self.prior_log_probs(obs_win[:, 0].detach())
        prior_ce = F.nll_loss(log_p, target)
        prior_acc = (log_p.argmax(1) == target).float().mean()
        total = recon + cb + self.config.beta * commit + prior_ce
        effect = None
        if self.config.effect_weight > 0:
            effect = self.effect_loss(obs_win, z_q_st)
            total = total + self.config.effect_weight * effect
        return SkillLosses(total, recon, cb, commit, prior_ce, prior_acc.detach(), z_e, idx,
                           effect)

    def effect_loss(self, obs_win: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """MSE of the effect head's prediction, from (s_0, z), of the normalised state change
        s_c - s_0 over the encoder window (c = `encoder_window`; obs_win holds >= c + 1 states)
        in the `effect_features`."""
        c = self.config.encoder_window
        first, last = self.normalize_obs(obs_win[:, 0]), self.normalize_obs(obs_win[:, c])
        pred = self.effect_head(torch.cat([first, z], -1))
        change = last - first
        return F.mse_loss(pred, change if self.effect_index is None
                          else change[:, self.effect_index])

    # -- files ----------------------------------------------------------------------------------
    def save(self, path_prefix: str | Path) -> None:
        """Write `<prefix>.safetensors` (weights, normalisation) and `<prefix>.json` (config)."""
        prefix = str(path_prefix)
        save_tensors(prefix + ".safetensors", self.state_dict(), metadata={"format": _FORMAT})
        write_json(
            prefix + ".json",
            {"format": _FORMAT, "version": _VERSION, "config": config_dict(self.config)},
        )

    @classmethod
    def load(cls, path_prefix: str | Path) -> SkillModel:
        """Rebuild a model written by `save`, with identical predictions (in eval mode)."""
        prefix = str(path_prefix)
        meta = read_json(prefix + ".json")
        if meta.get("format") != _FORMAT or meta.get("version") != _VERSION:
            raise ArtifactError(
                f"{prefix}.json: not a skilltree skill model (format "
                f"{meta.get('format')!r}, version {meta.get('version')!r})"
            )
        raw = config_from_json(meta["config"], SkillModelConfig)
        raw.setdefault("obs_clip", None)  # written before the clip existed: trained without it
        model = cls(SkillModelConfig(**raw))
        state = load_tensors(prefix + ".safetensors")
        try:
            model.load_state_dict(state, strict=True)
        except RuntimeError as exc:
            first = str(exc).splitlines()[0]
            raise ArtifactError(
                f"{prefix}.safetensors: weights do not match the config ({first})"
            ) from None
        return model.eval()
