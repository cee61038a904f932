"""Stage 1: learn K discrete skills, the decoder and the skill prior from task-agnostic play data.

Reads top to bottom: config, data split and samplers, model and optimiser, the training loop
(one batch of random windows per step, one RAdam step on the joint loss, codebook-usage
bookkeeping and dead-code revival), periodic validation on held-out trajectories, atomic
checkpoints for exact resume, and the final model. `closed_loop_check` then measures what matters
downstream: whether the learned skills, executed by the decoder in the environment, redo what
the demonstrations did.

Optimiser: RAdam with lr 1e-3 as in the authors' code, annealed by a cosine schedule. The
authors ran ~480k iterations of 128 windows; the default here (12,000 x 256 windows, the decoder
scored on 5 random steps of each) is sized to the 5-minute, 2-core budget of the MiniKitchen run.

Codebook handling (the authors' code has none): the codes are initialised from encoder outputs
of the first batch (random init puts codes far from the data, so most never get selected), and a
code that no batch selects for `dead_after` steps is moved onto a random recent encoder output
plus small noise, with its optimiser moments reset.

Run-directory layout written here::

    checkpoints/pretrain/latest.json          pointer to the newest complete checkpoint
    checkpoints/pretrain/step_XXXXXXXX/       state.safetensors (model, optimiser moments, RNGs)
                                              state.json (step, sampler RNG, counters, metadata)
    checkpoints/skill_model.safetensors/.json the final model (`SkillModel.load(prefix)`)
    pretrain_summary.json                     the returned summary
    metrics.csv, tb/pretrain/                 scalars (train/*, val/*) via MetricsLogger
"""

from __future__ import annotations

import hashlib
import math
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from skilltree.config.pretrain import PretrainConfig
from skilltree.data.episode import Episode
from skilltree.data.windows import WindowSampler, split_by_trajectory
from skilltree.errors import ArtifactError, DatasetError
from skilltree.fingerprint import fingerprint, fingerprint_fields
from skilltree.io import atomic_dir, load_tensors, read_json, save_tensors, write_json
from skilltree.models import vq
from skilltree.models.skill_model import SkillModel, SkillModelConfig
from skilltree.runs import MetricsLogger, RunDir
from skilltree.seeding import restore_torch_rng, torch_rng_state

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


# -- optimiser state <-> safetensors + JSON -----------------------------------------------------


def flatten_optimizer_state(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    """Split `opt.state_dict()` into flat tensors (`optim.<param>.<key>`) and JSON for the rest."""
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, st in sd["state"].items():
        for key, value in st.items():
            if torch.is_tensor(value):
                tensors[f"optim.{pid}.{key}"] = value
            else:
                scalars.setdefault(str(pid), {})[key] = value
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def restore_optimizer_state(
    opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict
) -> None:
    state: dict[int, dict[str, Any]] = {}
    for name, value in tensors.items():
        if name.startswith("optim."):
            _, pid, key = name.split(".", 2)
            state.setdefault(int(pid), {})[key] = value
    for pid, st in meta["scalars"].items():
        state.setdefault(int(pid), {}).update(st)
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


# -- checkpoints --------------------------------------------------------------------------------


@dataclass
class _TrainState:
    """Everything besides model and optimiser that the next step depends on."""

    step: int
    steps_since_used: torch.Tensor
    revive_gen: torch.Generator
    sampler: WindowSampler
    revived_total: int
    interval: dict[str, float]
    interval_used: torch.Tensor


def _ckpt_root(run_dir: RunDir) -> Path:
    return run_dir.checkpoints / STAGE


def _save_checkpoint(
    run_dir: RunDir,
    model: SkillModel,
    opt: torch.optim.Optimizer,
    ts: _TrainState,
    meta: dict[str, Any],
) -> Path:
    """Write a complete checkpoint directory atomically, then point `latest.json` at it."""
    root = _ckpt_root(run_dir)
    name = f"step_{ts.step:08d}"
    opt_tensors, opt_meta = flatten_optimizer_state(opt)
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    tensors.update(opt_tensors)
    tensors["rng.torch"] = torch_rng_state()
    tensors["rng.revive"] = ts.revive_gen.get_state()
    tensors["vq.steps_since_used"] = ts.steps_since_used
    tensors["vq.interval_used"] = ts.interval_used
    with atomic_dir(root / name) as tmp:
        save_tensors(tmp / "state.safetensors", tensors)
        write_json(
            tmp / "state.json",
            {
                **meta,
                "step": ts.step,
                "optimizer": opt_meta,
                "sampler": ts.sampler.get_state(),
                "revived_total": ts.revived_total,
                "interval": ts.interval,
            },
        )
    write_json(root / "latest.json", {"checkpoint": name, "step": ts.step})
    for old in root.glob("step_*"):
        if old.name != name:
            shutil.rmtree(old, ignore_errors=True)
    return root / name


def _load_checkpoint(run_dir: RunDir) -> tuple[dict[str, torch.Tensor], dict[str, Any]] | None:
    pointer = _ckpt_root(run_dir) / "latest.json"
    if not pointer.exists():
        return None
    path = _ckpt_root(run_dir) / read_json(pointer)["checkpoint"]
    return load_tensors(path / "state.safetensors"), read_json(path / "state.json")


# -- evaluation on fixed windows ----------------------------------------------------------------


@torch.no_grad()
def evaluate_windows(
    model: SkillModel, obs: np.ndarray, act: np.ndarray, chunk: int = 1024
) -> dict[str, float]:
    """Mean losses, prior accuracy, codes used and perplexity over a fixed set of windows."""
    was_training = model.training
    model.eval()
    sums: dict[str, float] = {}
    indices = []
    for lo in range(0, obs.shape[0], chunk):
        out = model.compute_losses(
            torch.from_numpy(obs[lo : lo + chunk]), torch.from_numpy(act[lo : lo + chunk])
        )
        n = out.indices.shape[0]
        for key in ("recon", "codebook", "commitment", "prior_ce", "prior_acc"):
            sums[key] = sums.get(key, 0.0) + float(getattr(out, key)) * n
        indices.append(out.indices)
    model.train(was_training)
    idx = torch.cat(indices)
    k = model.config.num_skills
    result = {key: v / idx.shape[0] for key, v in sums.items()}
    result["codes_used"] = float((vq.code_counts(idx, k) > 0).sum())
    result["perplexity"] = float(vq.perplexity(idx, k))
    return result


# -- the training loop --------------------------------------------------------------------------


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
    checkpoint left it (same parameters as an uninterrupted run, bitwise on CPU); without a
    checkpoint it starts fresh. `resume=False` always starts fresh (older checkpoints are
    replaced as training proceeds).
    """
    run_dir.create()
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(config.num_threads)
    try:
        return _pretrain(config, episodes, feature_names, run_dir, resume, progress)
    finally:
        torch.set_num_threads(prev_threads)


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
    sampler = WindowSampler(train_eps, config.horizon, seed=config.seed)
    val_source = "held_out"
    if val_eps and any(ep.length >= config.horizon for ep in val_eps):
        val_sampler = WindowSampler(val_eps, config.horizon, seed=config.seed + 1)
    else:
        val_source = "train"  # no held-out trajectory: report fit on fixed training windows
        val_sampler = WindowSampler(train_eps, config.horizon, seed=config.seed + 1)
    val_obs, val_act = val_sampler.sample(config.val_windows)

    # Model and optimiser (model init from the global torch RNG, seeded here).
    torch.manual_seed(config.seed)
    model = SkillModel(SkillModelConfig.from_pretrain(config, obs_dim, act_dim, feature_names))
    model.set_normalization(np.concatenate([ep.observations for ep in train_eps]))
    model.train()
    opt = torch.optim.RAdam(model.parameters(), lr=config.lr)
    k = config.num_skills
    ts = _TrainState(
        step=0,
        steps_since_used=torch.zeros(k, dtype=torch.long),
        revive_gen=torch.Generator().manual_seed(config.seed + 2),
        sampler=sampler,
        revived_total=0,
        interval=_empty_interval(),
        interval_used=torch.zeros(k, dtype=torch.bool),
    )

    ckpt = _load_checkpoint(run_dir) if resume else None
    if ckpt is not None:
        tensors, state = ckpt
        for key in ("config_fingerprint", "data_fingerprint"):
            if state.get(key) != meta[key]:
                raise ArtifactError(
                    f"{_ckpt_root(run_dir)}: checkpoint {key.split('_')[0]} differs from this run "
                    f"({state.get(key)} != {meta[key]}); resume with the same config and data "
                    "or start without --resume"
                )
        model.load_state_dict({n[6:]: v for n, v in tensors.items() if n.startswith("model.")})
        restore_optimizer_state(opt, tensors, state["optimizer"])
        restore_torch_rng(tensors["rng.torch"])
        ts.revive_gen.set_state(tensors["rng.revive"])
        ts.steps_since_used = tensors["vq.steps_since_used"].clone()
        ts.interval_used = tensors["vq.interval_used"].clone()
        sampler.set_state(state["sampler"])
        ts.step, ts.revived_total = int(state["step"]), int(state["revived_total"])
        ts.interval = {key: float(v) for key, v in state["interval"].items()}
    else:
        shutil.rmtree(_ckpt_root(run_dir), ignore_errors=True)
    logger = MetricsLogger(run_dir, STAGE)
    logger.truncate_after(ts.step)  # rows logged after the checkpoint (or by an older run)

    t0 = time.perf_counter()
    start_step = ts.step
    last_val: dict[str, float] = {}
    bar = _progress_bar(progress)
    task = bar.add_task("pretrain", total=config.steps, completed=ts.step, info="") if bar else None
    try:
        while ts.step < config.steps:
            obs_np, act_np = sampler.sample(config.batch_size)
            obs, act = torch.from_numpy(obs_np), torch.from_numpy(act_np)
            dec_steps = _decoder_steps(sampler.rng, config)
            if ts.step == 0:
                _init_codebook_from_data(model, obs, act, ts.revive_gen)
            out = model.compute_losses(obs, act, dec_steps)
            opt.zero_grad(set_to_none=True)
            out.total.backward()
            for group in opt.param_groups:
                group["lr"] = learning_rate(config, ts.step)
            opt.step()
            _track_usage_and_revive(model, opt, out, ts, config)
            ts.step += 1

            if ts.step % config.log_every == 0 or ts.step == config.steps:
                n = max(ts.interval.pop("n"), 1.0)
                row = {key: v / n for key, v in ts.interval.items()}
                row["codes_used_interval"] = float(ts.interval_used.sum())
                row["revived_total"] = float(ts.revived_total)
                row["lr"] = learning_rate(config, ts.step - 1)
                logger.log(ts.step, row, prefix="train/")
                ts.interval, ts.interval_used = _empty_interval(), torch.zeros(k, dtype=torch.bool)
                if bar:
                    bar.update(
                        task,
                        info=f"recon {row['recon']:.4f} "
                        f"codes {int(row['codes_used_interval'])}/{k}",
                    )
            if ts.step % config.eval_every == 0 or ts.step == config.steps:
                last_val = evaluate_windows(model, val_obs, val_act)
                logger.log(ts.step, last_val, prefix="val/")
            if ts.step % config.checkpoint_every == 0 or ts.step == config.steps:
                _save_checkpoint(run_dir, model, opt, ts, meta)
            if bar:
                bar.update(task, completed=ts.step)
    finally:
        if bar:
            bar.stop()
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
        "revived_codes_total": ts.revived_total,
        "codes_used": last_val["codes_used"],
        **{f"prior_refit_{key}": v for key, v in refit.items()},
        **{f"val_{key}": v for key, v in last_val.items()},
        **meta,
    }
    write_json(run_dir.file("pretrain_summary.json"), summary)
    return summary


@torch.no_grad()
def window_labels(model: SkillModel, episodes: Sequence[Episode], chunk: int = 4096
                  ) -> tuple[np.ndarray, np.ndarray]:
    """First state (raw) and encoder code index of EVERY full window of `episodes`."""
    h = model.config.horizon
    sampler = WindowSampler([ep for ep in episodes if ep.length >= h], h)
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


def _decoder_steps(rng: np.random.Generator, config: PretrainConfig) -> torch.Tensor | None:
    """(B, m) distinct random step indices per window, from the sampler's RNG (checkpointed)."""
    m, h = config.decoder_steps, config.horizon
    if m <= 0 or m >= h:
        return None
    keys = rng.random((config.batch_size, h))
    return torch.from_numpy(np.argsort(keys, axis=1)[:, :m].astype(np.int64))


@torch.no_grad()
def _init_codebook_from_data(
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
def _track_usage_and_revive(
    model: SkillModel, opt: torch.optim.Optimizer, out: Any, ts: _TrainState, config: PretrainConfig
) -> None:
    """Update usage counters and interval sums; revive dead codes (and reset their moments)."""
    k = config.num_skills
    used = vq.code_counts(out.indices, k) > 0
    ts.steps_since_used += 1
    ts.steps_since_used[used] = 0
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
    ts.interval["codes_used_batch"] += float(used.sum())
    ts.interval["n"] += 1.0

    z_e = out.z_e.detach()
    noise = config.revive_noise * float(z_e.std())
    new_codes, revived = vq.revive_dead_codes(
        model.codebook, ts.steps_since_used, z_e, config.dead_after, noise, ts.revive_gen
    )
    if revived.any():
        model.codebook.copy_(new_codes)
        ts.steps_since_used[revived] = 0
        ts.revived_total += int(revived.sum())
        for value in opt.state.get(model.codebook, {}).values():
            if torch.is_tensor(value) and value.shape == model.codebook.shape:
                value[revived] = 0.0  # stale moments would push the new code back


def _progress_bar(enabled: bool) -> Any:
    if not enabled:
        return None
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    bar = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[info]}"),
    )
    bar.start()
    return bar


# -- closed-loop check --------------------------------------------------------------------------


def _default_env_factory(num_envs: int, max_steps: int) -> Any:
    from skilltree.envs.minikitchen import BatchedMiniKitchen

    return BatchedMiniKitchen(num_envs=num_envs, tasks=(), max_episode_steps=max_steps, seed=0)


@torch.no_grad()
def closed_loop_check(
    skill_model: SkillModel,
    episodes: Sequence[Episode],
    env_factory: Callable[[int, int], Any] | None = None,
    subtask_names: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Re-execute demonstrations as skill sequences and count the subtasks done again.

    For each demonstration (T actions): encode the consecutive windows t = 0, h, 2h, ... (the last,
    partial one is encoded from the window ending at T), reset an env to the demonstration's first
    state (`reset_to_observations`), and run the decoder for T steps, switching skill every h
    steps, all demonstrations batched. The demonstration's own completions come from replaying
    its recorded actions open loop from the same start state. Reported: the fraction of
    (demonstration, subtask) completions that the skill replay also achieves (within the
    demonstration's length), overall, per subtask and by the position of the subtask in the
    demonstration's completion order; the fraction of demonstrations fully reproduced; extra
    completions; the number of distinct skills the demonstrations were encoded with.

    `env_factory(num_envs, max_episode_steps)` must return a batched env with
    `reset_to_observations(obs)`, `step(actions) -> (obs, r, term, trunc, info)` and
    `info["subtask_done"]` (N, S); default: MiniKitchen in play mode.
    """
    h = skill_model.config.horizon
    demos = [ep for ep in episodes if ep.length >= h]
    if not demos:
        raise DatasetError(f"closed_loop_check: no episode with at least h={h} actions")
    n = len(demos)
    lengths = np.array([ep.length for ep in demos])
    t_max = int(lengths.max())
    make_env = env_factory or _default_env_factory

    # Skill index of every executed segment j of every demo, encoded in one batch.
    n_seg = (lengths + h - 1) // h
    starts = [
        min(j * h, int(length) - h)
        for length, s in zip(lengths, n_seg, strict=True)
        for j in range(int(s))
    ]
    owners = np.repeat(np.arange(n), n_seg)
    obs_w = np.stack(
        [demos[i].observations[t : t + h + 1] for i, t in zip(owners, starts, strict=True)]
    )
    act_w = np.stack([demos[i].actions[t : t + h] for i, t in zip(owners, starts, strict=True)])
    was_training = skill_model.training
    skill_model.eval()
    seg_idx = skill_model.skill_index(torch.from_numpy(obs_w), torch.from_numpy(act_w))
    table = torch.zeros(n, int(n_seg.max()), dtype=torch.long)
    seg_pos = np.concatenate([np.arange(s) for s in n_seg])
    table[torch.from_numpy(owners), torch.from_numpy(seg_pos)] = seg_idx

    first_obs = np.stack([ep.observations[0] for ep in demos]).astype(np.float32)
    padded_actions = np.zeros((n, t_max, demos[0].actions.shape[1]), dtype=np.float32)
    for i, ep in enumerate(demos):
        padded_actions[i, : ep.length] = ep.actions

    def run(policy: Callable[[np.ndarray, int], np.ndarray]) -> np.ndarray:
        """(N, S) step at which each subtask was first completed within the demo's length, or
        -1 if it was not."""
        env = make_env(n, t_max + 1)
        obs = env.reset_to_observations(first_obs)
        first = None
        for t in range(t_max):
            obs, _, _, _, info = env.step(policy(obs, t))
            done = np.asarray(info["subtask_done"], dtype=bool)
            if first is None:
                first = np.full(done.shape, -1, dtype=np.int64)
            first[done & (first < 0) & (t < lengths)[:, None]] = t
        return first

    def skills(obs: np.ndarray, t: int) -> np.ndarray:
        z = skill_model.codebook[table[:, min(t // h, table.shape[1] - 1)]]
        return skill_model.decode(torch.from_numpy(np.asarray(obs, dtype=np.float32)), z).numpy()

    demo_first = run(lambda obs, t: padded_actions[:, t])
    skill_first = run(skills)
    skill_model.train(was_training)
    demo_done, skill_done = demo_first >= 0, skill_first >= 0

    # Rate by position in the demonstration's own completion order: a failed early subtask
    # leaves later skills acting from states the demonstration never visited.
    order = np.argsort(np.where(demo_done, demo_first, np.iinfo(np.int64).max), axis=1)
    by_order = []
    for r in range(min(order.shape[1], int(demo_done.sum(1).max(initial=0)))):
        j = order[:, r]
        has = demo_done[np.arange(n), j]
        by_order.append(float(skill_done[np.arange(n), j][has].mean()) if has.any() else None)

    names = list(subtask_names) if subtask_names is not None else _subtask_names(demo_done.shape[1])
    wanted = demo_done.sum()
    hit = (demo_done & skill_done).sum()
    per_subtask = {
        name: {
            "demos": int(demo_done[:, j].sum()),
            "reproduced": int((demo_done & skill_done)[:, j].sum()),
            "rate": float((demo_done & skill_done)[:, j].sum() / demo_done[:, j].sum())
            if demo_done[:, j].any()
            else None,
        }
        for j, name in enumerate(names)
    }
    full = np.all(skill_done | ~demo_done, axis=1)
    return {
        "episodes": n,
        "demo_completions": int(wanted),
        "reproduced_completions": int(hit),
        "reproduction_rate": float(hit / wanted) if wanted else None,
        "episodes_fully_reproduced": float(full.mean()),
        "extra_completions": int((skill_done & ~demo_done).sum()),
        "per_subtask": per_subtask,
        "rate_by_completion_order": by_order,
        "skills_used": int(torch.unique(seg_idx).numel()),
    }


def _subtask_names(n: int) -> list[str]:
    try:
        from skilltree.envs.minikitchen import SUBTASKS

        if len(SUBTASKS) == n:
            return list(SUBTASKS)
    except ImportError:
        pass
    return [f"subtask_{j}" for j in range(n)]


__all__ = [
    "FINAL_MODEL_NAME",
    "PretrainConfig",
    "closed_loop_check",
    "evaluate_windows",
    "pretrain",
]


# -- measuring the default MiniKitchen run ------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """`python -m skilltree.pretrain RUN_DIR`: MiniKitchen play data, pretrain, closed-loop check.

    The measurement behind the documented budget and reproduction rate; the pipeline's own CLI
    (`skilltree pretrain`) is the user-facing entry point.
    """
    import argparse
    import json

    from skilltree.config import build_config
    from skilltree.envs.demonstrator import generate_play_episodes
    from skilltree.envs.minikitchen import FEATURE_NAMES, SUBTASKS

    parser = argparse.ArgumentParser(prog="python -m skilltree.pretrain")
    parser.add_argument("run_dir", type=Path)
    parser.add_argument(
        "--episodes",
        type=int,
        default=build_config(env="minikitchen").collect.episodes,
        help="play trajectories to learn from (default: the preset's)",
    )
    parser.add_argument("--data-seed", type=int, default=0)
    parser.add_argument(
        "--check-episodes",
        type=int,
        default=200,
        help="fresh demonstrations (seed data-seed + 1) for the closed-loop check",
    )
    parser.add_argument("--steps", type=int, default=PretrainConfig.steps)
    parser.add_argument("--encoder", choices=["lstm", "mlp"], default=PretrainConfig.encoder)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=PretrainConfig.num_threads)
    parser.add_argument("--resume", action="store_true")
    args = parser.parse_args(argv)

    config = PretrainConfig(
        steps=args.steps, encoder=args.encoder, seed=args.seed, num_threads=args.threads
    )
    train = generate_play_episodes(args.episodes, seed=args.data_seed)
    summary = pretrain(config, train, FEATURE_NAMES, RunDir(args.run_dir), resume=args.resume)
    model = SkillModel.load(RunDir(args.run_dir).checkpoints / FINAL_MODEL_NAME)
    demos = generate_play_episodes(args.check_episodes, seed=args.data_seed + 1)
    check = closed_loop_check(model, demos, subtask_names=SUBTASKS)
    result = {"config": asdict(config), "pretrain": summary, "closed_loop": check}
    write_json(RunDir(args.run_dir).file("closed_loop.json"), result)
    print(
        json.dumps(
            {
                k: summary[k]
                for k in (
                    "wall_time_s",
                    "steps",
                    "val_recon",
                    "val_codes_used",
                    "val_perplexity",
                    "val_prior_acc",
                )
            },
            indent=1,
        )
    )
    print(json.dumps(check, indent=1))
    return result


if __name__ == "__main__":
    main()
