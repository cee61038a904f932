"""VQ-SPiRL: SkillTree's discrete VQ skills with an MLP skill prior and an MLP high-level policy.

The ablation that isolates the tree: skills, decoder, codebook fine-tuning and the discrete SAC
(exact expectations over the K skills, KL(pi || prior) toward delta = 1.5) are SkillTree's own;
only the prior and the policy are MLPs instead of soft decision trees.

- Skills: the Stage-1 `SkillModel` (the runner reuses a finished SkillTree pretrain of the same
  configuration, or runs that stage itself).
- Prior: `MLPSkillPrior` p(k | s_0), fitted after Stage 1 by cross-entropy to the frozen
  encoder's code index of every training window (same trajectory split as Stage 1). In Stage 1
  the tree prior's loss never reaches the encoder either, so the objective is the same; the
  labels are those of the final encoder rather than of the encoder as it trained.
- Policy and learner: `SkillSAC(model, config, prior=mlp_prior)`: the frozen prior and the
  initial policy are copies of the MLP prior (`SkillSAC` only needs ``log_probs`` from them, and
  the selectors only ``probs``). Everything else (critics, codebook fine-tuning and its trust
  region, the update) is the same code as SkillTree's.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from skilltree.config.baselines import VQSpirlConfig
from skilltree.data.episode import Episode
from skilltree.data.windows import split_by_trajectory
from skilltree.errors import ArtifactError, DatasetError
from skilltree.io import read_json, write_json
from skilltree.models.skill_model import SkillModel
from skilltree.pretrain import PretrainConfig, window_labels
from skilltree.rl.critic import mlp
from skilltree.runs import MetricsLogger, RunDir
from skilltree.tensorfiles import load_tensors, save_tensors

_PRIOR_FORMAT = "skilltree.mlp_skill_prior"


class MLPSkillPrior(nn.Module):
    """p(k | s) = softmax(MLP(s)) over NORMALISED states, with the tree's probability interface.

    Implements what `SkillSAC` and `tree_selector` call on a tree: ``in_features``,
    ``n_classes``, ``log_probs(x)`` and ``probs(x)``, each (B, K).
    """

    def __init__(self, in_features: int, n_classes: int, hidden: int = 256, layers: int = 3):
        super().__init__()
        self.in_features, self.n_classes = int(in_features), int(n_classes)
        self.hidden, self.layers = int(hidden), int(layers)
        self.net = mlp(in_features, hidden, layers, n_classes)

    def log_probs(self, x: torch.Tensor) -> torch.Tensor:
        return F.log_softmax(self.net(torch.as_tensor(x, dtype=torch.float32)), dim=-1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.log_probs(x)

    def probs(self, x: torch.Tensor) -> torch.Tensor:
        return self.log_probs(x).exp()

    # -- files ------------------------------------------------------------------------------------
    def save(self, prefix: str | Path) -> None:
        save_tensors(f"{prefix}.safetensors", self.state_dict(), metadata={"format": _PRIOR_FORMAT})
        write_json(f"{prefix}.json", {"format": _PRIOR_FORMAT, "in_features": self.in_features,
                                      "n_classes": self.n_classes, "hidden": self.hidden,
                                      "layers": self.layers})

    @classmethod
    def load(cls, prefix: str | Path) -> MLPSkillPrior:
        meta = read_json(f"{prefix}.json")
        if meta.get("format") != _PRIOR_FORMAT:
            raise ArtifactError(f"{prefix}.json: not an MLP skill prior "
                                f"(format {meta.get('format')!r})")
        net = cls(meta["in_features"], meta["n_classes"], meta["hidden"], meta["layers"])
        net.load_state_dict(load_tensors(f"{prefix}.safetensors"))
        return net.eval()


def fit_mlp_prior(model: SkillModel, episodes: Sequence[Episode], config: VQSpirlConfig,
                  pretrain: PretrainConfig, run_dir: RunDir, seed: int,
                  stage: str = "prior") -> tuple[MLPSkillPrior, dict[str, Any]]:
    """Fit p(k|s_0) to the frozen encoder's indices; report held-out accuracy (and the tree's).

    The train/validation split is Stage 1's (`pretrain.val_fraction`, `pretrain.seed`), so the
    held-out windows were never seen by the encoder either.
    """
    model.eval()
    train_eps, val_eps = split_by_trajectory(episodes, pretrain.val_fraction, pretrain.seed)
    if not any(ep.length >= model.config.horizon for ep in train_eps):
        raise DatasetError("fit_mlp_prior: no training episode holds a full window")
    x_raw, y = window_labels(model, train_eps)
    x = model.normalize_obs(torch.from_numpy(x_raw)).detach()
    y_t = torch.from_numpy(y)
    val = None
    if any(ep.length >= model.config.horizon for ep in val_eps):
        vx_raw, vy = window_labels(model, val_eps)
        val = (model.normalize_obs(torch.from_numpy(vx_raw)).detach(), torch.from_numpy(vy))

    torch.manual_seed(seed)
    prior = MLPSkillPrior(model.config.obs_dim, model.config.num_skills, config.prior_hidden,
                          config.prior_layers)
    opt = torch.optim.Adam(prior.parameters(), lr=config.prior_lr)
    rng = np.random.default_rng(seed)
    log_every = max(1, pretrain.log_every)
    with MetricsLogger(run_dir, stage) as logger:
        logger.truncate_after(-1)
        ce_sum, acc_sum, n = 0.0, 0.0, 0
        for step in range(config.prior_steps):
            idx = torch.from_numpy(rng.integers(0, len(y), size=config.prior_batch_size))
            log_p = prior.log_probs(x[idx])
            loss = F.nll_loss(log_p, y_t[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            ce_sum += float(loss.detach())
            acc_sum += float((log_p.argmax(1) == y_t[idx]).float().mean())
            n += 1
            if (step + 1) % log_every == 0 or step + 1 == config.prior_steps:
                logger.log(step + 1, {"ce": ce_sum / n, "acc": acc_sum / n}, prefix="train/")
                ce_sum, acc_sum, n = 0.0, 0.0, 0
        report: dict[str, Any] = {"train_windows": int(len(y)), "steps": config.prior_steps,
                                  "codes_in_labels": int(np.unique(y).size)}
        splits = [("train", x, y_t)] + ([("val", *val)] if val is not None else [])
        with torch.no_grad():
            for name, vx, vy in splits:
                log_p = prior.log_probs(vx)
                report[f"{name}_ce"] = float(F.nll_loss(log_p, vy))
                report[f"{name}_acc"] = float((log_p.argmax(1) == vy).float().mean())
                report[f"tree_prior_{name}_acc"] = float(
                    (model.prior.log_probs(vx).argmax(1) == vy).float().mean())
            logger.log(config.prior_steps, {k: v for k, v in report.items()
                                            if k.endswith(("_ce", "_acc"))}, prefix="final/")
    return prior.eval(), report


VQ_EVAL_MODES = {"": "sample", "greedy": "argmax"}
"""VQ-SPiRL's evaluation modes for `skilltree.rl.sac.SkillSACLearner`: the MLP policy's samples
(``eval/``) and its most likely skill (``eval_greedy/``)."""
