"""Sample efficiency: the env steps each method needs to first reach an ACS on validation.

The paper's claim for discrete skills is that they learn faster. From a sweep's learning curves
(each cell's periodic evaluation on VALIDATION start states, the method's curve scalar), a cell's
value is the first evaluation step at which the ACS reaches the threshold, or "not reached"
within its budget. Resolution is the evaluation interval (`train.eval_every`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from skilltree.sweep.curves import read_curve
from skilltree.sweep.methods import MethodSpec
from skilltree.sweep.plan import Cell

THRESHOLD = 3.0
"""The default ACS to reach (three of the four subtasks in order)."""


def steps_to_reach(steps: Sequence[float], values: Sequence[float], threshold: float
                   ) -> int | None:
    """The first step (in step order) whose value is >= `threshold`; None if none is."""
    order = np.argsort(np.asarray(steps, np.float64), kind="stable")
    for i in order:
        if values[i] >= threshold:
            return int(steps[i])
    return None


@dataclass(frozen=True)
class Efficiency:
    """One method on one environment: steps to the threshold per seed."""

    env: str
    method: str
    threshold: float
    seeds: list[int]
    steps: list[int | None]
    """Per seed; None = not reached within the budget."""

    @property
    def reached(self) -> int:
        return sum(s is not None for s in self.steps)

    @property
    def mean_reached(self) -> float | None:
        """Mean over the seeds that reached it (None if none did); read with `reached`."""
        hit = [s for s in self.steps if s is not None]
        return float(np.mean(hit)) if hit else None

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "reached": self.reached, "mean_reached": self.mean_reached}

    def text(self) -> str:
        """``"50k (3 of 5 seeds; 2 not reached)"`` or ``"not reached (0 of 5 seeds)"``."""
        n = len(self.steps)
        if self.mean_reached is None:
            return f"not reached (0 of {n} seeds)"
        missing = n - self.reached
        tail = f"; {missing} not reached" if missing else ""
        return f"{self.mean_reached / 1000:.0f}k ({self.reached} of {n} seeds{tail})"


def sample_efficiency(cells: Sequence[Cell], done: set[tuple[str, str, int]],
                      methods: Mapping[str, MethodSpec], threshold: float = THRESHOLD
                      ) -> list[Efficiency]:
    """Per (env, method), over the finished cells (`done` keys), in the cells' order."""
    groups: dict[tuple[str, str], list[Cell]] = {}
    for cell in cells:
        if cell.key in done:
            groups.setdefault((cell.env, cell.method), []).append(cell)
    out = []
    for (env, method), group in groups.items():
        per_seed = [steps_to_reach(*read_curve(c.run_dir, methods[method]), threshold)
                    for c in group]
        out.append(Efficiency(env, method, threshold, [c.seed for c in group], per_seed))
    return out


def efficiency_markdown(rows: Sequence[Efficiency]) -> str:
    """A table: environment, method, env steps to first reach the threshold on validation."""
    if not rows:
        return ""
    t = rows[0].threshold
    lines = [f"Env steps to first reach validation ACS {t:g} (mean over the seeds that did):",
             "", "| env | method | env steps |", "|---|---|---|"]
    lines += [f"| {r.env} | {r.method} | {r.text()} |" for r in rows]
    return "\n".join(lines) + "\n"
