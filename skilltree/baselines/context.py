"""One baseline run: its configuration, directory, stage fingerprints and the steps every
baseline shares (the play data, the final evaluation rows and files).

`BaselineRun.fingerprint(stage)` hashes what determines a stage: the method, the dataset, the
seed, Stage 1's settings, the stage's fields of the method's own section and, for the RL and
evaluation stages, only the budget and protocol of `train` (`shared_train_fingerprint`), so a
baseline never depends on SkillTree's learning settings. Stages learnt from the play data alone
(`REUSABLE_STAGES`) do not depend on the task and are copied from another run that finished
them (`BaselineRun.reuse`), e.g. by every trial of a search.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from skilltree.baselines.spirl import (
    ContinuousSelector,
    gaussian_act,
)
from skilltree.config import Config
from skilltree.config.baselines import TITLES, BaselineConfig
from skilltree.config.train import shared_train_fingerprint
from skilltree.envs.factory import load_play_data, make_env
from skilltree.evaluate import PolicyResult, evaluate_policy, results_table
from skilltree.fingerprint import fingerprint, fingerprint_fields
from skilltree.io import (
    write_json,
    write_text,
)
from skilltree.pipeline import run_collect
from skilltree.rl.rollout import Selector
from skilltree.rl.sac import TrainConfig
from skilltree.runs import RunDir, find_finished


def baseline_config(cfg: Config) -> BaselineConfig:
    """The run's `baselines` section (presets and budgets fill it like every other section)."""
    return cfg.baselines


def baseline_run_name(cfg: Config, name: str) -> str:
    """The baseline's run directory name: the SkillTree run's name plus ``-<name>``."""
    return f"{cfg.run_dir_path.name}-{name}"


# -- one baseline run ----------------------------------------------------------------------------
@dataclass
class BaselineRun:
    """A baseline's configuration, run directory and stage fingerprints."""

    cfg: Config
    """The run's Config with `run_name` pointing at the baseline's own directory."""
    base: Config
    """The Config as given (its run directory is the SkillTree run's)."""
    bcfg: BaselineConfig
    name: str
    run_dir: RunDir

    def fingerprint(self, stage: str) -> str:
        """Hash of what determines `stage` of this baseline (upstream stages included)."""
        cfg = self.cfg
        parts: dict[str, Any] = {
            "method": self.name, "stage": stage, "dataset": cfg.dataset_ref(), "seed": cfg.seed,
            # what is learnt from the play data alone does not depend on the task
            "env": None if stage in REUSABLE_STAGES else cfg.preset.name,
            "pretrain": fingerprint_fields(cfg.pretrain),
            "collect": None if cfg.dataset is not None else fingerprint_fields(cfg.collect),
            "section": stage_section(self.bcfg, self.name, stage),
        }
        if stage in ("train", "distill", "evaluate"):
            # only the budget and protocol: a baseline's learning settings are its own section's
            parts["train"] = shared_train_fingerprint(cfg.train)
        if stage == "evaluate":
            parts["evaluate"] = fingerprint_fields(cfg.evaluate)
        if stage in ("distill", "evaluate") and self.name == "vq-spirl":
            parts["distill"] = fingerprint_fields(cfg.distill)
        if self.name == "cart":
            parts["teacher"] = make_run(self.base, self.bcfg, "spirl").fingerprint("train")
            parts["evaluate"] = fingerprint_fields(cfg.evaluate)
        return fingerprint(parts)

    def done(self, stage: str) -> bool:
        return self.run_dir.is_done(stage, self.fingerprint(stage))

    def reuse(self, stage: str) -> bool:
        """Copy `stage`'s files from another run directory that finished it under the same
        fingerprint (a search trial or another task on the same data); True if it did."""
        files, fp = REUSABLE_STAGES[stage], self.fingerprint(stage)
        if not self.cfg.reuse_skills:
            return False
        root = self.cfg.skill_cache if self.cfg.skill_cache is not None else self.cfg.runs_root
        source = find_finished(root, stage, fp, files, exclude=self.run_dir.path)
        if source is None:
            return False
        started = time.perf_counter()
        self.run_dir.copy_from(source, files)
        self.run_dir.mark_done(stage, fp, seconds=time.perf_counter() - started,
                               reused_from=str(source.path))
        return True

    def mark(self, stage: str, started: float) -> None:
        self.run_dir.mark_done(stage, self.fingerprint(stage),
                               seconds=time.perf_counter() - started)

    def env(self, num_envs: int, seed: int) -> Any:
        return make_env(self.cfg.preset, num_envs, seed, workers=self.cfg.train.env_workers)

    def train_config(self, train: TrainConfig) -> TrainConfig:
        return replace(train, seed=self.cfg.seed)


REUSABLE_STAGES: dict[str, tuple[str, ...]] = {
    "spirl_pretrain": ("checkpoints/spirl_skill_model.json",
                       "checkpoints/spirl_skill_model.safetensors", "spirl_pretrain.json"),
    "bc": ("checkpoints/bc_policy.json", "checkpoints/bc_policy.safetensors", "bc.json"),
}
"""Stages learnt from the play data alone, and their files (relative to the run directory):
`BaselineRun.reuse` copies them from another run that finished them under the same fingerprint."""

_STAGE_FIELDS: dict[tuple[str, str], tuple[str, ...]] = {
    ("spirl", "spirl_pretrain"): ("kl_weight", "prior_hidden", "prior_layers",
                                  "prior_refit_steps", "prior_refit_lr"),
    ("vq-spirl", "prior"): ("prior_hidden", "prior_layers", "prior_steps", "prior_batch_size",
                            "prior_lr"),
    ("vq-spirl", "train"): ("delta", "prior_hidden", "prior_layers", "prior_steps",
                            "prior_batch_size", "prior_lr", "sac"),
    ("bc-sac", "bc"): ("hidden", "layers", "steps", "batch_size", "lr", "action_clip"),
}
"""The fields of a baseline's section that an early stage depends on (the rest only matter
later), so that changing, e.g., SPiRL's delta does not retrain its skills."""


def stage_section(bcfg: BaselineConfig, name: str, stage: str) -> dict[str, Any]:
    if name == "cart":
        # the teacher enters through its own fingerprint
        return {"cart": fingerprint_fields(bcfg.cart)}
    section = fingerprint_fields(getattr(bcfg, name.replace("-", "_")))
    keep = _STAGE_FIELDS.get((name, stage))
    return section if keep is None else {k: section[k] for k in keep}


def make_run(cfg: Config, bcfg: BaselineConfig, name: str) -> BaselineRun:
    bl_cfg = replace(cfg, run_name=baseline_run_name(cfg, name))
    return BaselineRun(bl_cfg, cfg, bcfg, name, RunDir(bl_cfg.run_dir_path))


# -- shared steps ----------------------------------------------------------------------------------
def play_data(run: BaselineRun):
    """Make sure the play data exists (the pipeline's collect stage), then read it in the
    observation layout SkillTree's stages see (e.g. D4RL Kitchen data)."""
    if run.cfg.dataset is not None or not run.run_dir.is_done(
            "collect", run.cfg.stage_fingerprint("collect")):
        run_collect(run.cfg)
    return load_play_data(run.cfg.preset, run.cfg.dataset_ref())


EvalPolicy = tuple[str, Callable[[int], tuple[Selector, torch.Tensor]], Callable, int, int | None]
"""(name, make_selector(num_envs) -> (select, codebook), decode, horizon, leaves): one row of a
baseline's final table."""


def evaluation_rows(run: BaselineRun, policies: list[EvalPolicy],
                    unavailable: Sequence[tuple[str, str]] = ()) -> list[PolicyResult]:
    """The final table's rows, as `skilltree evaluate` computes them: same env, start states,
    episodes; then `unavailable` (name, why), rows that could not be made, as n/a with the
    reason."""
    cfg, ecfg = run.cfg, run.cfg.evaluate
    seed = ecfg.start_seed(cfg.seed)
    env = run.env(ecfg.num_envs, seed)
    rows: list[PolicyResult] = []
    for name, make_selector, decode, horizon, leaves in policies:
        select, codebook = make_selector(env.num_envs)
        rows.append(evaluate_policy(name, select, env, decode, codebook, cfg.preset.tasks,
                                    ecfg.episodes, seed, horizon, leaves))
    return rows + [PolicyResult.not_available(name, why) for name, why in unavailable]


def evaluate_and_write(run: BaselineRun, policies: list[EvalPolicy],
                       unavailable: Sequence[tuple[str, str]] = ()) -> dict[str, Any]:
    """Evaluate `policies` (and the `unavailable` rows, see `evaluation_rows`), write
    results.json and results.md and mark the stage."""
    started = time.perf_counter()
    cfg, ecfg = run.cfg, run.cfg.evaluate
    tasks = cfg.preset.tasks
    rows = evaluation_rows(run, policies, unavailable)
    title = f"{TITLES[run.name]}: {cfg.preset.env_id}: {' -> '.join(tasks)} (seed {cfg.seed})"
    results = {"method": run.name, "env": cfg.preset.env_id, "tasks": list(tasks),
               "seed": cfg.seed, "dataset_id": cfg.dataset_ref(), "episodes": ecfg.episodes,
               "rows": [r.to_dict() for r in rows]}
    write_json(run.run_dir.file("results.json"), results)
    write_text(run.run_dir.file("results.md"), results_table(rows, tasks, title))
    run.mark("evaluate", started)
    return results


def gaussian_selector(policy: Any, normalize: Callable, scale: float, mode: str, seed: int
                       ) -> Callable[[int], tuple[Selector, torch.Tensor]]:
    def make(num_envs: int) -> tuple[Selector, torch.Tensor]:
        rng = np.random.default_rng(seed)
        select = ContinuousSelector(
            lambda obs: gaussian_act(policy, normalize, scale, obs, mode, rng), num_envs,
            policy.out_dim)
        return select, select.table
    return make
