"""The distilled tree as a figure, as Graphviz source, and as text rules.

The figure is drawn here rather than with `sklearn.tree.plot_tree`, whose top-down layout makes
the 64 leaves of a depth-6 tree overlap. Here the root sits on the left and each leaf gets its own
row, so every label stays readable at any size; node ids match `decision_path_text`.

Figures use matplotlib's object API (`Figure`, no pyplot), so they need no display, never change
the global backend and are written atomically as PNG and SVG. Graphviz's `dot` program is optional:
the `.dot` source is always written, and rendered only when `dot` is on the PATH.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from sklearn.tree import export_graphviz, export_text

from skilltree.distill import DistilledTree
from skilltree.errors import SkillTreeError
from skilltree.io import atomic_path, write_text

ROW_INCHES = 0.3
"""Vertical space per leaf row."""
LEVEL_INCHES = 2.9
"""Horizontal space per tree level, enough for 'feature_name <= 0.123' at 8 pt."""


def save_figure(fig: Figure, path_stem: str | os.PathLike[str], dpi: float = 100) -> list[Path]:
    """Write `fig` to `<stem>.png` and `<stem>.svg` atomically; return both paths."""
    stem = Path(path_stem)
    out = []
    for fmt in ("png", "svg"):
        path = stem.with_name(f"{stem.name}.{fmt}")
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=fmt, dpi=dpi, bbox_inches="tight")
        out.append(path)
    return out


def tree_rules_text(tree: DistilledTree) -> str:
    """The tree as nested if/else rules with the caller's feature and skill names."""
    est = tree.estimator
    return export_text(
        est,
        feature_names=tree.used_feature_names,
        class_names=[tree.skill_names[int(c)] for c in est.classes_],
        show_weights=False,
        decimals=4,
    )


def tree_layout(tree: DistilledTree) -> tuple[np.ndarray, np.ndarray]:
    """(level, row) position of every node: leaves in left-to-right order take rows 0, 1, ...,
    an inner node sits halfway between its children's rows, one level right of its parent."""
    t = tree.estimator.tree_
    level = np.zeros(t.node_count, dtype=np.int64)
    row = np.zeros(t.node_count, dtype=np.float64)
    next_row = 0

    def place(node: int, depth: int) -> None:  # recursion depth <= tree depth
        nonlocal next_row
        level[node] = depth
        left, right = int(t.children_left[node]), int(t.children_right[node])
        if left == -1:
            row[node] = next_row
            next_row += 1
            return
        place(left, depth + 1)
        place(right, depth + 1)
        row[node] = 0.5 * (row[left] + row[right])

    place(0, 0)
    return level, row


def _leaf_skill(tree: DistilledTree, node: int) -> tuple[int, float]:
    fractions = tree.estimator.tree_.value[node, 0]
    k = int(np.argmax(fractions))
    return int(tree.estimator.classes_[k]), float(fractions[k])


def plot_distilled_tree(
    tree: DistilledTree,
    path_stem: str | os.PathLike[str],
    skill_descriptions: Sequence[str] | None = None,
) -> list[Path]:
    """Draw the tree (feature tests, thresholds, n per node, the skill at each leaf) to
    `<stem>.png/.svg`, write `<stem>.dot`, and render `<stem>_graphviz.svg/.png` when `dot` exists.

    Returns the paths written.
    """
    fig = draw_distilled_tree(tree, skill_descriptions)
    # Very tall trees (a depth-10 CART has ~1000 rows) would exceed matplotlib's pixel limits.
    dpi = min(150.0, 30000.0 / float(fig.get_size_inches()[1]))
    return save_figure(fig, path_stem, dpi=dpi) + write_graphviz(tree, path_stem)


def draw_distilled_tree(
    tree: DistilledTree, skill_descriptions: Sequence[str] | None = None
) -> Figure:
    """The tree drawn root-left, one row per leaf: inner nodes '#id feature <= t  n=..', leaves
    '#id skill  n=..  (share of the leaf's training states with that skill)'."""
    n_skills = len(tree.skill_names)
    if skill_descriptions is not None and len(skill_descriptions) != n_skills:
        raise SkillTreeError(
            f"draw_distilled_tree: {len(skill_descriptions)} skill descriptions for "
            f"{n_skills} skills"
        )
    t = tree.estimator.tree_
    level, row = tree_layout(tree)
    n_rows = int(row.max()) + 1
    n_levels = int(level.max()) + 1
    cmap = colormaps["tab20"] if n_skills > 10 else colormaps["tab10"]

    height = max(3.0, ROW_INCHES * n_rows + 1.0)
    fig = Figure(figsize=(LEVEL_INCHES * n_levels + 4.0, height))
    ax = fig.add_axes((0.01, 0.01, 0.78, 0.96))
    ax.set_xlim(-0.1, n_levels + 0.2)
    ax.set_ylim(n_rows - 0.5, -0.5)
    ax.axis("off")
    names = tree.used_feature_names
    box = {"boxstyle": "round,pad=0.25", "linewidth": 0.6}
    for node in range(t.node_count):
        x, y = float(level[node]), float(row[node])
        left, right = int(t.children_left[node]), int(t.children_right[node])
        n = int(t.n_node_samples[node])
        if left == -1:
            skill, purity = _leaf_skill(tree, node)
            label = f"#{node}  {tree.skill_names[skill]}  n={n}  ({purity:.0%})"
            ax.text(
                x,
                y,
                label,
                fontsize=7.5,
                va="center",
                ha="left",
                bbox={**box, "facecolor": cmap(skill % cmap.N), "alpha": 0.45},
            )
            continue
        label = f"#{node}  {names[int(t.feature[node])]} <= {t.threshold[node]:.4g}  n={n}"
        ax.text(
            x, y, label, fontsize=7.5, va="center", ha="left", bbox={**box, "facecolor": "white"}
        )
        for child, word in ((left, "yes"), (right, "no")):
            cx, cy = float(level[child]), float(row[child])
            ax.plot([x + 0.02, x + 0.02, cx], [y, cy, cy], color="0.55", linewidth=0.7, zorder=0)
            # Just left of the child, past the end of this node's box.
            ax.text(cx - 0.03, cy, word, fontsize=6, va="bottom", ha="right", color="0.35")
    ax.set_title(
        f"Distilled tree: {tree.n_leaves} leaves, depth {tree.depth} (yes = the test holds, go up)",
        fontsize=10,
        loc="left",
    )
    used = sorted({_leaf_skill(tree, node)[0] for node in np.flatnonzero(t.children_left == -1)})
    descriptions = skill_descriptions or [""] * n_skills
    handles = [
        Patch(
            facecolor=cmap(k % cmap.N),
            alpha=0.45,
            label=tree.skill_names[k] + (f": {descriptions[k]}" if descriptions[k] else ""),
        )
        for k in used
    ]
    fig.legend(
        handles=handles,
        loc="upper left",
        bbox_to_anchor=(0.8, 0.97),
        fontsize=8,
        title="skill at leaf",
        frameon=False,
    )
    return fig


def write_graphviz(tree: DistilledTree, path_stem: str | os.PathLike[str]) -> list[Path]:
    """Write `<stem>.dot`; render it to `<stem>_graphviz.svg/.png` only if `dot` is installed."""
    stem = Path(path_stem)
    est = tree.estimator
    source = export_graphviz(
        est,
        out_file=None,
        feature_names=tree.used_feature_names,
        class_names=[tree.skill_names[int(c)] for c in est.classes_],
        filled=True,
        rounded=True,
        impurity=False,
        node_ids=True,
    )
    dot_path = stem.with_name(f"{stem.name}.dot")
    write_text(dot_path, source)
    written = [dot_path]
    dot = shutil.which("dot")
    if dot is None:
        return written
    for fmt in ("svg", "png"):
        path = stem.with_name(f"{stem.name}_graphviz.{fmt}")
        try:
            with atomic_path(path) as tmp:
                result = subprocess.run(
                    [dot, f"-T{fmt}", str(dot_path), "-o", str(tmp)],
                    capture_output=True,
                    text=True,
                    timeout=120,
                    check=False,
                )
                if result.returncode != 0:
                    raise _SkipRender((result.stderr.strip().splitlines() or ["no message"])[0])
        except _SkipRender as exc:
            # A broken Graphviz install must not fail a training run: the .dot is still there.
            warnings.warn(f"dot -T{fmt} failed ({exc}); skipped {path}", stacklevel=2)
            continue
        written.append(path)
    return written


class _SkipRender(Exception):
    """Raised inside `atomic_path` so a failed render leaves no file behind."""
