"""What each skill does: the skill x subtask matrix, data-derived descriptions, and a timeline.

Skill names in a tree are only meaningful once each skill index is tied to behaviour. Two
measurements give that: the success rate of every subtask when the policy is fixed to one skill
(the paper's skill x subtask matrix), and how often the encoder assigned each skill to
demonstration windows the scripted expert labelled with each subtask. Descriptions are written
from those numbers only, never by hand.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure

from skilltree.errors import SkillTreeError
from skilltree.explain.tree_plot import save_figure


def _check_matrix(matrix: np.ndarray, n_rows: int | None, n_cols: int, what: str) -> np.ndarray:
    m = np.asarray(matrix, dtype=np.float64)
    if m.ndim != 2 or m.shape[1] != n_cols or (n_rows is not None and m.shape[0] != n_rows):
        rows = "K" if n_rows is None else str(n_rows)
        raise SkillTreeError(f"{what} must be ({rows}, {n_cols}), got shape {m.shape}")
    if not np.all(np.isfinite(m)) or np.any(m < 0):
        raise SkillTreeError(f"{what} must be finite and >= 0")
    return m


def plot_skill_subtask_matrix(
    matrix: np.ndarray,
    skill_names: Sequence[str],
    subtask_names: Sequence[str],
    path_stem: str | os.PathLike[str],
) -> list[Path]:
    """Heatmap of success rates (K skills x S subtasks, values in [0, 1]) to `<stem>.png/.svg`."""
    return save_figure(
        draw_skill_subtask_matrix(matrix, skill_names, subtask_names), path_stem, 150
    )


def draw_skill_subtask_matrix(
    matrix: np.ndarray, skill_names: Sequence[str], subtask_names: Sequence[str]
) -> Figure:
    """The skill x subtask heatmap, each cell annotated with its success rate in percent."""
    m = _check_matrix(matrix, len(skill_names), len(subtask_names), "skill x subtask matrix")
    if np.any(m > 1):
        raise SkillTreeError("skill x subtask matrix holds success rates and must lie in [0, 1]")
    k, s = m.shape
    fig = Figure(figsize=(1.2 + 0.8 * s, 1.2 + 0.42 * k))
    ax = fig.add_subplot()
    image = ax.imshow(m, vmin=0.0, vmax=1.0, cmap="Blues", aspect="auto")
    for i in range(k):
        for j in range(s):
            color = "white" if m[i, j] > 0.6 else "black"
            ax.text(j, i, f"{m[i, j]:.0%}", ha="center", va="center", fontsize=7, color=color)
    ax.set_xticks(range(s), list(subtask_names), rotation=35, ha="right", fontsize=8)
    ax.set_yticks(range(k), list(skill_names), fontsize=8)
    ax.set_xlabel("subtask")
    ax.set_ylabel("skill held fixed for the whole episode")
    ax.set_title("Subtask success rate per skill", fontsize=10)
    fig.colorbar(image, ax=ax, fraction=0.04, pad=0.02, label="success rate")
    return fig


def describe_skills(
    matrix: np.ndarray | None,
    subtask_names: Sequence[str],
    label_counts: np.ndarray | None = None,
) -> list[str]:
    """One short description per skill from measured numbers.

    `matrix` (K, S): subtask success rates with the policy fixed to each skill, e.g.
    "mostly completes microwave (62%)". `label_counts` (K, S): how many demonstration windows that
    were encoded as skill k the expert labelled with subtask s, e.g. "used in kettle windows
    (80% of 120)". Either or both may be given; with both the two phrases are joined.
    """
    if matrix is None and label_counts is None:
        raise SkillTreeError("describe_skills needs a skill x subtask matrix or label counts")
    n_sub = len(subtask_names)
    m = None if matrix is None else _check_matrix(matrix, None, n_sub, "skill x subtask matrix")
    c = None
    if label_counts is not None:
        c = _check_matrix(label_counts, None if m is None else m.shape[0], n_sub, "label counts")
    n_skills = m.shape[0] if m is not None else c.shape[0]
    out = []
    for k in range(n_skills):
        parts = []
        if m is not None:
            parts.append(_describe_success(m[k], subtask_names))
        if c is not None:
            parts.append(_describe_labels(c[k], subtask_names))
        out.append("; ".join(parts))
    return out


def _describe_success(rates: np.ndarray, subtask_names: Sequence[str]) -> str:
    order = np.argsort(-rates, kind="stable")
    best = int(order[0])
    if rates[best] == 0:
        return "completes no subtask on its own"
    text = f"mostly completes {subtask_names[best]} ({rates[best]:.0%})"
    if len(order) > 1 and rates[order[1]] > 0:
        second = int(order[1])
        text += f", then {subtask_names[second]} ({rates[second]:.0%})"
    return text


def _describe_labels(counts: np.ndarray, subtask_names: Sequence[str]) -> str:
    total = float(counts.sum())
    if total == 0:
        return "never assigned to a labelled demonstration window"
    best = int(np.argmax(counts))
    return f"used in {subtask_names[best]} windows ({counts[best] / total:.0%} of {total:.0f})"


def plot_skill_timeline(
    skills: np.ndarray,
    completions: Sequence[tuple[int, str]],
    n_skills: int,
    path_stem: str | os.PathLike[str],
    skill_descriptions: Sequence[str] | None = None,
) -> list[Path]:
    """The skill chosen at each high-level step of one episode, with subtask completions marked,
    to `<stem>.png/.svg`.

    `completions` holds (high-level step, subtask name) pairs: the step during which the subtask
    was completed.
    """
    fig = draw_skill_timeline(skills, completions, n_skills, skill_descriptions)
    return save_figure(fig, path_stem, dpi=150)


def draw_skill_timeline(
    skills: np.ndarray,
    completions: Sequence[tuple[int, str]],
    n_skills: int,
    skill_descriptions: Sequence[str] | None = None,
) -> Figure:
    """The timeline figure of `plot_skill_timeline`."""
    skills = np.asarray(skills)
    if skills.ndim != 1 or skills.size == 0 or not np.issubdtype(skills.dtype, np.integer):
        raise SkillTreeError(f"skills must be a non-empty 1-D int array, got {skills.shape}")
    if skills.min() < 0 or skills.max() >= n_skills:
        raise SkillTreeError(f"skill indices must lie in 0..{n_skills - 1}")
    if skill_descriptions is not None and len(skill_descriptions) != n_skills:
        raise SkillTreeError(f"{len(skill_descriptions)} skill descriptions for {n_skills} skills")
    for step, name in completions:
        if not 0 <= step < skills.size:
            raise SkillTreeError(
                f"completion of {name!r} at step {step} is outside 0..{skills.size - 1}"
            )
    steps = np.arange(skills.size)
    cmap = colormaps["tab20"] if n_skills > 10 else colormaps["tab10"]
    fig = Figure(figsize=(min(3.0 + 0.18 * skills.size, 16.0), 1.5 + 0.3 * n_skills))
    ax = fig.add_subplot()
    ax.step(steps, skills, where="mid", color="0.6", linewidth=0.8, zorder=1)
    ax.scatter(steps, skills, c=[cmap(int(k) % cmap.N) for k in skills], s=22, zorder=2)
    for step, name in completions:
        ax.axvline(step, color="tab:red", linestyle="--", linewidth=0.9, zorder=0)
        ax.text(
            step,
            n_skills - 0.5,
            f" {name}",
            rotation=90,
            va="top",
            ha="right",
            fontsize=7,
            color="tab:red",
        )
    labels = [
        f"{k}"
        + (f": {skill_descriptions[k]}" if skill_descriptions and skill_descriptions[k] else "")
        for k in range(n_skills)
    ]
    ax.set_yticks(range(n_skills), labels, fontsize=7)
    ax.set_ylim(-0.5, n_skills - 0.5)
    ax.set_xlim(-0.5, skills.size - 0.5)
    ax.set_xlabel("high-level step (one skill = h environment steps)")
    ax.set_ylabel("skill")
    ax.set_title("Skill chosen at each high-level step; dashed: subtask completed", fontsize=10)
    return fig
