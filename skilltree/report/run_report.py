"""The report of one run: its sections, each built from `RunData`, and `write_report`.

Each section shows what the run has; a section whose inputs are missing says which file is
missing and which command writes it, so a half-finished run still gets a useful page.
"""

from __future__ import annotations

import base64
import os
import struct
from html import escape
from pathlib import Path

from skilltree.io import write_text
from skilltree.report.html import (
    acs_cell,
    acs_value,
    legend,
    missing,
    page,
    relative_link,
    shade,
)
from skilltree.report.run_data import DecisionPath, RunData, load_run
from skilltree.report.svg import LINE_COLORS, Series, line_chart, skill_colors, timeline_svg
from skilltree.report.tree_view import TreeNode, iter_nodes, tree_view

REPORT_NAME = "report.html"
"""The report's file name inside a run directory."""
OPEN_DEPTH = 3
"""Tree nodes shallower than this start expanded; deeper ones start collapsed."""


def write_report(run_dir: str | os.PathLike[str], out_path: str | os.PathLike[str] | None = None
                 ) -> Path:
    """Write the browsable report of one run directory (default ``<run_dir>/report.html``).

    Shows whatever the run has finished: the results table, the learning curves, the skill x
    subtask matrix, the distilled trees (interactive), and one episode's skill timeline and
    decision paths (a baseline's run: its table and curves). Returns the path written.
    """
    run = load_run(run_dir)
    out = Path(out_path) if out_path is not None else run.path / REPORT_NAME
    blocks = [("results", "Results", results(run)), ("curves", "Learning curves", curves(run))]
    if run.baseline is None:  # a baseline's run has no skill explanations nor distilled trees
        blocks += [("skills", "Skills", skills(run)), ("tree", "Distilled tree", trees(run)),
                   ("episode", "One episode", episode(run))]
    blocks.append(("run", "Run directory", run_info(run, out)))
    write_text(out, page(f"SkillTree report: {run.name}", header(run), blocks))
    return out


def _descriptions(run: RunData) -> list[str]:
    n = len(run.trees[0][1].skill_names) if run.trees else 0
    found = [str(d) for d in (run.explain or {}).get("skill_descriptions", [])]
    return found if found else [""] * n


def _skill_names(run: RunData) -> list[str]:
    if run.trees:
        return run.trees[0][1].skill_names
    return [f"skill {k}" for k in range(len(_descriptions(run)))]


def _swatch(color: str) -> str:
    return f'<i class="sw" style="background:{escape(color)}"></i>'


def header(run: RunData) -> str:
    """Title line, the task, and the run's identity (env, seed, dataset, method)."""
    r = run.results or {}
    cfg = run.config or {}
    tasks = run.tasks or list((cfg.get("preset") or {}).get("tasks") or [])
    chips = '<span class="arrow">→</span>'.join(f'<span class="chip">{escape(t)}</span>'
                                               for t in tasks)
    facts = [("environment", r.get("env") or cfg.get("env")), ("seed", r.get("seed",
             cfg.get("seed"))), ("method", run.method), ("dataset", r.get("dataset_id")),
             ("budget", cfg.get("budget"))]
    meta = " · ".join(f"{escape(k)} <b>{escape(str(v))}</b>" for k, v in facts if v is not None)
    return (f"<h1>{escape(run.name)}</h1><div class=\"meta\">{meta}</div>"
            + (f'<div class="meta" style="margin-top:6px">task <span class="chips">{chips}'
               "</span></div>" if chips else ""))


def results_table(rows: list[dict], tasks: list[str]) -> str:
    """results.json's rows as a table (ACS with a meter scaled to the number of subtasks)."""
    best = max((acs_value(r) for r in rows), default=0.0)
    head = ["Method", "ACS", "Leaves", *tasks, "Ep. length", "Out of order"]
    out = ['<div class="scroll"><table class="results"><thead><tr>']
    out += [f'<th class="{"text" if i in (0, len(head) - 1) else ""}">{escape(h)}</th>'
            for i, h in enumerate(head)]
    out.append("</tr></thead><tbody>")
    for row in rows:
        cls = ' class="best"' if best > 0 and acs_value(row) == best else ""
        leaves = "-" if row.get("leaves") is None else str(row["leaves"])
        out.append(f'<tr{cls} data-row="{escape(str(row["name"]))}"><th scope="row">'
                   f'{escape(str(row["name"]))}</th>{acs_cell(row, max(len(tasks), 1))}'
                   f'<td class="num">{escape(leaves)}</td>')
        for t in tasks:
            v = (row.get("success") or {}).get(t)
            out.append('<td class="num empty">n/a</td>' if v is None else
                       f'<td class="num{"" if v else " zero"}" {shade(v)}>{float(v):.2f}</td>')
        ooo = row.get("out_of_order")
        shown = ("n/a" if ooo is None else ", ".join(f"{t} {v:.2f}" for t, v in ooo.items()
                                                     if round(v, 2) > 0) or "-")
        length = row.get("length_mean")
        out.append(f'<td class="num">{float("nan" if length is None else length):.0f}</td>'
                   f'<td class="text">{escape(shown)}</td></tr>')
    out.append("</tbody></table></div>")
    return "".join(out)


def results(run: RunData) -> str:
    """The evaluation table and, for SkillTree runs, the distilled trees' fidelity."""
    if run.results is None:
        return missing(m for m in run.missing if m.startswith("results.json"))
    rows, tasks = list(run.results.get("rows", [])), run.tasks
    episodes = run.results.get("episodes", rows[0].get("episodes") if rows else 0)
    out = [results_table(rows, tasks),
           f'<p class="note">ACS = subtasks completed in the prescribed order, mean ± std over '
           f"{escape(str(episodes))} evaluation episodes per policy, all on the same start "
           "states; subtask columns = fraction of episodes that completed that subtask in order; "
           "out of order = fraction that completed it before its turn (it then never counts). "
           "The meter shows ACS out of the task's subtasks.</p>"]
    variants = (run.distill or {}).get("variants") or {}
    if variants:
        out.append("<h3>Distilled trees</h3><div class=\"scroll\"><table><thead><tr>"
                   '<th class="text">Tree</th><th>Leaves</th><th>Depth</th>'
                   "<th>Held-out fidelity</th><th>Majority baseline</th><th>Criterion</th>"
                   "<th>Training states</th><th>Trajectories kept</th>"
                   '<th class="text">DC threshold</th>'
                   "</tr></thead><tbody>")
        configured = ((run.config or {}).get("distill") or {}).get("dc_threshold")
        for name, v in variants.items():
            dc = v.get("dc_threshold_used")
            dc_text = "none" if dc is None else f"more than {dc}"
            if dc is not None and configured is not None and dc != configured:
                dc_text += f" (lowered from {configured})"
            if v.get("unavailable") is not None:
                dc_text += f"; n/a: {v['unavailable']}"
            out.append(
                f'<tr><th scope="row">{escape(name)}</th>'
                f'<td>{escape(_or_dash(v.get("n_leaves")))}</td>'
                f'<td>{escape(_or_dash(v.get("depth")))}</td>'
                f"<td>{_pct(v.get('fidelity'))}</td><td>{_pct(v.get('fidelity_majority_baseline'))}"
                f'</td><td>{escape(str(v.get("criterion", "")))}</td>'
                f'<td>{escape(str(v.get("n_train_states", "")))}</td>'
                f'<td>{escape(str(v.get("n_trajectories_kept", "")))} of '
                f'{escape(str(v.get("n_trajectories", "")))}</td>'
                f'<td class="text">{escape(dc_text)}</td></tr>')
        out.append('</tbody></table></div><p class="note">Fidelity: share of states of held-out '
                   "roll-out trajectories on which the tree picks the policy's most likely "
                   "skill; majority baseline: always picking the most frequent skill. DC "
                   "threshold: DC+D trees keep the roll-outs that completed more than this many "
                   "subtasks (the paper's never lowered, ours lowered when too few pass).</p>")
    return "".join(out)


def _or_dash(v: object) -> str:
    return "-" if v is None else str(v)


def _pct(v: object) -> str:
    return "n/a" if not isinstance(v, int | float) else f"{100 * float(v):.1f}%"


def curves(run: RunData) -> str:
    """Evaluation ACS (every mode, ± std over episodes) and per-subtask success over env steps."""
    if not run.curves:
        note = [m for m in run.missing if m.startswith("metrics.csv")]
        return missing(note or ["metrics.csv has no evaluation scalars (eval*/acs_mean)"])
    acs = []
    n_tasks = len(run.tasks) or None
    for i, c in enumerate(run.curves):
        steps, mean = c.series["acs_mean"]
        std = dict(zip(*c.series.get("acs_std", ([], [])), strict=True))
        spread = [std.get(s, 0.0) for s in steps]
        top = n_tasks if n_tasks is not None else float("inf")  # ACS lies in [0, subtasks]
        acs.append(Series(f"{c.label} ({c.prefix}/acs_mean)", steps, mean,
                          LINE_COLORS[i % len(LINE_COLORS)],
                          [max(0.0, m - d) for m, d in zip(mean, spread, strict=True)],
                          [min(top, m + d) for m, d in zip(mean, spread, strict=True)]))
    out = ['<div class="charts"><div class="chart-box"><h3>Evaluation ACS</h3>',
           line_chart(acs, "environment steps", "ACS", y_max=n_tasks), legend(acs), "</div>"]
    for c in run.curves:
        names = run.tasks or [k.split("/", 1)[1] for k in c.series if k.startswith("success/")]
        lines = [Series(t, *c.series[f"success/{t}"], LINE_COLORS[j % len(LINE_COLORS)])
                 for j, t in enumerate(names) if f"success/{t}" in c.series]
        if lines:
            out += [f'<div class="chart-box"><h3>Subtask success: {escape(c.label)}</h3>',
                    line_chart(lines, "environment steps", "success rate", y_max=1.0),
                    legend(lines), "</div>"]
    out.append('</div><p class="note">Evaluations logged during training (metrics.csv), each on '
               "the same start states; the band is ± std over that evaluation's episodes. "
               "Subtask success counts a subtask completed at any point of an episode, in or out "
               "of order.</p>")
    return "".join(out)


def skills(run: RunData) -> str:
    """The skill x subtask matrix with each skill's measured description."""
    ex = run.explain
    if ex is None or "skill_subtask_matrix" not in ex:
        return missing(m for m in run.missing if m.startswith("explain.json"))
    matrix, subtasks = ex["skill_subtask_matrix"], [str(s) for s in ex.get("subtasks", [])]
    names, desc = _skill_names(run), _descriptions(run)
    colors = skill_colors(len(matrix))
    explained = dict(run.trees).get(run.explained_tree or "")
    leaves = {}
    if explained is not None:
        for node in iter_nodes(tree_view(explained)):
            if node.is_leaf:
                leaves[node.skill] = leaves.get(node.skill, 0) + 1
    steps = [int(k) for k in (ex.get("timeline") or {}).get("skills", [])]
    out = ['<div class="scroll"><table class="matrix"><thead><tr><th class="text">Skill</th>']
    out += [f'<th class="sub">{escape(s)}</th>' for s in subtasks]
    out.append(f'<th title="leaves of the {escape(run.explained_tree or "")} tree">Leaves</th>'
               '<th title="high-level steps of the recorded episode">Steps</th>'
               '<th class="text">Description</th></tr></thead><tbody>')
    for k, row in enumerate(matrix):
        name = names[k] if k < len(names) else f"skill {k}"
        out.append(f'<tr><th scope="row">{_swatch(colors[k])}{escape(name)}</th>')
        out += [f'<td class="cell{"" if float(v) else " zero"}" {shade(float(v))}>'
                f"{100 * float(v):.0f}%</td>" for v in row]
        out.append(f'<td class="num">{leaves.get(k, 0) or ""}</td>'
                   f'<td class="num">{steps.count(k) or ""}</td>'
                   f'<td class="desc">{escape(desc[k] if k < len(desc) else "")}</td></tr>')
    out.append("</tbody></table></div>")
    out.append('<p class="note">Each row: the policy held fixed to that skill for whole episodes '
               "of the task-free play environment; each cell the fraction of those episodes that "
               "completed the subtask. Descriptions are written from these numbers and from the "
               "demonstrator's labels of the dataset windows the encoder assigned to the skill. "
               f"Leaves: leaves of the {escape(run.explained_tree or 'explained')} tree choosing "
               "the skill; steps: high-level steps of the recorded episode that chose it.</p>")
    return "".join(out)


def _node_html(node: TreeNode, colors: list[str], branch: str) -> str:
    tag = (f'<span class="branch {branch}" title="the parent\'s test '
           f'{"holds" if branch == "yes" else "fails"}">{branch}</span>' if branch else "")
    skill = f'{_swatch(colors[node.skill % len(colors)])}<span class="skill">' \
            f"{escape(node.skill_name)}</span>"
    attrs = (f'data-node="{node.id}" data-depth="{node.depth}" data-samples="{node.n_samples}" '
             f'data-skill="{node.skill}"')
    if node.is_leaf:
        desc = f'<div class="desc">{escape(node.description)}</div>' if node.description else ""
        return (f'<li class="leaf" {attrs}><div class="row">{tag}<span class="nid">#{node.id}'
                f"</span>{skill}<span class=\"count\">n = {node.n_samples} · "
                f"{100 * node.share:.0f}% of them this skill</span>{desc}</div></li>")
    rule = f"{node.feature} ≤ {node.threshold:.4g}"
    children = "".join(_node_html(c, colors, b)
                       for c, b in zip(node.children, ("yes", "no"), strict=True))
    is_open = " open" if node.depth < OPEN_DEPTH else ""
    return (f'<li class="inner" {attrs} data-feature="{escape(str(node.feature))}" '
            f'data-threshold="{node.threshold!r}"><details{is_open}><summary class="row">{tag}'
            f'<span class="nid">#{node.id}</span><code class="rule">{escape(rule)}</code>'
            f'<span class="count">n = {node.n_samples}</span><span class="maj">majority '
            f"{skill} {100 * node.share:.0f}%</span></summary><ul>{children}</ul></details></li>")


def trees(run: RunData) -> str:
    """Every distilled tree as a collapsible tree, one tab each (the explained one first shown)."""
    if not run.trees:
        return missing(["no distilled tree in checkpoints/ (written by `skilltree distill`)"])
    desc = _descriptions(run)
    explained = run.explained_tree
    variants = (run.distill or {}).get("variants") or {}
    tabs, panels = [], []
    for i, (name, tree) in enumerate(run.trees):
        pid = f"tree-{i}"
        selected = "true" if name == explained else "false"
        tabs.append(f'<button role="tab" data-tab="{pid}" aria-selected="{selected}">'
                    f"{escape(name)}</button>")
        root = tree_view(tree, desc if len(desc) == len(tree.skill_names) else None)
        colors = skill_colors(len(tree.skill_names))
        fid = (variants.get(name) or {}).get("fidelity")
        stats = (f"{tree.n_leaves} leaves, depth {tree.depth}, {root.n_samples} training states"
                 + (f", held-out fidelity {100 * fid:.1f}%" if isinstance(fid, int | float)
                    else ""))
        panels.append(
            f'<div class="tree-panel" id="{pid}" data-panel-group="trees" data-tree="'
            f'{escape(name)}"><div class="tools"><button data-action="expand" data-panel="{pid}">'
            f'Expand all</button><button data-action="collapse" data-panel="{pid}">Collapse all'
            f'</button><button data-action="clear-path">Clear highlight</button><span '
            f'class="stats">{escape(name)}: {escape(stats)}</span></div><ul class="tree">'
            f'{_node_html(root, colors, "")}</ul></div>')
    return (f'<div class="tabs" role="tablist" data-tabs="trees">{"".join(tabs)}</div>'
            + "".join(panels)
            + '<p class="note">Click a node to expand or collapse it. An inner node shows its '
            "test, the number of training states that reached it and their majority skill; "
            '"yes" is the child its test sends a state to when it holds. A leaf shows the skill '
            "it chooses, its training states, and the skill's measured description.</p>")


def _path_html(path: DecisionPath, panel: str | None) -> str:
    leaf = path.nodes[-1] if path.nodes else None
    button = (f'<button data-action="path" data-panel="{panel}" data-nodes="'
              f'{" ".join(map(str, path.nodes))}">show on tree</button>'
              if panel is not None and path.nodes else "")
    items = "".join(f'<li class="{"leafline" if line.startswith("leaf ") else ""}">'
                    f"{escape(line)}</li>" for line in path.lines)
    title = f"state {path.state}" + (f" → leaf {leaf}" if leaf is not None else "")
    return (f'<div class="path" data-state="{path.state}"><header><b>{escape(title)}</b>'
            f"{button}</header><ol>{items}</ol></div>")


def episode(run: RunData) -> str:
    """The recorded episode's skill timeline and the decision paths of its first states."""
    ex = run.explain
    out = []
    timeline = (ex or {}).get("timeline")
    if timeline and timeline.get("skills"):
        names, desc = _skill_names(run), _descriptions(run)
        skills_seq = [int(k) for k in timeline["skills"]]
        n = max(len(names), max(skills_seq) + 1)
        names = list(names) + [f"skill {k}" for k in range(len(names), n)]
        desc = list(desc) + [""] * (n - len(desc))
        completions = [(int(s), str(t)) for s, t in timeline.get("completions", [])]
        done = ", ".join(f"{t} (step {s})" for s, t in completions) or "none"
        colors = skill_colors(n)
        used = list(dict.fromkeys(skills_seq))
        out.append(f"<h3>Skill timeline ({escape(run.explained_tree or 'distilled')} tree acting)"
                   f"</h3>{timeline_svg(skills_seq, completions, names, desc)}")
        out.append('<ul class="legend">' + "".join(
            f"<li>{_swatch(colors[k])}<span><b>{escape(names[k])}</b>"
            f"{': ' + escape(desc[k]) if desc[k] else ''}</span></li>" for k in used) + "</ul>")
        out.append(f'<p class="note">{len(skills_seq)} high-level steps, one skill each; '
                   f"subtasks completed: {escape(done)}; ACS of this episode "
                   f"{escape(str(timeline.get('num_completed', '?')))}.</p>")
    elif ex is None:
        out.append(missing(m for m in run.missing if m.startswith("explain.json")))
    if (ex or {}).get("filmstrip"):
        out.append(filmstrip(run, ex["filmstrip"]))
    if run.paths:
        names = [n for n, _ in run.trees]
        panel = (f"tree-{names.index(run.explained_tree)}"
                 if run.explained_tree in names else None)
        out.append(f"<h3>Decision paths</h3><p class=\"note\">{escape(run.paths_heading)}</p>"
                   '<div class="paths">' + "".join(_path_html(p, panel) for p in run.paths)
                   + "</div>")
    elif ex is not None:
        out.append(missing(["figures/decision_paths.txt: not written yet (`skilltree explain`)"]))
    return "".join(out)


def filmstrip(run: RunData, film: dict) -> str:
    """The episode drawn in the real scene (explain's `figures/filmstrip.png`), inlined as a
    data URI inside an SVG, or why it was not drawn."""
    head = "<h3>Filmstrip (the same episode in the simulator)</h3>"
    if "skipped" in film:
        return f'{head}<p class="note">not drawn: {escape(str(film["skipped"]))}</p>'
    path = run.path / "figures" / str(film.get("file", "filmstrip.png"))
    if not path.is_file():
        return head + missing([f"figures/{path.name}: not written yet (`skilltree explain`)"])
    data = path.read_bytes()
    if data[:8] != b"\x89PNG\r\n\x1a\n" or len(data) < 24:
        return head + missing([f"figures/{path.name}: not a PNG file"])
    width, height = struct.unpack(">II", data[16:24])  # the IHDR chunk's size fields
    every = int(film.get("every_nth_switch") or 1)
    rule = "every skill switch" if every == 1 else f"one of every {every} skill switches"
    image = (f'<svg class="filmstrip" viewBox="0 0 {width} {height}" width="{width}" '
             f'height="{height}" role="img" aria-label="frames of the episode">'
             f'<image width="{width}" height="{height}" href="data:image/png;base64,'
             f'{base64.b64encode(data).decode("ascii")}"/></svg>')
    return (f"{head}{image}<p class=\"note\">A frame at the start, at {escape(rule)} and at "
            "the end; each names the env step, the skill chosen there and the subtasks "
            "completed before it.</p>")


def run_info(run: RunData, out_path: Path) -> str:
    """Where the run lives, how long each stage took, and what it has not produced yet."""
    items = [("directory", escape(str(run.path)))]
    if run.stage_seconds:
        items.append(("stage seconds", escape(", ".join(
            f"{k} {v:.1f}" for k, v in run.stage_seconds.items()))))
    figures = sorted((run.path / "figures").glob("*.png"))
    if figures:
        items.append(("figures", " · ".join(
            f'<a href="{escape(relative_link(f, out_path))}">{escape(f.name)}</a>'
            for f in figures)))
    for name in ("results.md", "config.json"):
        if (run.path / name).exists():
            items.append((name, f'<a href="{escape(relative_link(run.path / name, out_path))}">'
                                f"{escape(name)}</a>"))
    body = "".join(f"<dt>{escape(k)}</dt><dd>{v}</dd>" for k, v in items)
    return f'<dl class="kv">{body}</dl>' + missing(run.missing)
