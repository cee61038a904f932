"""Tree figures: layout, labels on every node, files written with and without Graphviz's `dot`."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from skilltree.distill import DistillConfig, HighLevelDataset, fit_distilled_tree
from skilltree.explain.tree_plot import (
    draw_distilled_tree,
    plot_distilled_tree,
    tree_layout,
    tree_rules_text,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _small_tree():
    """Nodes: 0 = x <= 0.4 (left: leaf 1 'a'), 2 = x <= 0.75 (leaves 3 'b', 4 'c')."""
    x = np.array([0.1, 0.2, 0.1, 0.2, 0.6, 0.6, 0.9, 0.9])
    data = HighLevelDataset(
        np.stack([x, np.full(8, 5.0)], axis=1),
        np.array([0, 0, 0, 0, 1, 1, 2, 2]),
        np.arange(8) % 2,
        np.array([3, 3]),
    )
    cfg = DistillConfig(dc_threshold=None, heldout_fraction=0.0)
    tree, _ = fit_distilled_tree(data, ["x", "goal"], ["a", "b", "c"], cfg)
    return tree


def _full_depth6_tree():
    """8 skills set by all six feature halves (a code mod 8): CART fills depth 6, 64 leaves."""
    rng = np.random.default_rng(0)
    states = rng.random((4000, 7))
    states[:, 6] = 1.0  # constant goal feature
    bits = (states[:, :6] > 0.5).astype(int)
    labels = (bits @ np.array([1, 2, 4, 3, 5, 6])) % 8
    data = HighLevelDataset(states, labels, np.arange(4000) // 40, np.full(100, 3))
    names = ["microwave_angle", "kettle_x", "kettle_y", "burner_knob", "light", "slide", "goal"]
    tree, _ = fit_distilled_tree(
        data, names, [f"skill {k}" for k in range(8)], DistillConfig(dc_threshold=None)
    )
    return tree


def _no_dot(monkeypatch, tmp_path):
    empty = tmp_path / "empty_bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    assert shutil.which("dot") is None


def test_layout_hand_case():
    level, row = tree_layout(_small_tree())
    np.testing.assert_array_equal(level, [0, 1, 1, 2, 2])
    np.testing.assert_array_equal(row, [0.75, 0.0, 1.5, 1.0, 2.0])


def test_rules_text_names_features_and_skills():
    tree = _small_tree()
    text = tree_rules_text(tree)
    assert text.splitlines()[0] == "|--- x <= 0.4000"
    assert text.count("class: ") == 3
    assert "class: a" in text and "class: b" in text and "class: c" in text
    assert "goal" not in text and "feature_" not in text


def test_every_node_is_labelled_with_feature_threshold_and_n():
    tree = _full_depth6_tree()
    assert tree.n_leaves == 64 and tree.depth == 6
    fig = draw_distilled_tree(tree, [f"does thing {k}" for k in range(8)])
    texts = [t.get_text() for t in fig.axes[0].texts]
    t = tree.estimator.tree_
    for node in range(t.node_count):
        (label,) = [s for s in texts if s.startswith(f"#{node}  ")]
        assert f"n={t.n_node_samples[node]}" in label
        if t.children_left[node] == -1:
            skill = int(tree.estimator.classes_[np.argmax(t.value[node, 0])])
            assert f"skill {skill}" in label
        else:
            assert f"{tree.used_feature_names[t.feature[node]]} <= " in label
            assert f"{t.threshold[node]:.4g}" in label
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "skill 0: does thing 0" in legend


def test_figures_written_without_dot(monkeypatch, tmp_path):
    _no_dot(monkeypatch, tmp_path)
    written = plot_distilled_tree(_small_tree(), tmp_path / "figs" / "tree")
    names = sorted(p.name for p in written)
    assert names == ["tree.dot", "tree.png", "tree.svg"]
    assert (tmp_path / "figs" / "tree.png").read_bytes()[:8] == PNG_MAGIC
    svg = (tmp_path / "figs" / "tree.svg").read_text()
    assert svg.startswith("<?xml") and "<svg" in svg
    dot = (tmp_path / "figs" / "tree.dot").read_text()
    assert dot.startswith("digraph Tree") and "x <= 0.75" in dot
    assert "goal" not in dot  # the constant feature is left out
    assert not list((tmp_path / "figs").glob("*_graphviz*"))
    assert not list((tmp_path / "figs").glob(".*"))  # no temporary files left


def _fake_dot(tmp_path, exit_code: int):
    """A `dot` stand-in that writes its -T format name to its -o file (or fails)."""
    bindir = tmp_path / f"bin{exit_code}"
    bindir.mkdir()
    script = bindir / "dot"
    script.write_text(
        "#!/bin/sh\n"
        'out=""; fmt=""\n'
        "while [ $# -gt 0 ]; do\n"
        '  case "$1" in -o) out="$2"; shift;; -T*) fmt="$1";; esac; shift\n'
        "done\n"
        f'[ {exit_code} -eq 0 ] || {{ echo "bad layout" >&2; exit {exit_code}; }}\n'
        'echo "$fmt" > "$out"\n'
    )
    script.chmod(0o755)
    return bindir


def test_graphviz_rendered_only_when_dot_exists(monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(_fake_dot(tmp_path, 0)))
    written = plot_distilled_tree(_small_tree(), tmp_path / "t")
    assert sorted(p.name for p in written) == [
        "t.dot",
        "t.png",
        "t.svg",
        "t_graphviz.png",
        "t_graphviz.svg",
    ]
    assert (tmp_path / "t_graphviz.svg").read_text() == "-Tsvg\n"
    assert (tmp_path / "t_graphviz.png").read_text() == "-Tpng\n"


def test_failing_dot_warns_and_keeps_the_rest(monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(_fake_dot(tmp_path, 3)))
    with pytest.warns(UserWarning, match="bad layout"):
        written = plot_distilled_tree(_small_tree(), tmp_path / "t")
    assert sorted(p.name for p in written) == ["t.dot", "t.png", "t.svg"]
    assert not (tmp_path / "t_graphviz.svg").exists()
    assert (tmp_path / "t.png").read_bytes()[:8] == PNG_MAGIC
