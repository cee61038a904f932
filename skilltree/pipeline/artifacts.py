"""A SkillTree run directory as the stages see it: preparing it, stage bookkeeping, and loading
the artifacts one stage leaves for the next."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from skilltree.config import Config
from skilltree.distill import DAGGER, DistilledTree, planned_trees
from skilltree.errors import ArtifactError
from skilltree.io import read_json, write_json
from skilltree.models.skill_model import SkillModel
from skilltree.models.soft_tree import SoftDecisionTree
from skilltree.pretrain import FINAL_MODEL_NAME
from skilltree.rl.sac import load_trained_policy, policy_paths
from skilltree.runs import RunDir, find_finished


def variants(cfg: Config) -> tuple[tuple[str, str], ...]:
    """The distilled trees of this configuration's results table: (name, checkpoint slug), in
    table order (`skilltree.distill.planned_trees`); the depth sweep's trees are not among
    them."""
    return tuple((t.name, t.slug) for t in planned_trees(cfg.distill))


def row_name(tree_name: str) -> str:
    """The results row of a distilled tree: 'DC+D' -> 'SkillTree DC+D'."""
    return f"SkillTree {tree_name}"


@dataclass(frozen=True)
class StoredTree:
    """A distilled tree as Stage 3 left it: loaded, or None with the reason it was not fitted."""

    name: str
    tree: DistilledTree | None
    report: dict[str, Any]
    """Its distill.json entry (fidelity, sizes, `dc_threshold_used`, `unavailable`, ...)."""

    @property
    def unavailable(self) -> str | None:
        return self.report.get("unavailable")


_SLUGS = {DAGGER.name: DAGGER.slug, "D": "distilled_D", "DC+D": "distilled_DCD"}
"""Checkpoints of the trees distill.json named before it recorded their paths."""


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


def stage_artifacts(cfg: Config, run_dir: RunDir, stage: str) -> list[Path]:
    """The final artifacts of `stage` that later stages (or people) read: their checksums go
    into the stage's done marker, so a damaged one makes the stage run again."""
    ck = run_dir.checkpoints
    if stage == "collect":
        return [run_dir.file("dataset.json")]
    if stage == "pretrain":
        return [ck / f"{FINAL_MODEL_NAME}.safetensors", ck / f"{FINAL_MODEL_NAME}.json",
                run_dir.file("pretrain.json")]
    if stage == "train":
        return [*policy_paths(run_dir), run_dir.file("train.json")]
    if stage == "distill":
        stored = read_json(run_dir.file("distill.json"))
        entries = [*stored["variants"].values(), *stored.get("depth_sweep", [])]
        return [ck / "distill_rollouts.safetensors",
                *(run_dir.path / e["checkpoint"] for e in entries if e.get("checkpoint")),
                run_dir.file("distill.json")]
    if stage == "evaluate":
        return [run_dir.file("results.json"), run_dir.file("results.md")]
    if stage == "explain":
        return [run_dir.file("explain.json"), *sorted(p for p in run_dir.figures.iterdir()
                                                      if p.is_file())]
    raise KeyError(stage)


def finish(cfg: Config, run_dir: RunDir, stage: str, started: float, **extra: Any) -> None:
    """Mark `stage` done with its fingerprint, its artifacts' checksums and its wall time."""
    run_dir.mark_done(stage, cfg.stage_fingerprint(stage),
                      artifacts=stage_artifacts(cfg, run_dir, stage),
                      seconds=time.perf_counter() - started, **extra)


SKILL_FILES = (f"{FINAL_MODEL_NAME}.safetensors", f"{FINAL_MODEL_NAME}.json")
"""What a finished Stage 1 leaves in `checkpoints/` for the later stages."""


def find_reusable_skills(cfg: Config) -> RunDir | None:
    """Another run directory whose Stage 1 finished under this run's Stage-1 fingerprint (same
    dataset, seed and pretrain settings; the task plays no part), with its skill files."""
    if not cfg.reuse_skills:
        return None
    root = cfg.skill_cache if cfg.skill_cache is not None else cfg.runs_root
    return find_finished(root, "pretrain", cfg.stage_fingerprint("pretrain"), REUSED_SKILL_FILES,
                         exclude=cfg.run_dir_path)


REUSED_SKILL_FILES = (*(f"checkpoints/{f}" for f in SKILL_FILES), "pretrain.json")
"""What another run's finished Stage 1 lends this one: the final skill model and its report."""


def copy_skills(source: RunDir, run_dir: RunDir) -> None:
    """Copy `source`'s final skill model and Stage-1 report into `run_dir`, each atomically."""
    run_dir.copy_from(source, REUSED_SKILL_FILES)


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


def stored_trees(run_dir: RunDir) -> tuple[list[StoredTree], list[StoredTree]]:
    """Stage 3's trees as distill.json lists them: the results table's (in table order), then
    the depth sweep's (shallowest first; keyed `DC+D depth <d>`)."""
    path = run_dir.file("distill.json")
    stored = read_json(path)
    if not isinstance(stored, dict) or not isinstance(stored.get("variants"), dict):
        raise ArtifactError(f"{path}: no 'variants'; run `skilltree distill` again")

    def load(name: str, entry: dict[str, Any]) -> StoredTree:
        rel = entry.get("checkpoint", None if "unavailable" in entry else
                        f"checkpoints/{_SLUGS.get(name, '')}.json")
        tree = None if rel is None else DistilledTree.load(run_dir.path / rel)
        return StoredTree(name, tree, entry)

    table = [load(name, entry) for name, entry in stored["variants"].items()]
    depths = [load(str(e["name"]), e) for e in stored.get("depth_sweep", [])]
    return table, depths


def distilled(run_dir: RunDir) -> dict[str, DistilledTree]:
    """Stage 3's fitted trees of the results table by name (unavailable ones left out)."""
    return {t.name: t.tree for t in stored_trees(run_dir)[0] if t.tree is not None}
