"""Evaluation like the paper's Table 1: ACS, per-subtask success and leaf counts of each policy.

ACS (average completed subtasks) counts subtasks completed in the task's prescribed order; the
episode ends when all are done or at the horizon. Every policy is evaluated on the same start
states (one seed) with the same frozen decoder, so rows differ only in how skills are chosen:

- `Prior`: the Stage-1 skill prior, sampled (what RL starts from; a reference, not in the paper);
- `SkillTree`: the trained soft-decision-tree policy, skills sampled from its soft mixture;
- `SkillTree (greedy)`: the same tree, its soft mixture's most likely skill;
- `SkillTree (hard)`: the same tree with hard routing (most probable leaf, its top skill);
- `SkillTree D` / `SkillTree DC+D`: the paper's distilled CARTs (k = tree(s), z = fine-tuned
  Z[k]): gini, DC+D on the roll-outs completing more than the preset's threshold, never lowered;
- `SkillTree D (ours: best criterion)` / `SkillTree DC+D (ours: best criterion, threshold
  fallback)`: the same with our distillation settings (named after `distill.criterion`, `best`
  by default);
- `SkillTree DC+D+DAgger`: our DC+D refitted on its own roll-outs' states, labelled by the policy.

A row that could not be produced (the paper's DC+D when too few roll-outs pass its threshold)
stays in the table with its ACS n/a and the reason (`PolicyResult.unavailable`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from skilltree.rl.rollout import Selector, run_episodes


@dataclass(frozen=True)
class PolicyResult:
    """One row of the results table."""

    name: str
    acs_mean: float | None
    """None only for an unavailable row."""
    acs_std: float | None
    leaves: int | None
    success: dict[str, float]
    """Success rate of each subtask of the task, counted in order (the reward's definition)."""
    length_mean: float | None
    episodes: int
    out_of_order: dict[str, float] = field(default_factory=dict)
    """Fraction of episodes in which each task subtask was completed before its turn, which
    caps that episode's ACS below it (a completion event happens once per episode). Why: a
    policy can stall at k subtasks because it never learns the next one, or because it has
    already spent it earlier (e.g. opening the slide cabinet on the way to the microwave);
    only this tells the two apart. Empty when the env does not name its subtasks."""
    unavailable: str | None = None
    """Why the row has no numbers (it is still listed, so a table never silently drops a row or
    shows another policy under its name); None for an evaluated row."""

    @classmethod
    def not_available(cls, name: str, reason: str) -> PolicyResult:
        """A row that could not be evaluated, with the reason."""
        return cls(name=name, acs_mean=None, acs_std=None, leaves=None, success={},
                   length_mean=None, episodes=0, unavailable=reason)

    def to_dict(self) -> dict[str, Any]:
        """The results.json row; `unavailable` only on a row that has it."""
        d = {
            "name": self.name, "acs_mean": self.acs_mean, "acs_std": self.acs_std,
            "leaves": self.leaves, "success": self.success, "length_mean": self.length_mean,
            "episodes": self.episodes, "out_of_order": self.out_of_order,
        }
        return d if self.unavailable is None else {**d, "unavailable": self.unavailable}


def evaluate_policy(
    name: str,
    select: Selector,
    env: Any,
    decode: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    codebook: torch.Tensor,
    tasks: Sequence[str],
    episodes: int,
    seed: int,
    horizon: int,
    leaves: int | None = None,
) -> PolicyResult:
    """Run `episodes` episodes of one high-level policy and summarise them.

    Out-of-order rates need the env's `subtasks` (the names indexing `info["subtask_done"]`).
    """
    eps = run_episodes(env, decode, codebook, select, episodes, horizon, seed=seed)
    acs = np.array([e.num_completed for e in eps], dtype=np.float64)
    # Subtask j of the task counts as achieved iff at least j+1 were completed in order.
    success = {t: float(np.mean(acs > j)) for j, t in enumerate(tasks)}
    return PolicyResult(
        name=name, acs_mean=float(acs.mean()), acs_std=float(acs.std()), leaves=leaves,
        success=success, length_mean=float(np.mean([e.length for e in eps])), episodes=len(eps),
        out_of_order=out_of_order_rates(eps, tasks, getattr(env, "subtasks", None)),
    )


def out_of_order_rates(episodes: Sequence[Any], tasks: Sequence[str],
                       subtasks: Sequence[str] | None) -> dict[str, float]:
    """Per task subtask, the fraction of episodes whose completion event came before its turn.

    Task subtask j was completed in order iff the episode's in-order count exceeds j; an event
    of it without that came out of order (before its turn, or after the task had stalled).
    """
    if subtasks is None or not episodes:
        return {}
    names = list(subtasks)
    done = np.stack([np.asarray(e.subtask_done, dtype=bool) for e in episodes])
    if done.shape[1] != len(names) or any(t not in names for t in tasks):
        return {}
    acs = np.array([e.num_completed for e in episodes])
    return {t: float(np.mean(done[:, names.index(t)] & (acs <= j)))
            for j, t in enumerate(tasks)}


def format_out_of_order(rates: Mapping[str, float] | None) -> str:
    """A table cell: the rates that show as nonzero at 2 decimals, '-' if none, 'n/a' if None
    (not recorded)."""
    if rates is None:
        return "n/a"
    return ", ".join(f"{t} {v:.2f}" for t, v in rates.items() if round(v, 2) > 0) or "-"


def results_table(rows: Sequence[PolicyResult], tasks: Sequence[str], title: str) -> str:
    """The paper's Table 1 layout (method, ACS mean +- std, leaves) plus per-subtask success."""
    head = ["Method", "ACS", "Leaves", *[f"{t}" for t in tasks], "Ep. length", "Out of order"]
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |",
             "|" + "|".join(["---"] * len(head)) + "|"]
    for r in rows:
        leaves = "-" if r.leaves is None else str(r.leaves)
        if r.unavailable is not None:
            cells = [r.name, f"n/a ({r.unavailable})", leaves, *["-" for _ in tasks], "-", "-"]
        else:
            cells = [r.name, f"{r.acs_mean:.2f} ± {r.acs_std:.2f}", leaves,
                     *[f"{r.success[t]:.2f}" for t in tasks], f"{r.length_mean:.0f}",
                     format_out_of_order(r.out_of_order)]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    episodes = next((r.episodes for r in rows if r.unavailable is None), 0)
    lines.append(f"ACS = subtasks completed in the prescribed order, mean ± std over "
                 f"{episodes} episodes; subtask columns = fraction of "
                 f"episodes that completed that subtask in order; out of order = fraction of "
                 f"episodes that completed it before its turn (it then never counts).")
    return "\n".join(lines) + "\n"


WITHIN = 0.05
"""How close to the policy's ACS a distilled tree must come to count as "within" it: at least
(1 - WITHIN) times the policy's ACS."""


def smallest_within(depth_acs: Mapping[int, float | None], reference: float | None,
                    tolerance: float = WITHIN) -> int | None:
    """The smallest depth whose ACS is at least (1 - tolerance) x `reference` (the policy's
    ACS); None when no depth is, or the reference is missing. Depths without an ACS never
    count."""
    if reference is None:
        return None
    bar = (1.0 - tolerance) * reference
    ok = [d for d, acs in depth_acs.items() if acs is not None and acs >= bar]
    return min(ok) if ok else None


def depth_sweep_table(rows: Sequence[Mapping[str, Any]], reference_name: str,
                      reference_acs: float | None, smallest: int | None,
                      tolerance: float = WITHIN) -> str:
    """results.md's table of the DC+D depth sweep (`rows`: dicts with depth, leaves, acs_mean,
    acs_std, fidelity, unavailable) and the smallest depth within `tolerance` of the policy."""
    reasons = {r.get("unavailable") for r in rows}
    if rows and None not in reasons and len(reasons) == 1:
        return f"Every depth n/a: {reasons.pop()}.\n"
    head = ["Depth", "Leaves", "ACS", "Held-out fidelity"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    for r in rows:
        if r.get("unavailable") is not None:
            cells = [str(r["depth"]), "-", f"n/a ({r['unavailable']})", "-"]
        else:
            fid = r.get("fidelity")
            cells = [str(r["depth"]), str(r["leaves"]), f"{r['acs_mean']:.2f} ± {r['acs_std']:.2f}",
                     "n/a" if fid is None else f"{100 * fid:.1f}%"]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    if reference_acs is None:
        lines.append(f"No {reference_name} ACS to compare with.")
    else:
        bar = (1.0 - tolerance) * reference_acs
        found = next((r for r in rows if r["depth"] == smallest), None)
        what = ("none" if found is None else
                f"depth {found['depth']} ({found['leaves']} leaves, ACS {found['acs_mean']:.2f})")
        lines.append(f"Smallest tree within {100 * tolerance:.0f}% of {reference_name}'s ACS "
                     f"({reference_acs:.2f}, so at least {bar:.3f}): {what}.")
    return "\n".join(lines) + "\n"
