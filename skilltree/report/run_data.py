"""What a report shows of one run directory, read from its files: results, curves, explanations.

A report is written for whatever a run has finished: every piece is optional here and a missing
one is recorded in `RunData.missing` (with the command that makes it), so `explain` can write a
report before `evaluate` has run, and a baseline's run (no trees, no explain.json) still gets its
table and curves. Files that exist but cannot be read raise `ArtifactError` naming the file.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from skilltree.distill import DistilledTree
from skilltree.errors import ArtifactError
from skilltree.io import read_json
from skilltree.runs import RunDir, read_metrics

EVAL_PREFIX = re.compile(r"^(eval(?:_[A-Za-z0-9]+)?)/(.+)$")
"""An evaluation scalar in metrics.csv: ``eval/acs_mean``, ``eval_soft/success/kettle``, ..."""
MODE_LABELS = {
    "eval": "policy",
    "eval_soft": "soft tree (skills sampled)",
    "eval_hard": "hard routing (most probable leaf)",
    "eval_greedy": "policy (most likely skill)",
    "eval_deterministic": "policy (deterministic)",
}
"""How the training loop's evaluation modes are named on the page (others show their prefix)."""
PRIMARY_CURVES = ("eval/acs_mean", "eval_soft/acs_mean")
"""The curve a comparison overlays per run: the first of these the run logged, as the sweep's
learning curves use `eval/` for baselines and `eval_soft/` for SkillTree."""
_PATH_NODE = re.compile(r"^node (\d+):")
_PATH_LEAF = re.compile(r"^leaf (\d+) ")


@dataclass(frozen=True)
class EvalCurves:
    """The scalars of one evaluation mode against environment steps."""

    stage: str
    prefix: str
    """``eval``, ``eval_soft``, ...: the metric-name prefix of the mode."""
    series: dict[str, tuple[list[int], list[float]]]
    """metric (e.g. ``acs_mean``, ``success/kettle``) -> (steps, values), steps ascending; a step
    logged twice (a resumed stage) keeps its last value."""

    @property
    def label(self) -> str:
        return MODE_LABELS.get(self.prefix, self.prefix)


@dataclass(frozen=True)
class DecisionPath:
    """One state's root-to-leaf path as `decision_paths.txt` writes it."""

    state: int
    lines: list[str]
    nodes: list[int]
    """Node ids along the path, the leaf last (empty when the lines name none)."""


@dataclass
class RunData:
    """Everything a report reads from one run directory; absent pieces are None or empty."""

    path: Path
    results: dict[str, Any] | None = None
    config: dict[str, Any] | None = None
    distill: dict[str, Any] | None = None
    explain: dict[str, Any] | None = None
    baseline: dict[str, Any] | None = None
    curves: list[EvalCurves] = field(default_factory=list)
    trees: list[tuple[str, DistilledTree]] = field(default_factory=list)
    paths_heading: str = ""
    paths: list[DecisionPath] = field(default_factory=list)
    stage_seconds: dict[str, float] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    """One line per piece the run does not have yet, naming the file and what writes it."""

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def env(self) -> str:
        return str((self.results or {}).get("env", "?"))

    @property
    def tasks(self) -> list[str]:
        return [str(t) for t in (self.results or {}).get("tasks", [])]

    @property
    def method(self) -> str:
        """``skilltree`` or the baseline's name."""
        return str((self.results or {}).get("method") or (self.baseline or {}).get("method")
                   or "skilltree")

    @property
    def explained_tree(self) -> str | None:
        """The tree the decision paths (and the recorded episode) explain, else the last one."""
        names = [name for name, _ in self.trees]
        named = (self.explain or {}).get("explained_tree")
        if named in names:
            return named
        for name in names:
            if self.paths_heading.startswith(f"Decision paths of the {name} tree"):
                return name
        return names[-1] if names else None

    def primary_curve(self) -> tuple[str, list[int], list[float]] | None:
        """(metric, steps, values) of the ACS curve a comparison overlays, if logged."""
        for metric in PRIMARY_CURVES:
            prefix, name = metric.split("/", 1)
            for c in self.curves:
                if c.prefix == prefix and name in c.series:
                    return (metric, *c.series[name])
        return None


def _optional_json(run: RunData, path: Path, made_by: str) -> Any:
    if not path.exists():
        run.missing.append(f"{path.name}: not written yet ({made_by})")
        return None
    data = read_json(path)
    if not isinstance(data, dict):
        raise ArtifactError(f"{path}: expected a JSON object at the top level")
    return data


def eval_curves(metrics_csv: Path) -> list[EvalCurves]:
    """Every evaluation mode's scalars in a metrics.csv, modes in first-logged order."""
    by_mode: dict[tuple[str, str], dict[str, dict[int, float]]] = {}
    for row in read_metrics(metrics_csv):
        match = EVAL_PREFIX.match(row.get("name") or "")
        if match is None:
            continue
        try:
            step, value = int(row["step"]), float(row["value"])
        except (TypeError, ValueError, KeyError):
            raise ArtifactError(f"{metrics_csv}: row {row!r} has no numeric step/value") from None
        mode = by_mode.setdefault((row["stage"], match.group(1)), {})
        mode.setdefault(match.group(2), {})[step] = value
    out = []
    for (stage, prefix), metrics in by_mode.items():
        if "acs_mean" not in metrics:
            continue  # e.g. eval/selection_score alone: bookkeeping, not an evaluation mode
        series = {name: (sorted(v), [v[s] for s in sorted(v)]) for name, v in metrics.items()}
        out.append(EvalCurves(stage, prefix, series))
    return out


def parse_decision_paths(text: str) -> tuple[str, list[DecisionPath]]:
    """(heading, paths) of a `decision_paths.txt`: blocks "state i:" of indented lines."""
    heading, paths = "", []
    current: DecisionPath | None = None
    for raw in text.splitlines():
        line = raw.strip()
        if not line:
            continue
        state = re.fullmatch(r"state (\d+):", line)
        if state is not None:
            current = DecisionPath(int(state.group(1)), [], [])
            paths.append(current)
        elif current is None:
            heading = f"{heading} {line}".strip()
        else:
            current.lines.append(line)
            found = _PATH_NODE.match(line) or _PATH_LEAF.match(line)
            if found is not None:
                current.nodes.append(int(found.group(1)))
    return heading, paths


def load_run(path: str | Path) -> RunData:
    """The report's view of run directory `path` (which must exist)."""
    rd = RunDir(path)
    if not rd.path.is_dir():
        raise ArtifactError(f"{rd.path}: not a run directory (not found)")
    run = RunData(rd.path)
    run.results = _optional_json(run, rd.file("results.json"), "`skilltree evaluate`")
    run.config = _optional_json(run, rd.file("config.json"), "every stage")
    if rd.file("baseline.json").exists():
        run.baseline = read_json(rd.file("baseline.json"))
    else:
        run.distill = _optional_json(run, rd.file("distill.json"), "`skilltree distill`")
        run.explain = _optional_json(run, rd.file("explain.json"), "`skilltree explain`")
    if rd.file("metrics.csv").exists():
        run.curves = eval_curves(rd.file("metrics.csv"))
    else:
        run.missing.append("metrics.csv: not written yet (`skilltree train`)")
    for name, tree_path in _tree_files(run):
        run.trees.append((name, DistilledTree.load(tree_path)))
    paths_file = rd.figures / "decision_paths.txt"
    if paths_file.exists():
        run.paths_heading, run.paths = parse_decision_paths(paths_file.read_text())
    markers = [(m, read_json(m)) for m in sorted(rd.path.glob("*.done.json"))]
    timed = [(m, i) for m, i in markers if isinstance(i, dict)
             and isinstance(i.get("seconds"), int | float)]
    for marker, info in sorted(timed, key=lambda mi: float(mi[1].get("time") or 0.0)):
        run.stage_seconds[str(info.get("stage", marker.name))] = float(info["seconds"])
    return run


def _tree_files(run: RunData) -> list[tuple[str, Path]]:
    """(name, path) of the run's distilled trees: as explain.json lists them, else every
    ``checkpoints/distilled_*.json`` named by its file name (a run explained before the list
    was recorded, or not explained yet)."""
    listed = (run.explain or {}).get("trees")
    if isinstance(listed, dict):
        return [(str(name), run.path / str(rel)) for name, rel in listed.items()
                if (run.path / str(rel)).exists()]
    if run.baseline is not None:
        return []
    return [(p.stem, p) for p in sorted((run.path / "checkpoints").glob("distilled_*.json"))]


def find_runs(paths: Sequence[str | Path]) -> list[Path]:
    """Run directories named by `paths`: each is a run directory (its results.json has
    ``rows``) or a folder, e.g. a sweep's, searched for such run directories.

    Raises `ArtifactError` for a path that does not exist or holds no finished run.
    """
    found: list[Path] = []
    for p in map(Path, paths):
        if not p.exists():
            raise ArtifactError(f"{p}: not found")
        if _is_finished_run(p):
            found.append(p)
            continue
        cells = sorted({r.parent for r in p.rglob("results.json") if _is_finished_run(r.parent)})
        if not cells:
            raise ArtifactError(f"{p}: no finished run in it (no results.json with 'rows'); "
                                "run `skilltree evaluate` or `skilltree sweep` first")
        found.extend(cells)
    return list(dict.fromkeys(found))


def _is_finished_run(path: Path) -> bool:
    results = path / "results.json"
    if not results.is_file():
        return False
    data = read_json(results)
    return isinstance(data, dict) and isinstance(data.get("rows"), list)
