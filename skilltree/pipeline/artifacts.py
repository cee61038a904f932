"""A SkillTree run directory as the stages see it: preparing it, stage bookkeeping, and loading
the artifacts one stage leaves for the next."""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Any

import torch

from skilltree.config import Config
from skilltree.distill import DistilledTree
from skilltree.io import atomic_path, write_json
from skilltree.models.skill_model import SkillModel
from skilltree.models.soft_tree import SoftDecisionTree
from skilltree.pretrain import FINAL_MODEL_NAME
from skilltree.rl.sac import load_trained_policy
from skilltree.runs import RunDir

VARIANTS = (("D", "distilled_D"), ("DC+D", "distilled_DCD"))
"""The paper's two distilled trees: all roll-outs (D), and only the successful ones (DC+D)."""
DAGGER_VARIANT = ("DC+D+DAgger", "distilled_DCD_dagger")
"""Beyond the paper: DC+D refitted on the states its own roll-outs visit (`distill.dagger_rounds`
> 0), labelled by the policy."""


def variants(cfg: Config) -> tuple[tuple[str, str], ...]:
    """The distilled trees this configuration fits: (name, checkpoint slug), explained last."""
    return VARIANTS + ((DAGGER_VARIANT,) if cfg.distill.dagger_rounds > 0 else ())


def prepare(cfg: Config) -> RunDir:
    """The run directory, created if needed, with the configuration written into it."""
    run_dir = RunDir(cfg.run_dir_path).create()
    write_json(run_dir.file("config.json"), cfg.to_dict())
    return run_dir


def require(cfg: Config, run_dir: RunDir, stage: str, needed_by: str) -> None:
    """Refuse to go on unless `stage` finished here under this configuration."""
    if stage == "collect" and cfg.dataset is not None:
        return  # an external dataset: nothing to have been collected here
    run_dir.require_done(stage, cfg.stage_fingerprint(stage), needed_by)


def finish(cfg: Config, run_dir: RunDir, stage: str, started: float, **extra: Any) -> None:
    """Mark `stage` done with its fingerprint and wall time (from `started`)."""
    run_dir.mark_done(stage, cfg.stage_fingerprint(stage),
                      seconds=time.perf_counter() - started, **extra)


SKILL_FILES = (f"{FINAL_MODEL_NAME}.safetensors", f"{FINAL_MODEL_NAME}.json")
"""What a finished Stage 1 leaves in `checkpoints/` for the later stages."""


def find_reusable_skills(cfg: Config) -> RunDir | None:
    """Another run directory whose Stage 1 finished under this run's Stage-1 fingerprint (same
    dataset, seed and pretrain settings; the task plays no part), with its skill files."""
    if not cfg.reuse_skills:
        return None
    root = Path(cfg.skill_cache if cfg.skill_cache is not None else cfg.runs_root)
    fp, own = cfg.stage_fingerprint("pretrain"), Path(cfg.run_dir_path).resolve()
    for pattern in ("*/pretrain.done.json", "*/*/pretrain.done.json", "*/*/*/pretrain.done.json"):
        for marker in sorted(root.glob(pattern)):
            candidate = RunDir(marker.parent)
            if (candidate.path.resolve() != own and candidate.is_done("pretrain", fp)
                    and all((candidate.checkpoints / f).exists() for f in SKILL_FILES)
                    and candidate.file("pretrain.json").exists()):
                return candidate
    return None


def copy_skills(source: RunDir, run_dir: RunDir) -> None:
    """Copy `source`'s final skill model and Stage-1 report into `run_dir`, each atomically."""
    pairs = [(source.checkpoints / f, run_dir.checkpoints / f) for f in SKILL_FILES]
    pairs.append((source.file("pretrain.json"), run_dir.file("pretrain.json")))
    for src, dst in pairs:
        with atomic_path(dst) as tmp:
            shutil.copyfile(src, tmp)


def skill_model(run_dir: RunDir) -> SkillModel:
    """Stage 1's final skill model, in eval mode."""
    model = SkillModel.load(run_dir.checkpoints / FINAL_MODEL_NAME)
    model.eval()
    return model


def policy(run_dir: RunDir) -> tuple[SoftDecisionTree, torch.Tensor]:
    """Stage 2's policy tree (eval mode) and its fine-tuned codebook."""
    tree, codebook = load_trained_policy(run_dir)
    tree.eval()
    return tree, codebook


def distilled(cfg: Config, run_dir: RunDir) -> dict[str, DistilledTree]:
    """Stage 3's distilled trees by variant name."""
    return {name: DistilledTree.load(run_dir.checkpoints / f"{slug}.json")
            for name, slug in variants(cfg)}
