"""Stage 1's training loop: learn K discrete skills, the decoder and the skill prior from
task-agnostic play data.

Reads top to bottom: what a checkpoint must match (`learning_rate`, `data_fingerprint`), the
state the next step depends on, checkpoints, and `pretrain`: split the data by trajectory, then
per step one batch of random windows, one RAdam step on the joint loss (learning rate from a
pure function of the step, so resume is exact), codebook bookkeeping
(`skilltree.pretrain.codebook`), periodic validation and checkpoints; after the last step the
prior refit (`skilltree.pretrain.prior`) and the final model.

Run-directory layout written here::

    checkpoints/pretrain/step_XXXXXXXX/       the last two checkpoints (`skilltree.checkpoint`)
    checkpoints/skill_model.safetensors/.json the final model (`SkillModel.load(prefix)`)
    pretrain_summary.json                     the returned summary
    metrics.csv, tb/pretrain/                 scalars (train/*, val/*) via MetricsLogger
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from skilltree.checkpoint import Checkpoint, CheckpointStore
from skilltree.config.pretrain import PretrainConfig
from skilltree.data.episode import Episode
from skilltree.data.windows import WindowSampler, split_by_trajectory
from skilltree.errors import ArtifactError, DatasetError
from skilltree.fingerprint import fingerprint, fingerprint_fields
from skilltree.io import write_json
from skilltree.models import vq
from skilltree.models.skill_model import SkillModel, SkillModelConfig
from skilltree.pretrain.codebook import (
    CodebookUsage,
    init_codebook_from_data,
    track_usage_and_revive,
)
from skilltree.pretrain.evaluation import evaluate_windows
from skilltree.pretrain.prior import refit_prior
from skilltree.progress import progress_bar
from skilltree.runs import MetricsLogger, RunDir
from skilltree.threads import torch_threads

STAGE = "pretrain"
FINAL_MODEL_NAME = "skill_model"
"""The final model is saved as `run_dir.checkpoints / FINAL_MODEL_NAME` (+ .safetensors/.json)."""


def _resume_fingerprint(config: PretrainConfig) -> str:
    """What a checkpoint must share to be resumed: not the RESUME_SAFE fields, nor `steps` under a
    constant learning rate (only a schedule over `steps` makes the step count matter)."""
    d = fingerprint_fields(config, "resume")
    if config.lr_schedule == "constant":
        d.pop("steps")
    return fingerprint(d)


def learning_rate(config: PretrainConfig, step: int) -> float:
    """The learning rate of gradient step `step` (0-based); a pure function, so resume is exact."""
    if config.lr_schedule == "constant":
        return config.lr
    if config.lr_schedule == "cosine":
        progress = min(step / max(config.steps, 1), 1.0)
        floor = config.min_lr_fraction
        return config.lr * (floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress)))
    raise ValueError(f"lr_schedule must be 'constant' or 'cosine', got {config.lr_schedule!r}")


def data_fingerprint(episodes: Sequence[Episode]) -> str:
    """Hash of every observation and action, so a checkpoint is not resumed on other data."""
    h = hashlib.sha256()
    for ep in episodes:
        h.update(np.ascontiguousarray(ep.observations, dtype=np.float32).tobytes())
        h.update(np.ascontiguousarray(ep.actions, dtype=np.float32).tobytes())
    return h.hexdigest()[:16]


# -- the state of the loop and its checkpoints --------------------------------------------------

_INTERVAL_KEYS = (
    "loss",
    "recon",
    "codebook",
    "commitment",
    "prior_ce",
    "prior_acc",
    "perplexity",
    "codes_used_batch",
)


def _empty_interval() -> dict[str, float]:
    return {**{k: 0.0 for k in _INTERVAL_KEYS}, "n": 0.0}


@dataclass
class _TrainState:
    """Everything besides model and optimiser that the next step depends on."""

    step: int
    sampler: WindowSampler
    usage: CodebookUsage
    interval: dict[str, float]
    """Sums of the step scalars since the last `train/` row (the rows resume exactly)."""
    interval_used: torch.Tensor
    """(K,) codes selected by any batch since the last `train/` row."""


def _checkpoint(model: SkillModel, opt: torch.optim.Optimizer, ts: _TrainState,
                meta: dict[str, Any]) -> Checkpoint:
    ckpt = Checkpoint(step=ts.step, meta={**meta, "sampler": ts.sampler.get_state(),
                                          "revived_total": ts.usage.revived_total,
                                          "interval": ts.interval})
    ckpt.put_module("model", model)
    ckpt.put_optimizer("radam", opt)
    ckpt.put_torch_rng()
    ckpt.put_generator("revive", ts.usage.revive_gen)
    ckpt.put_tensors("vq", {"steps_since_used": ts.usage.steps_since_used,
                            "interval_used": ts.interval_used})
    return ckpt


def _restore(ckpt: Checkpoint, model: SkillModel, opt: torch.optim.Optimizer, ts: _TrainState,
             meta: dict[str, Any]) -> None:
    for key in ("config_fingerprint", "data_fingerprint"):
        if ckpt.meta.get(key) != meta[key]:
            raise ArtifactError(
                f"{ckpt.path}: checkpoint {key.split('_')[0]} differs from this run "
                f"({ckpt.meta.get(key)} != {meta[key]}); resume with the same config and data "
                "or start without --resume"
            )
    ckpt.restore_module("model", model)
    ckpt.restore_optimizer("radam", opt)
    ckpt.restore_torch_rng()
    ckpt.restore_generator("revive", ts.usage.revive_gen)
    vq_state = ckpt.get_tensors("vq")
    ts.usage.steps_since_used = vq_state["steps_since_used"].clone()
    ts.interval_used = vq_state["interval_used"].clone()
    ts.sampler.set_state(ckpt.meta["sampler"])
    ts.step, ts.usage.revived_total = ckpt.step, int(ckpt.meta["revived_total"])
    ts.interval = {key: float(v) for key, v in ckpt.meta["interval"].items()}


def _decoder_steps(rng: np.random.Generator, config: PretrainConfig, window: int
                   ) -> torch.Tensor | None:
    """(B, m) distinct random step indices among the `window` steps of each window on which the
    decoder is trained (`SkillModelConfig.decoder_window`), from the sampler's RNG
    (checkpointed)."""
    m, h = config.decoder_steps, window
    if m <= 0 or m >= h:
        return None
    keys = rng.random((config.batch_size, h))
    return torch.from_numpy(np.argsort(keys, axis=1)[:, :m].astype(np.int64))


@torch.no_grad()
def _accumulate(ts: _TrainState, out: Any, used: torch.Tensor, k: int) -> None:
    """Add one step's scalars to the interval sums behind the next `train/` row."""
    ts.interval_used |= used
    for key, value in (
        ("loss", out.total),
        ("recon", out.recon),
        ("codebook", out.codebook),
        ("commitment", out.commitment),
        ("prior_ce", out.prior_ce),
        ("prior_acc", out.prior_acc),
        ("perplexity", vq.perplexity(out.indices, k)),
    ):
        ts.interval[key] += float(value)
    if out.effect is not None:  # a column only where the effect loss is on
        ts.interval["effect"] = ts.interval.get("effect", 0.0) + float(out.effect)
    ts.interval["codes_used_batch"] += float(used.sum())
    ts.interval["n"] += 1.0


# -- the training loop --------------------------------------------------------------------------


def pretrain(
    config: PretrainConfig,
    episodes: Sequence[Episode],
    feature_names: Sequence[str] | None,
    run_dir: RunDir,
    resume: bool,
    progress: bool = True,
) -> dict[str, Any]:
    """Train the skill model; save it to `run_dir.checkpoints / "skill_model"`; return a summary.

    With `resume=True` and a checkpoint in `run_dir`, training continues exactly where the
    newest readable checkpoint left it (same parameters as an uninterrupted run, bitwise on
    CPU); without a checkpoint it starts fresh. `resume=False` always starts fresh (older
    checkpoints are removed first).
    """
    run_dir.create()
    with torch_threads(config.num_threads):
        return _pretrain(config, episodes, feature_names, run_dir, resume, progress)


def _pretrain(
    config: PretrainConfig,
    episodes: Sequence[Episode],
    feature_names: Sequence[str] | None,
    run_dir: RunDir,
    resume: bool,
    progress: bool,
) -> dict[str, Any]:
    if not episodes:
        raise DatasetError("pretrain: no episodes given")
    obs_dim = int(episodes[0].observations.shape[1])
    act_dim = int(episodes[0].actions.shape[1])
    if feature_names is not None and len(feature_names) != obs_dim:
        raise DatasetError(
            f"pretrain: {len(feature_names)} feature names for {obs_dim}-dim observations"
        )
    meta = {
        "config_fingerprint": _resume_fingerprint(config),
        "data_fingerprint": data_fingerprint(episodes),
    }

    # Data: split by trajectory, one sampler for training, fixed windows for validation.
    train_eps, val_eps = split_by_trajectory(episodes, config.val_fraction, config.seed)
    model_config = SkillModelConfig.from_pretrain(config, obs_dim, act_dim, feature_names)
    steps = model_config.encoder_window  # the encoder's context, >= h
    sampler = WindowSampler(train_eps, config.horizon, seed=config.seed, steps=steps)
    val_source = "held_out"
    if val_eps and any(ep.length >= config.horizon for ep in val_eps):
        val_sampler = WindowSampler(val_eps, config.horizon, seed=config.seed + 1, steps=steps)
    else:
        val_source = "train"  # no held-out trajectory: report fit on fixed training windows
        val_sampler = WindowSampler(train_eps, config.horizon, seed=config.seed + 1, steps=steps)
    val_obs, val_act = val_sampler.sample(config.val_windows)

    # Model and optimiser (model init from the global torch RNG, seeded here).
    torch.manual_seed(config.seed)
    model = SkillModel(model_config)
    model.set_normalization(np.concatenate([ep.observations for ep in train_eps]),
                            np.concatenate([ep.actions for ep in train_eps]))
    model.train()
    opt = torch.optim.RAdam(model.parameters(), lr=config.lr)
    k = config.num_skills
    ts = _TrainState(
        step=0,
        sampler=sampler,
        usage=CodebookUsage.fresh(k, config.seed + 2),
        interval=_empty_interval(),
        interval_used=torch.zeros(k, dtype=torch.bool),
    )

    store = CheckpointStore(run_dir.checkpoints / STAGE)
    ckpt = store.load() if resume else None
    if ckpt is not None:
        _restore(ckpt, model, opt, ts, meta)
    else:
        store.clear()
    logger = MetricsLogger(run_dir, STAGE)
    logger.truncate_after(ts.step)  # rows logged after the checkpoint (or by an older run)

    t0 = time.perf_counter()
    start_step = ts.step
    last_val: dict[str, float] = {}
    try:
        with progress_bar("pretrain", config.steps, progress, completed=ts.step) as bar:
            while ts.step < config.steps:
                obs_np, act_np = sampler.sample(config.batch_size)
                obs, act = torch.from_numpy(obs_np), torch.from_numpy(act_np)
                dec_steps = _decoder_steps(sampler.rng, config, model_config.decoder_window)
                if ts.step == 0:
                    init_codebook_from_data(model, obs, act, ts.usage.revive_gen)
                out = model.compute_losses(obs, act, dec_steps)
                opt.zero_grad(set_to_none=True)
                out.total.backward()
                for group in opt.param_groups:
                    group["lr"] = learning_rate(config, ts.step)
                opt.step()
                used = vq.code_counts(out.indices, k) > 0
                _accumulate(ts, out, used, k)
                track_usage_and_revive(model, opt, out, used, ts.usage, config)
                ts.step += 1

                if ts.step % config.log_every == 0 or ts.step == config.steps:
                    n = max(ts.interval.pop("n"), 1.0)
                    row = {key: v / n for key, v in ts.interval.items()}
                    row["codes_used_interval"] = float(ts.interval_used.sum())
                    row["revived_total"] = float(ts.usage.revived_total)
                    row["lr"] = learning_rate(config, ts.step - 1)
                    logger.log(ts.step, row, prefix="train/")
                    ts.interval = _empty_interval()
                    ts.interval_used = torch.zeros(k, dtype=torch.bool)
                    bar.update(info=f"recon {row['recon']:.4f} "
                                    f"codes {int(row['codes_used_interval'])}/{k}")
                if ts.step % config.eval_every == 0 or ts.step == config.steps:
                    last_val = evaluate_windows(model, val_obs, val_act)
                    logger.log(ts.step, last_val, prefix="val/")
                if ts.step % config.checkpoint_every == 0 or ts.step == config.steps:
                    store.save(_checkpoint(model, opt, ts, meta))
                bar.update(completed=ts.step)
    finally:
        logger.close()

    model.eval()
    refit = refit_prior(model, train_eps, val_eps, config)
    if refit:  # logged after the joint steps; a resume truncates back to `steps` and redoes it
        with MetricsLogger(run_dir, STAGE) as refit_logger:
            refit_logger.log(config.steps + config.prior_refit_steps, refit, prefix="prior_refit/")
    elapsed = time.perf_counter() - t0
    if not last_val or refit:  # resumed a finished run, or the prior changed
        last_val = evaluate_windows(model, val_obs, val_act)
    final_prefix = run_dir.checkpoints / FINAL_MODEL_NAME
    model.save(final_prefix)
    summary = {
        "model_path": str(final_prefix),
        "steps": ts.step,
        "resumed_from_step": start_step,
        "wall_time_s": elapsed,
        "steps_per_s": (ts.step - start_step) / elapsed if elapsed > 0 else None,
        "train_episodes": len(train_eps),
        "val_episodes": len(val_eps),
        "validation_on": val_source,
        "skipped_short_episodes": len(sampler.skipped_episodes_),
        "revived_codes_total": ts.usage.revived_total,
        "codes_used": last_val["codes_used"],
        **{f"prior_refit_{key}": v for key, v in refit.items()},
        **{f"val_{key}": v for key, v in last_val.items()},
        **meta,
    }
    write_json(run_dir.file("pretrain_summary.json"), summary)
    return summary
