"""Skill explanations: data-derived descriptions, the skill x subtask heatmap, the timeline."""

from __future__ import annotations

import numpy as np
import pytest

from skilltree.errors import SkillTreeError
from skilltree.explain.skills import (
    describe_skills,
    draw_skill_subtask_matrix,
    draw_skill_timeline,
    plot_skill_subtask_matrix,
    plot_skill_timeline,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SUBTASKS = ["microwave", "kettle", "light"]
MATRIX = np.array([[0.62, 0.1, 0.0], [0.0, 0.0, 0.0], [0.2, 0.5, 0.5]])
COUNTS = np.array([[30, 90, 0], [0, 0, 0], [1, 1, 2]])


def test_describe_skills_from_the_matrix():
    assert describe_skills(MATRIX, SUBTASKS) == [
        "mostly completes microwave (62%), then kettle (10%)",
        "completes no subtask on its own",
        "mostly completes kettle (50%), then light (50%)",  # ties keep subtask order
    ]


def test_describe_skills_from_label_counts_and_both():
    assert describe_skills(None, SUBTASKS, COUNTS) == [
        "used in kettle windows (75% of 120)",
        "never assigned to a labelled demonstration window",
        "used in light windows (50% of 4)",
    ]
    both = describe_skills(MATRIX, SUBTASKS, COUNTS)
    assert both[0] == (
        "mostly completes microwave (62%), then kettle (10%); used in kettle windows (75% of 120)"
    )


def test_describe_skills_input_errors():
    with pytest.raises(SkillTreeError, match="needs a skill x subtask matrix or label counts"):
        describe_skills(None, SUBTASKS)
    with pytest.raises(SkillTreeError, match=r"must be \(K, 3\)"):
        describe_skills(MATRIX[:, :2], SUBTASKS)
    with pytest.raises(SkillTreeError, match=r"label counts must be \(3, 3\)"):
        describe_skills(MATRIX, SUBTASKS, COUNTS[:2])
    with pytest.raises(SkillTreeError, match="finite and >= 0"):
        describe_skills(-MATRIX, SUBTASKS)


def test_matrix_figure_annotates_every_cell(tmp_path):
    names = ["skill 0", "skill 1", "skill 2"]
    fig = draw_skill_subtask_matrix(MATRIX, names, SUBTASKS)
    cells = [t.get_text() for t in fig.axes[0].texts]
    assert cells == ["62%", "10%", "0%", "0%", "0%", "0%", "20%", "50%", "50%"]
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == SUBTASKS
    written = plot_skill_subtask_matrix(MATRIX, names, SUBTASKS, tmp_path / "matrix")
    assert [p.name for p in written] == ["matrix.png", "matrix.svg"]
    assert written[0].read_bytes()[:8] == PNG_MAGIC
    assert written[1].stat().st_size > 0
    with pytest.raises(SkillTreeError, match=r"\[0, 1\]"):
        plot_skill_subtask_matrix(MATRIX * 2, names, SUBTASKS, tmp_path / "bad")


def test_timeline_marks_completions(tmp_path):
    skills = np.array([3, 3, 1, 1, 1, 0, 2, 2])
    completions = [(2, "microwave"), (6, "kettle")]
    fig = draw_skill_timeline(skills, completions, 4, ["a", "b", "", "d"])
    ax = fig.axes[0]
    assert [t.get_text().strip() for t in ax.texts] == ["microwave", "kettle"]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["0: a", "1: b", "2", "3: d"]
    lines = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert sorted(float(ln.get_xdata()[0]) for ln in lines) == [2.0, 6.0]
    written = plot_skill_timeline(skills, completions, 4, tmp_path / "timeline")
    assert written[0].read_bytes()[:8] == PNG_MAGIC and written[1].suffix == ".svg"


def test_timeline_input_errors(tmp_path):
    with pytest.raises(SkillTreeError, match=r"0\.\.3"):
        plot_skill_timeline(np.array([0, 4]), [], 4, tmp_path / "t")
    with pytest.raises(SkillTreeError, match="outside 0..1"):
        plot_skill_timeline(np.array([0, 1]), [(2, "kettle")], 4, tmp_path / "t")
    with pytest.raises(SkillTreeError, match="2 skill descriptions for 4 skills"):
        plot_skill_timeline(np.array([0, 1]), [], 4, tmp_path / "t", ["a", "b"])
    assert not list(tmp_path.iterdir())
