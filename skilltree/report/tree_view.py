"""The distilled tree as nested data: what the report's interactive tree shows at each node.

Read straight from the fitted sklearn arrays (`tree_.feature`, `threshold`, `n_node_samples`,
`value`), so the page shows the tree that acts, not a re-derivation; node ids are sklearn's, the
same ids `decision_path_text` prints.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from skilltree.distill import DistilledTree
from skilltree.errors import SkillTreeError


@dataclass(frozen=True)
class TreeNode:
    """One node of a distilled tree; an inner node tests `feature <= threshold`."""

    id: int
    """sklearn node id."""
    depth: int
    """Root = 0."""
    n_samples: int
    """Training states that reached this node (`tree_.n_node_samples`)."""
    skill: int
    """The majority skill among those states (what the node would choose as a leaf)."""
    skill_name: str
    share: float
    """Fraction of the node's training states labelled with `skill`."""
    feature: str | None = None
    """Tested feature (inner nodes); None at a leaf."""
    feature_index: int | None = None
    """Its column among the tree's used features (`tree_.feature`)."""
    threshold: float | None = None
    """Split threshold; `value <= threshold` goes to `children[0]` ("yes")."""
    description: str = ""
    """The skill's measured description (leaves; empty when none was given)."""
    children: tuple[TreeNode, ...] = ()
    """(yes, no) = (left, right) children; empty at a leaf."""

    @property
    def is_leaf(self) -> bool:
        return not self.children

    @property
    def rule(self) -> str:
        """The node's test in words, e.g. 'kettle_x <= 0.4121'; '' at a leaf."""
        if self.feature is None or self.threshold is None:
            return ""
        return f"{self.feature} <= {self.threshold:.4g}"


def tree_view(tree: DistilledTree, skill_descriptions: Sequence[str] | None = None) -> TreeNode:
    """The root `TreeNode` of `tree`, its subtree nested below it.

    `skill_descriptions[k]` describes skill index k (as explain.json's `skill_descriptions`).
    """
    n_skills = len(tree.skill_names)
    if skill_descriptions is not None and len(skill_descriptions) != n_skills:
        raise SkillTreeError(
            f"tree_view: {len(skill_descriptions)} skill descriptions for {n_skills} skills"
        )
    t = tree.estimator.tree_
    classes = np.asarray(tree.estimator.classes_)
    names = tree.used_feature_names

    def build(node: int, depth: int) -> TreeNode:  # recursion depth <= tree depth
        fractions = np.asarray(t.value[node, 0], dtype=np.float64)
        total = float(fractions.sum())
        best = int(np.argmax(fractions))
        skill = int(classes[best])
        left, right = int(t.children_left[node]), int(t.children_right[node])
        common = {
            "id": node,
            "depth": depth,
            "n_samples": int(t.n_node_samples[node]),
            "skill": skill,
            "skill_name": tree.skill_names[skill],
            "share": float(fractions[best] / total) if total > 0 else 0.0,
        }
        if left == -1:
            text = skill_descriptions[skill] if skill_descriptions is not None else ""
            return TreeNode(**common, description=str(text))
        feat = int(t.feature[node])
        return TreeNode(
            **common,
            feature=names[feat],
            feature_index=feat,
            threshold=float(t.threshold[node]),
            children=(build(left, depth + 1), build(right, depth + 1)),
        )

    return build(0, 0)


def iter_nodes(root: TreeNode) -> Iterator[TreeNode]:
    """Every node below and including `root`, depth first, yes-branch before no-branch."""
    stack = [root]
    while stack:
        node = stack.pop()
        yield node
        stack.extend(reversed(node.children))
