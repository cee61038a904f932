"""Table 1 from per-cell results: rows per (environment, method, policy) and their markdown."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from skilltree.evaluate import format_out_of_order


@dataclass(frozen=True)
class TableRow:
    """One line of Table 1: a method's policy in one environment, summarised over seeds."""

    env: str
    method: str
    policy: str
    seeds: tuple[int, ...]
    """Seeds whose results entered this row (those where it was n/a are in `not_available`)."""
    acs_mean: float | None
    """Mean over seeds of each seed's mean ACS over its evaluation episodes (None when the row
    was n/a on every seed)."""
    acs_std_seeds: float | None
    """Population std (ddof=0) over seeds of the per-seed mean ACS: the paper's +- spread."""
    acs_per_seed: tuple[float, ...]
    """Each seed's mean ACS, in the order of `seeds` (a mean hides whether one seed failed)."""
    acs_std_episodes: float | None
    """Std of ACS over all episodes of all seeds pooled (from each seed's mean, std, count)."""
    episodes: int
    """Evaluation episodes over all seeds."""
    leaves: float | None
    """Mean leaf count over seeds (None for policies without leaves)."""
    success: dict[str, float] = field(default_factory=dict)
    """Mean over seeds of each subtask's in-order success rate."""
    out_of_order: dict[str, float] | None = None
    """Mean over seeds of the fraction of episodes that completed each subtask before its turn
    (`PolicyResult.out_of_order`), over the seeds that recorded it; None if none did (results
    written before it existed)."""
    not_available: dict[int, str] = field(default_factory=dict)
    """Seed -> why the row was n/a there (`PolicyResult.unavailable`)."""

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["seeds"] = list(self.seeds)
        d["acs_per_seed"] = list(self.acs_per_seed)
        return d


def aggregate_table(results: Sequence[tuple[str, str, int, Mapping[str, Any]]]) -> list[TableRow]:
    """Table 1 rows from per-cell results: (env, method, seed, results.json content) tuples.

    Rows keep the order in which environments, methods and policies first appear.
    """
    groups: dict[tuple[str, str, str], list[tuple[int, Mapping[str, Any]]]] = {}
    for env, method, seed, res in results:
        for row in res.get("rows", []):
            groups.setdefault((env, method, row["name"]), []).append((seed, row))
    table = []
    for (env, method, policy), found in groups.items():
        items = sorted((t for t in found if t[1].get("acs_mean") is not None), key=lambda t: t[0])
        not_available = {int(seed): str(r.get("unavailable") or "not evaluated")
                         for seed, r in sorted(found, key=lambda t: t[0])
                         if r.get("acs_mean") is None}
        if not items:
            table.append(TableRow(env=env, method=method, policy=policy, seeds=(), acs_mean=None,
                                  acs_std_seeds=None, acs_per_seed=(), acs_std_episodes=None,
                                  episodes=0, leaves=None, not_available=not_available))
            continue
        means = np.array([r["acs_mean"] for _, r in items], dtype=np.float64)
        stds = np.array([r["acs_std"] for _, r in items], dtype=np.float64)
        counts = np.array([r["episodes"] for _, r in items], dtype=np.float64)
        pooled = float(np.sum(counts * means) / np.sum(counts))
        pooled_var = float(np.sum(counts * (stds**2 + (means - pooled) ** 2)) / np.sum(counts))
        leaves = [r["leaves"] for _, r in items if r.get("leaves") is not None]
        subtasks = list(items[0][1].get("success", {}))
        success = {t: float(np.mean([r.get("success", {}).get(t, np.nan) for _, r in items]))
                   for t in subtasks}
        early = [r["out_of_order"] for _, r in items if r.get("out_of_order")]
        out_of_order = {t: float(np.mean([e.get(t, 0.0) for e in early]))
                        for t in dict.fromkeys(t for e in early for t in e)} if early else None
        table.append(TableRow(
            env=env, method=method, policy=policy, seeds=tuple(s for s, _ in items),
            acs_mean=float(means.mean()), acs_std_seeds=float(means.std()),
            acs_per_seed=tuple(float(m) for m in means),
            acs_std_episodes=math.sqrt(max(pooled_var, 0.0)), episodes=int(counts.sum()),
            leaves=float(np.mean(leaves)) if leaves else None, success=success,
            out_of_order=out_of_order, not_available=not_available,
        ))
    return table


def _fmt_leaves(leaves: float | None) -> str:
    if leaves is None:
        return "-"
    return str(int(leaves)) if float(leaves).is_integer() else f"{leaves:.1f}"


BESIDE_POLICY = "SkillTree DC+D"
"""The row the smallest tree within 5% is shown beside: the paper's DC+D at the full depth."""


def _per_seed(r: TableRow) -> str:
    values = {**{s: f"{a:.2f}" for s, a in zip(r.seeds, r.acs_per_seed, strict=True)},
              **{s: "n/a" for s in r.not_available}}
    return ", ".join(values[s] for s in sorted(values))


def table_markdown(rows: Sequence[TableRow], expected_seeds: int | None = None,
                   smallest: Mapping[str, str] | None = None) -> str:
    """Table 1 per environment: ACS mean +- std over seeds, pooled episode std, leaves, success;
    `smallest` (env -> text, e.g. `DepthSummary.text()`) adds the column of the smallest DC+D
    within 5% of SkillTree beside the paper's DC+D row."""
    out, smallest = [], dict(smallest or {})
    for env in dict.fromkeys(r.env for r in rows):
        env_rows = [r for r in rows if r.env == env]
        subtasks = list(dict.fromkeys(t for r in env_rows for t in r.success))
        head = ["Method", "Policy", "ACS (mean ± std over seeds)", "per seed", "ACS std (episodes)",
                "Leaves", "Seeds", *subtasks, "Out of order"]
        if env in smallest:
            head.insert(7, "Smallest tree within 5% of SkillTree")
        out += [f"### {env}", "", "| " + " | ".join(head) + " |",
                "|" + "|".join(["---"] * len(head)) + "|"]
        for r in env_rows:
            seeds = str(len(r.seeds))
            if expected_seeds is not None and len(r.seeds) != expected_seeds:
                seeds += f" of {expected_seeds}"
            if r.acs_mean is None:
                reasons = sorted(set(r.not_available.values()))
                acs, spread = f"n/a ({'; '.join(reasons)})", "-"
            else:
                acs = f"{r.acs_mean:.2f} ± {r.acs_std_seeds:.2f}"
                spread = f"{r.acs_std_episodes:.2f}"
            cells = [r.method, r.policy, acs, _per_seed(r), spread, _fmt_leaves(r.leaves), seeds,
                     *[f"{r.success[t]:.2f}" if t in r.success else "-" for t in subtasks],
                     format_out_of_order(r.out_of_order)]
            if env in smallest:
                cells.insert(7, smallest[env] if r.policy == BESIDE_POLICY else "")
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
        partial = [(r, s, why) for r in env_rows if r.acs_mean is not None
                   for s, why in r.not_available.items()]
        if partial:
            out += [f"n/a: {r.policy} seed {s} ({why})." for r, s, why in partial] + [""]
    out.append("ACS = subtasks completed in the prescribed order per episode. The ± is the "
               "population std over seeds of each seed's mean over its evaluation episodes "
               "('per seed' lists those means in seed order); 'ACS std (episodes)' pools every "
               "episode of every seed. Leaves = mean over seeds; subtask columns = mean over "
               "seeds of the in-order success rate; out of order = mean over seeds of the "
               "fraction of episodes that completed a subtask before its turn, those of at least "
               "0.005 ('-': none; 'n/a': not recorded by these results).")
    return "\n".join(out) + "\n"
