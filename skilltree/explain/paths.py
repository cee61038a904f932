"""Why did the distilled tree pick this skill here? The root-to-leaf tests for one state, in words.

The path is read from sklearn's own `decision_path`, not re-derived, so the explanation is the
tree's actual computation; each test is shown on the float32 value sklearn compares.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from skilltree.distill import DistilledTree
from skilltree.errors import SkillTreeError


@dataclass(frozen=True)
class DecisionStep:
    """One test on the path: at `node`, feature `feature` of the state against `threshold`."""

    node: int
    """Node id in the sklearn tree."""
    feature: str
    """Name of the tested state feature."""
    value: float
    """The state's value of that feature, as the float32 sklearn compares."""
    threshold: float
    """The split threshold; `value <= threshold` goes to the left child."""
    went_left: bool
    """Which child the state went to, read from sklearn's `decision_path`."""
    child: int
    """The node id it went to."""


def decision_steps(tree: DistilledTree, state: np.ndarray) -> tuple[list[DecisionStep], int]:
    """The tests along `state`'s root-to-leaf path and the leaf reached, from sklearn's path."""
    x = tree.used_inputs(np.asarray(state))
    if x.shape[0] != 1:
        raise SkillTreeError(f"decision_steps explains one state, got {x.shape[0]}")
    visited = set(tree.decision_path(state).indices.tolist())
    t = tree.estimator.tree_
    names = tree.used_feature_names
    steps: list[DecisionStep] = []
    node = 0
    while t.children_left[node] != -1:
        left, right = int(t.children_left[node]), int(t.children_right[node])
        if (left in visited) == (right in visited):
            raise SkillTreeError(f"decision path is not a single root-to-leaf path at node {node}")
        child = left if left in visited else right
        feat = int(t.feature[node])
        steps.append(
            DecisionStep(
                node=node,
                feature=names[feat],
                value=float(x[0, feat]),
                threshold=float(t.threshold[node]),
                went_left=child == left,
                child=child,
            )
        )
        node = child
    return steps, node


def format_comparison(value: float, threshold: float) -> str:
    """'v <= t' or 'v > t' with the fewest digits (at least 2) that keep the relation visible.

    Rounding both to 2 digits would print "0.85 > 0.85" for 0.8501 vs 0.85; more digits are used
    until the printed numbers compare the same way the real ones do.
    """
    goes_left = value <= threshold
    op = "<=" if goes_left else ">"
    for digits in range(2, 18):
        v, t = f"{value:.{digits}g}", f"{threshold:.{digits}g}"
        shown_left = float(v) <= float(t)
        if shown_left == goes_left and (v != t or value == threshold):
            return f"{v} {op} {t}"
    return f"{value!r} {op} {threshold!r}"


def decision_path_text(
    tree: DistilledTree,
    state: np.ndarray,
    skill_descriptions: Sequence[str] | None = None,
) -> list[str]:
    """One line per test on `state`'s path ("node 0: angle = 0.12 <= 0.85, so go left"),
    ending with the leaf and the skill it chooses."""
    steps, leaf = decision_steps(tree, state)
    lines = [
        f"node {s.node}: {s.feature} = {format_comparison(s.value, s.threshold)}, "
        f"so go {'left' if s.went_left else 'right'}"
        for s in steps
    ]
    t = tree.estimator.tree_
    fractions = t.value[leaf, 0]
    skill = int(tree.estimator.classes_[int(np.argmax(fractions))])
    name = tree.skill_names[skill]
    if skill_descriptions is not None and skill_descriptions[skill]:
        name = f"{name} ({skill_descriptions[skill]})"
    lines.append(
        f"leaf {leaf} (n = {int(t.n_node_samples[leaf])} training states, "
        f"{float(np.max(fractions)):.0%} of them labelled with this skill): choose {name}"
    )
    return lines
