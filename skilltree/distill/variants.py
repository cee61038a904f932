"""The distilled trees one set of roll-outs gives: the paper's D and DC+D, ours, and the
paper's DC+D at smaller depths.

The paper's trees are fitted as the paper describes them: a CART of depth `max_depth` with the
gini criterion on the policy's most likely skills; D on every roll-out, DC+D on those that
completed MORE than `dc_threshold` subtasks. That threshold is never lowered: when too few
roll-outs pass to fit and hold out, the tree is not fitted and its outcome says why, so a table
shows "n/a" under the paper's name rather than another tree. Our trees use the configuration's
`criterion`, `labels` and `min_samples_leaf`, our DC+D lowers its threshold while fewer than
`dc_min_fraction` of the roll-outs pass, and DAgger starts from our DC+D; each is a row of its
own name.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from skilltree.config.distill import DistillConfig
from skilltree.distill.dagger import TreeRollout, distill_with_dagger
from skilltree.distill.dataset import (
    HighLevelDataset,
    effective_dc_threshold,
    min_trajectories_to_split,
)
from skilltree.distill.fit import fit_distilled_tree
from skilltree.distill.tree import DistilledTree
from skilltree.errors import DatasetError, SkillTreeError


@dataclass(frozen=True)
class TreeSpec:
    """One distilled tree a run fits: how, and under which name it is saved and reported."""

    name: str
    """Its key in distill.json; its results row is ``SkillTree <name>``."""
    slug: str
    """Its checkpoint, ``checkpoints/<slug>.json``."""
    paper: bool
    """Fitted with the paper's settings (`paper_settings`), the threshold never lowered."""
    cleaned: bool
    """Fitted on the roll-outs data cleaning keeps (DC) rather than on all of them."""
    dagger: bool = False
    """Refitted by DAgger, starting from our DC+D tree."""
    depth: int | None = None
    """The CART depth of a depth-sweep tree; None: `max_depth`."""


PAPER_D = TreeSpec("D", "distilled_D", paper=True, cleaned=False)
"""The paper's SkillTree D: gini on every roll-out."""
PAPER_DCD = TreeSpec("DC+D", "distilled_DCD", paper=True, cleaned=True)
"""The paper's SkillTree DC+D: gini on the roll-outs completing more than `dc_threshold`."""
OURS_D = TreeSpec("D (ours: best criterion)", "distilled_D_best", paper=False, cleaned=False)
"""D with our settings (by default the `best` criterion)."""
OURS_DCD = TreeSpec("DC+D (ours: best criterion, threshold fallback)", "distilled_DCD_best",
                    paper=False, cleaned=True)
"""DC+D with our settings and the `dc_min_fraction` fallback of the threshold."""
DAGGER = TreeSpec("DC+D+DAgger", "distilled_DCD_dagger", paper=False, cleaned=True, dagger=True)
"""Ours: our DC+D refitted on the states its own roll-outs visit, labelled by the policy."""


def ours_trees(config: DistillConfig) -> tuple[TreeSpec, TreeSpec]:
    """Our D and DC+D, named after the criterion `config` fits them with: `OURS_D`, `OURS_DCD`
    at the default `best`, so a row's name always says which criterion made it."""
    if config.criterion == "best":
        return OURS_D, OURS_DCD
    c = config.criterion
    return (replace(OURS_D, name=f"D (ours: {c} criterion)", slug=f"distilled_D_{c}"),
            replace(OURS_DCD, name=f"DC+D (ours: {c} criterion, threshold fallback)",
                    slug=f"distilled_DCD_{c}"))


def planned_trees(config: DistillConfig) -> tuple[TreeSpec, ...]:
    """The trees of the results table, in its order (the paper's first, the refined last)."""
    return (PAPER_D, PAPER_DCD, *ours_trees(config)) + ((DAGGER,) if config.dagger_rounds else ())


def depth_trees(config: DistillConfig) -> tuple[TreeSpec, ...]:
    """The paper's DC+D at each depth of `config.depth_sweep`, shallowest first."""
    return tuple(TreeSpec(f"DC+D depth {d}", f"distilled_DCD_depth{d}", paper=True,
                          cleaned=True, depth=d) for d in sorted(config.depth_sweep))


def paper_settings(config: DistillConfig, depth: int | None = None) -> DistillConfig:
    """`config` as the paper's trees are fitted: gini, most likely skills as labels, sklearn's
    default leaf size, depth `depth` (default `max_depth`); split and seed unchanged."""
    return replace(config, criterion="gini", labels="most_likely", min_samples_leaf=1,
                   max_depth=config.max_depth if depth is None else depth)


@dataclass(frozen=True)
class FittedTree:
    """What fitting one `TreeSpec` gave: the tree, or None and the reason in the report."""

    spec: TreeSpec
    tree: DistilledTree | None
    report: dict[str, Any]
    """`fit_distilled_tree`'s report (plus DAgger's rounds) and `paper`, `dc_threshold_used`,
    `dc_threshold_configured`; when `tree` is None, `unavailable` says why."""

    @property
    def unavailable(self) -> str | None:
        return self.report.get("unavailable")


def fit_trees(data: HighLevelDataset, feature_names: Sequence[str],
              skill_names: Sequence[str], config: DistillConfig,
              rollout: TreeRollout | None = None) -> list[FittedTree]:
    """Every tree of `planned_trees(config)` from the same roll-outs, in that order.

    `rollout` (see `TreeRollout`) is needed when `config.dagger_rounds` > 0.
    """
    if config.dagger_rounds and rollout is None:
        raise SkillTreeError("fit_trees: DAgger rounds are configured but no roll-out function "
                             "was given")
    ours_dc = config.dc_threshold
    if ours_dc is not None:
        ours_dc = effective_dc_threshold(data.completed, ours_dc, config.dc_min_fraction)
    fitted: dict[str, FittedTree] = {}
    for spec in planned_trees(config):
        if not spec.dagger:
            threshold = None if not spec.cleaned else (
                config.dc_threshold if spec.paper else ours_dc)
            fitted[spec.name] = _fit(spec, data, feature_names, skill_names, config, threshold)
            continue
        ours_dcd = ours_trees(config)[1]
        start = fitted[ours_dcd.name]
        settings = replace(config, dc_threshold=ours_dc)
        if start.tree is None:
            fitted[spec.name] = _unavailable(spec, data, settings, config,
                                             f"its start tree, {ours_dcd.name}, is n/a: "
                                             f"{start.unavailable}")
            continue
        tree, report = distill_with_dagger(data, feature_names, skill_names, settings, rollout,
                                           start=(start.tree, start.report))
        fitted[spec.name] = FittedTree(spec, tree, {**report, **_origin(spec, settings, config)})
    return list(fitted.values())


def fit_paper_trees(data: HighLevelDataset, feature_names: Sequence[str],
                    skill_names: Sequence[str], config: DistillConfig) -> list[FittedTree]:
    """The paper's D and DC+D alone (e.g. for another policy over the same skills)."""
    return [_fit(spec, data, feature_names, skill_names, config,
                 config.dc_threshold if spec.cleaned else None) for spec in (PAPER_D, PAPER_DCD)]


def fit_depth_sweep(data: HighLevelDataset, feature_names: Sequence[str],
                    skill_names: Sequence[str], config: DistillConfig) -> list[FittedTree]:
    """The paper's DC+D at every depth of `config.depth_sweep`, from the same roll-outs."""
    return [_fit(spec, data, feature_names, skill_names, config, config.dc_threshold)
            for spec in depth_trees(config)]


def _fit(spec: TreeSpec, data: HighLevelDataset, feature_names: Sequence[str],
         skill_names: Sequence[str], config: DistillConfig,
         threshold: int | None) -> FittedTree:
    settings = replace(paper_settings(config, spec.depth) if spec.paper else config,
                       dc_threshold=threshold)
    kept = _kept(data, threshold)
    need = min_trajectories_to_split(settings.heldout_fraction)
    if kept < need:
        return _unavailable(spec, data, settings, config, _too_few(data, threshold, kept, need,
                                                                   spec.paper))
    try:
        tree, report = fit_distilled_tree(data, feature_names, skill_names, settings)
    except DatasetError as exc:  # e.g. every feature constant on the kept trajectories
        return _unavailable(spec, data, settings, config, str(exc))
    return FittedTree(spec, tree, {**report, **_origin(spec, settings, config)})


def _kept(data: HighLevelDataset, threshold: int | None) -> int:
    if threshold is None:
        return data.n_trajectories
    return int(np.sum(data.completed > threshold))


def _too_few(data: HighLevelDataset, threshold: int | None, kept: int, need: int,
             paper: bool) -> str:
    if threshold is None:
        return f"{data.n_trajectories} roll-out(s); fitting and holding out needs {need}"
    best = int(data.completed.max()) if data.n_trajectories else 0
    why = (f"{kept} of {data.n_trajectories} roll-outs completed more than {threshold} "
           f"subtasks (best {best}); fitting and holding out needs {need}")
    return why + ("; the paper's threshold is not lowered" if paper else "")


def _origin(spec: TreeSpec, settings: DistillConfig, config: DistillConfig) -> dict[str, Any]:
    return {"paper": spec.paper, "dc_threshold_used": settings.dc_threshold,
            "dc_threshold_configured": config.dc_threshold if spec.cleaned else None,
            "max_depth": settings.max_depth}


def _unavailable(spec: TreeSpec, data: HighLevelDataset, settings: DistillConfig,
                 config: DistillConfig, reason: str) -> FittedTree:
    return FittedTree(spec, None, {
        "unavailable": reason, "n_leaves": None, "depth": None, "fidelity": None,
        "criterion": settings.criterion, "labels": settings.labels,
        "dc_threshold": settings.dc_threshold, "n_trajectories": data.n_trajectories,
        "n_trajectories_kept": _kept(data, settings.dc_threshold),
        **_origin(spec, settings, config)})
