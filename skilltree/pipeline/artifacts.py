"""A SkillTree run directory as the stages see it: preparing it, stage bookkeeping, and loading
the artifacts one stage leaves for the next."""

from __future__ import annotations

import time
from typing import Any

import torch

from skilltree.config import Config
from skilltree.distill import DistilledTree
from skilltree.io import write_json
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
