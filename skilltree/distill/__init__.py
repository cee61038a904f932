"""Stage 3: distil the high-level policy into a CART decision tree (pure core, no env rollouts).

The caller rolls out the trained high-level policy and records, at every high-level step, the
state, the skill the policy executed and (ideally) its full distribution pi_h(.|s). This package
turns those records into a scikit-learn `DecisionTreeClassifier` over the state, with the
caller's feature names, and measures how faithful it is.

Three choices differ from the authors' public code on purpose (see the method notes):

- labels are the policy's most likely skill by default (the code used sampled skills);
- fidelity is measured on states of held-out trajectories, never on the training set;
- features that are constant in the data (Kitchen's 30 goal dimensions) are reported and left
  out of the fit, so the tree can never test them.

`variants` names the trees one set of roll-outs gives: the paper's D and DC+D (gini, the
cleaning threshold never lowered; a tree too few roll-outs pass for is reported as unavailable,
with the reason), the paper's DC+D at smaller depths, and our trees as rows of their own:
`DistillConfig.criterion="best"` fits one tree with gini and one with entropy and keeps the one
that fits its training targets better, since greedy CART's first splits can trap either
criterion; our DC+D lowers its threshold while too few roll-outs pass; `distill_with_dagger`
refits the CART on the states it visits itself, labelled by the policy, and keeps the round
whose own roll-outs completed the most subtasks (a refit can also make things worse).

Modules: `dataset` (the records and data cleaning), `tree` (the fitted tree and its JSON
artifact), `fit` (one fit and its fidelity report), `dagger` (the DAgger loop), `variants`
(which trees a run fits, and how).
"""

from skilltree.config.distill import DistillConfig
from skilltree.distill.dagger import TreeRollout, distill_with_dagger
from skilltree.distill.dataset import (
    HighLevelDataset,
    dc_filter,
    effective_dc_threshold,
    min_trajectories_to_split,
)
from skilltree.distill.fit import constant_features, fit_distilled_tree
from skilltree.distill.tree import TREE_FORMAT, TREE_FORMAT_VERSION, DistilledTree
from skilltree.distill.variants import (
    DAGGER,
    OURS_D,
    OURS_DCD,
    PAPER_D,
    PAPER_DCD,
    FittedTree,
    TreeSpec,
    depth_trees,
    fit_depth_sweep,
    fit_trees,
    ours_trees,
    paper_settings,
    planned_trees,
)

__all__ = [
    "DAGGER",
    "OURS_D",
    "OURS_DCD",
    "PAPER_D",
    "PAPER_DCD",
    "TREE_FORMAT",
    "TREE_FORMAT_VERSION",
    "DistillConfig",
    "DistilledTree",
    "FittedTree",
    "HighLevelDataset",
    "TreeRollout",
    "TreeSpec",
    "constant_features",
    "dc_filter",
    "depth_trees",
    "distill_with_dagger",
    "effective_dc_threshold",
    "fit_depth_sweep",
    "fit_distilled_tree",
    "fit_trees",
    "min_trajectories_to_split",
    "paper_settings",
    "ours_trees",
    "planned_trees",
]
