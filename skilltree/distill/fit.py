"""Fitting the distilled CART: clean, split by trajectory, drop constant features, measure fidelity.

Fidelity is measured on held-out trajectories, never on the training set, so it says how well
the tree imitates the policy on episodes it did not fit.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from sklearn.tree import DecisionTreeClassifier

from skilltree.config.distill import BEST_OF, DistillConfig
from skilltree.distill.dataset import HighLevelDataset, dc_filter
from skilltree.distill.tree import DistilledTree
from skilltree.errors import DatasetError, SkillTreeError


def constant_features(states: np.ndarray, names: Sequence[str]) -> list[str]:
    """Names of the features that take a single value over `states` (N, D).

    A constant feature carries no information about the skill in this data, and a tree that tests
    it would be explained by something the policy never saw vary; they are left out of the fit.
    Values are compared as float32, the precision the tree sees: a feature that varies only below
    it could never be split on either.
    """
    states = np.asarray(states, dtype=np.float32)
    if states.ndim != 2 or states.shape[1] != len(names):
        raise SkillTreeError(
            f"constant_features: states of shape {states.shape} do not match {len(names)} names"
        )
    if states.shape[0] == 0:
        return list(names)
    is_constant = np.all(states == states[:1], axis=0)
    return [name for name, c in zip(names, is_constant, strict=True) if c]


def fit_distilled_tree(
    data: HighLevelDataset,
    feature_names: Sequence[str],
    skill_names: Sequence[str],
    config: DistillConfig,
    extra: HighLevelDataset | None = None,
) -> tuple[DistilledTree, dict[str, Any]]:
    """Clean, split by trajectory, drop constant features, fit the CART and measure fidelity.

    `extra` (the states DAgger's CART roll-outs visited, labelled by the policy) joins the
    training set as it is: it is neither cleaned (its labels are the policy's, not the CART's
    executed choices) nor held out, so `fidelity` stays measured on the policy's own held-out
    trajectories whatever `extra` holds.

    Returns the tree and a report: `fidelity` is the tree's agreement with the policy's most
    likely skill on the held-out trajectories' states (None when nothing is held out),
    `train_agreement` its agreement with its own training targets, plus sizes and what was dropped.
    The held-out trajectories are `dc_filter(data, dc_threshold).split_by_trajectory(
    heldout_fraction, np.random.default_rng(seed))[1]`, so a caller can reproduce the split.
    Constant features are found on the training trajectories, the only states the fit sees.
    """
    feature_names = [str(n) for n in feature_names]
    if data.states.shape[1] != len(feature_names):
        raise SkillTreeError(
            f"fit_distilled_tree: states have {data.states.shape[1]} features but "
            f"{len(feature_names)} feature names were given"
        )
    if len(set(feature_names)) != len(feature_names):
        raise SkillTreeError("fit_distilled_tree: feature names must be unique")
    n_skills = len(skill_names)
    top = max(int(data.labels.max()), int(data.most_likely().max())) if data.n_states else -1
    if top >= n_skills:
        raise SkillTreeError(
            f"fit_distilled_tree: skill labels reach {top} but only {n_skills} skill names were "
            f"given"
        )

    cleaned = dc_filter(data, config.dc_threshold)
    if cleaned.n_states == 0:
        best = int(data.completed.max()) if data.n_trajectories else 0
        raise DatasetError(
            f"data cleaning kept no trajectory: none completed more than {config.dc_threshold} "
            f"subtasks (best: {best}); lower dc_threshold or improve the policy"
        )
    rng = np.random.default_rng(config.seed)
    train, heldout = cleaned.split_by_trajectory(config.heldout_fraction, rng)
    n_policy_train_states = train.n_states
    if extra is not None:
        if extra.states.shape[1] != len(feature_names):
            raise SkillTreeError(
                f"fit_distilled_tree: extra states have {extra.states.shape[1]} features but "
                f"{len(feature_names)} feature names were given"
            )
        train = HighLevelDataset.concatenate([train, extra])

    dropped = constant_features(train.states, feature_names)
    used_columns = [i for i, n in enumerate(feature_names) if n not in set(dropped)]
    if not used_columns:
        raise DatasetError(
            "every state feature is constant over the training trajectories; nothing to split on"
        )
    targets = train.most_likely() if config.labels == "most_likely" else train.labels

    x_train = np.ascontiguousarray(train.states[:, used_columns].astype(np.float32))
    candidates = BEST_OF if config.criterion == "best" else (config.criterion,)
    fits = {
        criterion: DecisionTreeClassifier(
            criterion=criterion,
            max_depth=config.max_depth,
            min_samples_leaf=config.min_samples_leaf,
            random_state=config.seed,
        ).fit(x_train, targets)
        for criterion in candidates
    }
    agreement = {c: float(np.mean(f.predict(x_train) == targets)) for c, f in fits.items()}
    est = fits[max(agreement, key=agreement.__getitem__)]  # max keeps the first of equals: gini
    # Fitting on a bare array leaves no names; record the caller's, as fitting a DataFrame would.
    est.feature_names_in_ = np.asarray([feature_names[i] for i in used_columns], dtype=object)
    tree = DistilledTree(est, feature_names, used_columns, skill_names)

    train_pred = tree.predict(train.states)
    fidelity = majority = None
    if heldout.n_states:
        heldout_ref = heldout.most_likely()
        fidelity = float(np.mean(tree.predict(heldout.states) == heldout_ref))
        # What always predicting the commonest training target would score: context for fidelity.
        majority = float(np.mean(heldout_ref == np.bincount(targets).argmax()))
    report = {
        "fidelity": fidelity,
        "fidelity_majority_baseline": majority,
        "train_agreement": float(np.mean(train_pred == targets)),
        "train_fidelity": float(np.mean(train_pred == train.most_likely())),
        "n_leaves": tree.n_leaves,
        "depth": tree.depth,
        "criterion": est.criterion,
        "criterion_train_agreement": agreement,
        "constant_features": dropped,
        "used_features": tree.used_feature_names,
        "labels": config.labels,
        "fidelity_reference": (
            "argmax policy_probs" if data.policy_probs is not None else "recorded labels"
        ),
        "dc_threshold": config.dc_threshold,
        "n_trajectories": data.n_trajectories,
        "n_trajectories_kept": cleaned.n_trajectories,
        "n_train_trajectories": train.n_trajectories,
        "n_heldout_trajectories": heldout.n_trajectories,
        "n_train_states": train.n_states,
        "n_heldout_states": heldout.n_states,
        "n_extra_states": train.n_states - n_policy_train_states,
    }
    return tree, report
