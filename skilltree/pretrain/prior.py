"""The skill prior after joint training: every window's encoder label, and a refit of the prior
alone to those labels.

During joint training the prior chases codes that are still moving; refitting it to the frozen
encoder's final labels gives Stage 2 a prior that agrees with the skills it will execute.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from skilltree.config.pretrain import PretrainConfig
from skilltree.data.episode import Episode
from skilltree.data.windows import WindowSampler
from skilltree.models.skill_model import SkillModel


@torch.no_grad()
def window_labels(model: SkillModel, episodes: Sequence[Episode], chunk: int = 4096
                  ) -> tuple[np.ndarray, np.ndarray]:
    """First state (raw) and encoder code index of EVERY full window of `episodes`."""
    h = model.config.horizon
    sampler = WindowSampler([ep for ep in episodes if ep.length >= h], h,
                            steps=model.config.encoder_window)
    states, labels = [], []
    for lo in range(0, sampler.num_windows, chunk):
        obs, act = sampler.gather(np.arange(lo, min(lo + chunk, sampler.num_windows)))
        labels.append(model.skill_index(torch.from_numpy(obs), torch.from_numpy(act)).numpy())
        states.append(obs[:, 0])
    return np.concatenate(states), np.concatenate(labels)


def refit_prior(model: SkillModel, train_eps: Sequence[Episode], val_eps: Sequence[Episode],
                config: PretrainConfig) -> dict[str, float]:
    """Fit ``model.prior`` alone to the frozen encoder's labels; return accuracies before/after.

    Deterministic given the model and the config (its own seeded generators), so a resumed
    run that re-enters here from the final checkpoint reproduces it exactly. Only the prior's
    parameters change.
    """
    if config.prior_refit_steps <= 0:
        return {}
    x_raw, y_np = window_labels(model, train_eps)
    x = model.normalize_obs(torch.from_numpy(x_raw)).detach()
    y = torch.from_numpy(y_np)
    sets = [("train", x, y)]
    if any(ep.length >= model.config.horizon for ep in val_eps):
        vx_raw, vy = window_labels(model, val_eps)
        sets.append(("val", model.normalize_obs(torch.from_numpy(vx_raw)).detach(),
                     torch.from_numpy(vy)))

    def accuracy() -> dict[str, float]:
        with torch.no_grad():
            return {name: float((model.prior.log_probs(sx).argmax(1) == sy).float().mean())
                    for name, sx, sy in sets}

    report = {f"{name}_acc_before": v for name, v in accuracy().items()}
    prior = model.prior
    prior.train()
    opt = torch.optim.Adam(prior.parameters(), lr=config.prior_refit_lr)
    rng = np.random.default_rng(config.seed + 5)
    with torch.enable_grad():
        for _ in range(config.prior_refit_steps):
            idx = torch.from_numpy(rng.integers(0, len(y), size=config.batch_size))
            loss = torch.nn.functional.nll_loss(prior.log_probs(x[idx]), y[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    prior.zero_grad(set_to_none=True)
    prior.eval()
    report |= {f"{name}_acc_after": v for name, v in accuracy().items()}
    return report
