"""Stage 1's validation metrics on a fixed set of windows (losses, prior accuracy, code usage)."""

from __future__ import annotations

import numpy as np
import torch

from skilltree.models import vq
from skilltree.models.skill_model import SkillModel


@torch.no_grad()
def evaluate_windows(
    model: SkillModel, obs: np.ndarray, act: np.ndarray, chunk: int = 1024
) -> dict[str, float]:
    """Mean losses, prior accuracy, codes used and perplexity over a fixed set of windows.

    Chunked so a large validation set fits in memory; the model's train/eval mode is restored.
    """
    was_training = model.training
    model.eval()
    sums: dict[str, float] = {}
    indices = []
    for lo in range(0, obs.shape[0], chunk):
        out = model.compute_losses(
            torch.from_numpy(obs[lo : lo + chunk]), torch.from_numpy(act[lo : lo + chunk])
        )
        n = out.indices.shape[0]
        for key in ("recon", "codebook", "commitment", "prior_ce", "prior_acc", "effect"):
            if getattr(out, key) is not None:
                sums[key] = sums.get(key, 0.0) + float(getattr(out, key)) * n
        indices.append(out.indices)
    model.train(was_training)
    idx = torch.cat(indices)
    k = model.config.num_skills
    result = {key: v / idx.shape[0] for key, v in sums.items()}
    result["codes_used"] = float((vq.code_counts(idx, k) > 0).sum())
    result["perplexity"] = float(vq.perplexity(idx, k))
    return result
