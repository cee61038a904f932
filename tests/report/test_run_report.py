"""The HTML report of a run and the comparison of runs: content, escaping, self-containment."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

from skilltree.cli import main
from skilltree.distill import DistilledTree
from skilltree.errors import ArtifactError, SkillTreeError
from skilltree.explain.paths import decision_steps
from skilltree.io import write_json
from skilltree.report import find_runs, write_comparison, write_report
from skilltree.report.run_data import eval_curves, load_run
from skilltree.report.svg import nice_ticks


def _self_contained(page: str) -> None:
    assert page.count("<script") == 1 and page.count("<style") == 1
    for needle in ("http://", "https://", "src=", "<link", "@import", "url("):
        assert needle not in page, needle


def test_report_shows_every_piece_of_the_run(make_run):
    run = make_run("run-a")
    page = write_report(run).read_text()
    assert (run / "report.html").exists()
    _self_contained(page)
    results = json.loads((run / "results.json").read_text())
    for row in results["rows"]:
        cell = re.search(rf'<tr[^>]*data-row="{re.escape(row["name"])}".*?</tr>', page)
        assert cell is not None
        assert f'{row["acs_mean"]:.2f} ± {row["acs_std"]:.2f}' in cell.group(0)
        assert f'data-acs-mean="{row["acs_mean"]!r}"' in cell.group(0)
    # Curves: the soft-tree ACS line and one success line per task, from metrics.csv.
    assert page.count('<polyline class="line"') == 1 + len(results["tasks"])
    # The skill x subtask matrix and the timeline.
    assert "60%" in page and "80%" in page and page.count('<g class="step"') == 6
    assert "kettle completed during step 3" in page
    # Every node of the tree, every leaf with its description.
    tree = DistilledTree.load(run / "checkpoints" / "distilled_DCD.json")
    t = tree.estimator.tree_
    ids = [int(i) for i in re.findall(r'<li class="(?:inner|leaf)" data-node="(\d+)"', page)]
    assert sorted(ids) == list(range(t.node_count))
    assert page.count('<li class="leaf"') == tree.n_leaves
    for node in range(t.node_count):
        if t.children_left[node] != -1:
            assert f'data-node="{node}" data-depth=' in page
            assert f'data-threshold="{float(t.threshold[node])!r}"' in page


def test_text_from_the_run_is_escaped(make_run):
    page = write_report(make_run("run-a")).read_text()
    assert "<script>alert" not in page
    assert "&lt;script&gt;alert(&#x27;x&#x27;)&lt;/script&gt; &amp; co" in page


def test_decision_path_buttons_name_sklearns_path(make_run):
    run = make_run("run-a")
    page = write_report(run).read_text()
    tree = DistilledTree.load(run / "checkpoints" / "distilled_DCD.json")
    buttons = re.findall(r'data-action="path" data-panel="tree-0" data-nodes="([\d ]+)"', page)
    assert len(buttons) == 3
    rng = np.random.default_rng(0)  # the states conftest's tree was fitted on, first three
    states = rng.random((400, 5))
    states[:, -1] = 1.0
    for nodes, state in zip(buttons, states[:3], strict=True):
        steps, leaf = decision_steps(tree, state)
        assert [int(n) for n in nodes.split()] == [s.node for s in steps] + [leaf]


def test_a_run_without_explain_gets_a_report_that_says_what_is_missing(make_run):
    run = make_run("run-b", explain=False)
    page = write_report(run).read_text()
    assert "explain.json: not written yet (`skilltree explain`)" in page
    # The tree is there all the same, named by its file as explain.json does not name it.
    assert '<li class="leaf"' in page and 'data-tree="distilled_DCD"' in page
    shutil.rmtree(run / "checkpoints")
    (run / "metrics.csv").unlink()
    (run / "distill.json").unlink()
    page = write_report(run, run / "other.html").read_text()
    assert "metrics.csv: not written yet" in page and "no distilled tree" in page
    assert "1.25 ± 0.43" in page


def test_eval_curves_keep_the_last_value_of_a_step_and_skip_bookkeeping(make_run):
    curves = eval_curves(make_run("run-a") / "metrics.csv")
    assert [(c.stage, c.prefix) for c in curves] == [("train", "eval_soft")]
    assert curves[0].series["acs_mean"] == ([0, 800, 1600], [0.1, 0.4, 1.0])


def test_comparison_puts_every_runs_rows_side_by_side(make_run, tmp_path):
    runs = [make_run("sweep/env/seed0", 0), make_run("sweep/env/seed1", 1)]
    write_report(runs[0])  # a run with a report is linked to it
    out = write_comparison(runs, tmp_path / "cmp.html")
    page = out.read_text()
    _self_contained(page)
    for run in runs:
        for row in json.loads((run / "results.json").read_text())["rows"]:
            assert f'data-acs-mean="{row["acs_mean"]!r}"' in page
    assert 'data-run="seed0"' in page and 'data-run="seed1"' in page
    assert 'href="sweep/env/seed0/report.html"' in page and 'href="sweep/env/seed1"' in page
    assert page.count('<polyline class="line"') == 2  # one curve per run, overlaid


def test_find_runs_takes_run_directories_and_searches_folders(make_run, tmp_path):
    a, b = make_run("sw/env/seed0", 0), make_run("sw/env/seed1", 1)
    write_json(tmp_path / "sw" / "results.json", {"table": []})  # a sweep's own summary
    assert find_runs([tmp_path / "sw"]) == [a, b]
    assert find_runs([b, a, b]) == [b, a]
    with pytest.raises(ArtifactError, match="not found"):
        find_runs([tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ArtifactError, match="no finished run"):
        find_runs([tmp_path / "empty"])
    with pytest.raises(SkillTreeError, match="no run directories"):
        write_comparison([], tmp_path / "x.html")


def test_cli_report(make_run, tmp_path, capsys):
    run = make_run("sw/env/seed0")
    make_run("sw/env/seed1", 1)
    assert main(["report", str(run)]) == 0
    assert (run / "report.html").exists()
    assert main(["report", str(tmp_path / "sw")]) == 0
    assert "Comparison of 2 runs" in (tmp_path / "sw" / "report.html").read_text()
    assert main(["report", str(run), str(tmp_path / "sw"), "-o", str(tmp_path / "c.html")]) == 0
    assert "Comparison of 2 runs" in (tmp_path / "c.html").read_text()  # duplicates dropped
    capsys.readouterr()
    assert main(["report", str(tmp_path / "missing")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "missing: not found" in err and "\n" not in err
    assert main(["report"]) == 1


def test_load_run_reads_stage_seconds_in_the_order_they_finished(make_run):
    run = make_run("run-a")
    for stage, seconds, time in (("train", 4.0, 20.0), ("collect", 0.5, 10.0),
                                 ("explain", 9.0, 30.0)):
        write_json(run / f"{stage}.done.json", {"stage": stage, "seconds": seconds,
                                                "time": time})
    assert load_run(run).stage_seconds == {"collect": 0.5, "train": 4.0, "explain": 9.0}


@pytest.mark.parametrize(("lo", "hi"), [(0, 1), (0, 1600), (0.13, 0.67), (-1, 4), (5, 5)])
def test_nice_ticks_cover_the_range(lo, hi):
    ticks = nice_ticks(lo, hi)
    assert ticks[0] <= lo and ticks[-1] >= hi and 2 <= len(ticks) <= 12
    steps = np.diff(ticks)
    assert np.allclose(steps, steps[0])


def test_cli_report_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["report", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "skilltree report" in out and "--output" in out and "-o" in out
