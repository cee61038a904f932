"""Codebook handling during Stage 1: codes placed on data at the first step, usage tracked,
dead codes revived.

The authors' code has none of this; without it most codes are never selected: random
initialisation puts codes far from the encoder outputs, and a code nothing selects receives no
gradient. A code that no batch selects for `dead_after` steps is moved onto a random recent
encoder output plus small noise, with its optimiser moments reset.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from skilltree.config.pretrain import PretrainConfig
from skilltree.models import vq
from skilltree.models.skill_model import SkillModel


@dataclass
class CodebookUsage:
    """What revival depends on (checkpointed, so a resumed run revives the same codes)."""

    steps_since_used: torch.Tensor
    """(K,) steps since each code was last selected by a batch."""
    revive_gen: torch.Generator
    """Draws the initial placement and the revival targets."""
    revived_total: int = 0

    @classmethod
    def fresh(cls, num_skills: int, seed: int) -> CodebookUsage:
        return cls(torch.zeros(num_skills, dtype=torch.long), torch.Generator().manual_seed(seed))


@torch.no_grad()
def init_codebook_from_data(
    model: SkillModel, obs: torch.Tensor, act: torch.Tensor, gen: torch.Generator
) -> None:
    """Place the codes on distinct encoder outputs of the first batch (plus tiny noise)."""
    z_e = model.encode(obs, act)
    k = model.config.num_skills
    pick = torch.randperm(z_e.shape[0], generator=gen)[:k]
    if pick.shape[0] < k:  # batch smaller than K: reuse outputs, noise separates them
        pick = torch.cat(
            [pick, torch.randint(0, z_e.shape[0], (k - pick.shape[0],), generator=gen)]
        )
    noise = 0.01 * z_e.std() * torch.randn(k, z_e.shape[1], generator=gen)
    model.codebook.copy_(z_e[pick] + noise)


@torch.no_grad()
def track_usage_and_revive(
    model: SkillModel,
    opt: torch.optim.Optimizer,
    out: Any,
    used: torch.Tensor,
    usage: CodebookUsage,
    config: PretrainConfig,
) -> None:
    """Count `used` (K,) into the usage counters; revive dead codes (and reset their moments).

    `out` is the step's `SkillModel.compute_losses` output (its encoder outputs are the
    revival targets).
    """
    usage.steps_since_used += 1
    usage.steps_since_used[used] = 0
    z_e = out.z_e.detach()
    noise = config.revive_noise * float(z_e.std())
    new_codes, revived = vq.revive_dead_codes(
        model.codebook, usage.steps_since_used, z_e, config.dead_after, noise, usage.revive_gen
    )
    if revived.any():
        model.codebook.copy_(new_codes)
        usage.steps_since_used[revived] = 0
        usage.revived_total += int(revived.sum())
        for value in opt.state.get(model.codebook, {}).values():
            if torch.is_tensor(value) and value.shape == model.codebook.shape:
                value[revived] = 0.0  # stale moments would push the new code back
