"""DAgger for the distilled tree: refit the CART on the states it visits, labelled by the policy.

A tree fitted only to the policy's own roll-outs makes a few mistakes per episode, each leading
into states the policy never visited; labelling those states with the policy's choice closes that
gap (Ross et al. 2011; the policy-extraction step of VIPER, Bastani et al. 2018).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from skilltree.config.distill import DistillConfig
from skilltree.distill.dataset import HighLevelDataset
from skilltree.distill.fit import fit_distilled_tree
from skilltree.distill.tree import DistilledTree
from skilltree.errors import DatasetError

TreeRollout = Callable[[DistilledTree, int], HighLevelDataset]
"""(tree, round) -> the trajectories of `tree` acting, with the POLICY's pi_h(.|s) and skill
labels recorded at every state it visited (`completed` counts the tree's own subtasks)."""


def distill_with_dagger(
    data: HighLevelDataset,
    feature_names: Sequence[str],
    skill_names: Sequence[str],
    config: DistillConfig,
    rollout: TreeRollout,
    start: tuple[DistilledTree, dict[str, Any]] | None = None,
) -> tuple[DistilledTree, dict[str, Any]]:
    """Fit on `data`, then `config.dagger_rounds` times: roll out the tree, add what it visited
    (labelled by the policy) to the training set, refit. Returns the selected fit.

    `start` is the plain fit `fit_distilled_tree(data, feature_names, skill_names, config)`
    when the caller already has it (the pipeline's DC+D tree); it is not fitted again.
    `rollout(tree, r)` must use fresh seeds for every `r`: round r = dagger_rounds + 1 is the
    selection roll-out of the last refit.

    The report is the selected fit's, plus `dagger`: per round, the CART that acted (round r
    acts with the tree of round r-1; round 1 with the plain fit) and how it did, i.e. its mean
    completed subtasks over its roll-outs and its agreement with the policy's most likely
    skill on the states it visited, measured before those states were added to the fit; and
    `dagger_selected_round`, the round whose refit was kept (0: the plain fit).
    """
    if start is None:
        start = fit_distilled_tree(data, feature_names, skill_names, config)
    fits = [(start[0], dict(start[1]))]
    visited: list[HighLevelDataset] = []
    rounds = []
    last = config.dagger_rounds + (1 if config.dagger_select and config.dagger_rounds else 0)
    for r in range(1, last + 1):
        tree = fits[-1][0]
        new = rollout(tree, r)
        if new.n_states == 0:
            raise DatasetError(f"DAgger round {r}: the CART roll-outs recorded no state")
        rounds.append({
            "round": r,
            "acting_tree_leaves": tree.n_leaves,
            "acting_tree_acs": float(np.mean(new.completed)),
            "on_tree_fidelity": float(np.mean(tree.predict(new.states) == new.most_likely())),
            "states_added": new.n_states if r <= config.dagger_rounds else 0,
        })
        if r > config.dagger_rounds:
            break  # the selection roll-out: scored, not learned from
        visited.append(new)
        fits.append(fit_distilled_tree(data, feature_names, skill_names, config,
                                       extra=HighLevelDataset.concatenate(visited)))
    if config.dagger_select and config.dagger_rounds:
        scores = [r["acting_tree_acs"] for r in rounds]  # scores[i] belongs to fits[i]
        selected = max(range(len(scores)), key=lambda i: (scores[i], i))
    else:
        selected = len(fits) - 1
    tree, report = fits[selected][0], dict(fits[selected][1])
    report["dagger"] = rounds
    report["dagger_rounds"] = config.dagger_rounds
    report["dagger_selected_round"] = selected
    return tree, report
