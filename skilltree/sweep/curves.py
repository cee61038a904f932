"""The sweep's figures: each cell's evaluation ACS against environment steps, summarised over
seeds, and the depth sweep's ACS against leaves."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from skilltree.runs import read_metrics
from skilltree.sweep.depths import DepthSummary
from skilltree.sweep.methods import MethodSpec


@dataclass(frozen=True)
class Curve:
    """A method's evaluation ACS against environment steps, summarised over seeds."""

    env: str
    method: str
    metric: str
    steps: list[float]
    mean: list[float]
    std: list[float]
    """Population std over seeds at each step."""
    seeds: int


def summarize_curves(series: Sequence[tuple[np.ndarray, np.ndarray]]
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over seeds on a common step grid.

    Seeds count environment steps in batches of whole episodes, so their evaluation steps differ
    slightly; each seed is linearly interpolated onto the union of all evaluation steps inside
    the range every seed covers (the whole union when the ranges do not overlap, extending each
    seed's first and last values).
    """
    series = [(np.asarray(s, np.float64), np.asarray(v, np.float64)) for s, v in series if len(s)]
    if not series:
        empty = np.zeros(0)
        return empty, empty, empty
    ordered = [(s[np.argsort(s, kind="stable")], v[np.argsort(s, kind="stable")])
               for s, v in series]
    union = np.unique(np.concatenate([s for s, _ in ordered]))
    lo, hi = max(s[0] for s, _ in ordered), min(s[-1] for s, _ in ordered)
    grid = union[(union >= lo) & (union <= hi)]
    if grid.size == 0:
        grid = union
    stacked = np.stack([np.interp(grid, s, v) for s, v in ordered])
    return grid, stacked.mean(axis=0), stacked.std(axis=0)


def read_curve(run_dir: Path, spec: MethodSpec) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of the method's curve scalar in a cell's metrics.csv (empty if absent).

    A step logged twice (e.g. by a resumed stage) keeps its last value.
    """
    path = Path(run_dir) / "metrics.csv"
    if not path.exists():
        return np.zeros(0), np.zeros(0)
    by_step: dict[int, float] = {}
    for row in read_metrics(path):
        if row["name"] != spec.curve_metric:
            continue
        if spec.curve_stage is not None and row["stage"] != spec.curve_stage:
            continue
        by_step[int(row["step"])] = float(row["value"])
    steps = np.array(sorted(by_step), dtype=np.float64)
    return steps, np.array([by_step[int(s)] for s in steps], dtype=np.float64)


def plot_learning_curves(curves: Sequence[Curve], path_stem: Path) -> list[Path]:
    """One panel per environment, one line per method (mean, shaded +- std); PNG and SVG."""
    envs = list(dict.fromkeys(c.env for c in curves)) or ["(no curves)"]
    fig = Figure(figsize=(5.5 * len(envs), 4))
    axes = fig.subplots(1, len(envs), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        for c in (c for c in curves if c.env == env):
            steps, mean, std = (np.asarray(x) for x in (c.steps, c.mean, c.std))
            (line,) = ax.plot(steps, mean, marker="o", markersize=3,
                              label=f"{c.method} ({c.seeds} seed{'s' if c.seeds != 1 else ''})")
            ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2)
        ax.set_title(env)
        ax.set_xlabel("environment steps")
        ax.set_ylabel("evaluation ACS (mean ± std over seeds)")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize="small")
    fig.tight_layout()
    return save_figure(fig, path_stem)


def plot_depth_sweep(summaries: Sequence[DepthSummary], path_stem: Path) -> list[Path]:
    """ACS against leaves of the paper's DC+D at each depth of the depth sweep, mean over seeds,
    one line per task (each point labelled with its depth), SkillTree's ACS dashed; PNG and
    SVG."""
    fig = Figure(figsize=(6.5, 4.5))
    ax = fig.subplots()
    for s in summaries:
        points = [(leaves, acs, d) for leaves, acs, d in zip(s.leaves, s.acs, s.depths,
                                                               strict=True)
                  if leaves is not None and acs is not None]
        if not points:
            continue
        x, y, depths = zip(*points, strict=True)
        (line,) = ax.plot(x, y, marker="o", label=f"{s.task} ({len(s.seeds)} seed"
                          f"{'s' if len(s.seeds) != 1 else ''})")
        for xi, yi, d in points:
            ax.annotate(str(d), (xi, yi), textcoords="offset points", xytext=(4, -10),
                        fontsize="small", color=line.get_color())
        if s.reference_acs is not None:
            ax.axhline(s.reference_acs, color=line.get_color(), linestyle="--", alpha=0.6,
                       label=f"{s.task}: SkillTree")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("leaves (mean over seeds; labels: depth)")
    ax.set_ylabel("ACS (mean over seeds)")
    ax.set_title("DC+D (the paper's settings) at depths "
                 + ", ".join(str(d) for d in sorted({d for s in summaries for d in s.depths})))
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize="small")
    fig.tight_layout()
    return save_figure(fig, path_stem)


def save_figure(fig: Figure, path_stem: Path) -> list[Path]:
    """Write `fig` as `<path_stem>.png` and `.svg`, each atomically; the paths written."""
    path_stem = Path(path_stem)
    path_stem.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for ext in ("png", "svg"):
        target = path_stem.with_suffix(f".{ext}")
        tmp = target.with_name(f".{target.stem}.tmp.{ext}")  # matplotlib picks format by suffix
        fig.savefig(tmp, dpi=150)
        os.replace(tmp, target)
        written.append(target)
    return written
