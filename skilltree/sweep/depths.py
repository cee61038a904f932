"""How small the explanation can be, across a sweep: the paper's DC+D at each depth of the depth
sweep, mean over seeds, and the smallest tree within 5% of SkillTree's ACS.

Everything is read from table.json (methods `dc+d-depth<d>` beside `skilltree`), so the
markdown, the figure and a program checking the file agree. Means are taken over the seeds that
have SkillTree's ACS and every depth's, so each depth is compared on the same seeds.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from skilltree.evaluate import WITHIN, smallest_within

DEPTH_METHOD = "dc+d-depth{}"
"""table.json METHOD of the paper's DC+D at one depth of the depth sweep."""
DEPTH_RE = re.compile(r"^dc\+d-depth(\d+)$")
REFERENCE = "skilltree"
"""The policy the trees are compared with: the soft tree, skills sampled."""
BESIDE = "dc+d"
"""The row the smallest tree is shown beside: the paper's DC+D at the full depth."""


@dataclass(frozen=True)
class DepthSummary:
    """One task's depth sweep, mean over the seeds that have every depth and the reference."""

    task: str
    seeds: list[int]
    depths: list[int]
    leaves: list[float | None]
    """Mean leaves per depth over `seeds`."""
    acs: list[float | None]
    """Mean ACS per depth over `seeds` (None when no seed has them all)."""
    reference_acs: float | None
    """SkillTree's mean ACS over `seeds`."""
    smallest: int | None
    """The smallest depth whose mean ACS is at least (1 - tolerance) x `reference_acs`."""
    tolerance: float = WITHIN

    def text(self) -> str:
        """The markdown cell: 'depth 3 (7.4 leaves, ACS 3.41; SkillTree 3.50)' or why not."""
        if not self.seeds:
            return "n/a (no seed has SkillTree's ACS and every depth's)"
        ref = f"{REFERENCE} {self.reference_acs:.2f}, {len(self.seeds)} seeds"
        if self.smallest is None:
            return f"none of depths {self.depths[0]}-{self.depths[-1]} ({ref})"
        i = self.depths.index(self.smallest)
        leaves = self.leaves[i]
        shown = "-" if leaves is None else (str(int(leaves)) if float(leaves).is_integer()
                                            else f"{leaves:.1f}")
        return f"depth {self.smallest} ({shown} leaves, ACS {self.acs[i]:.2f}; {ref})"


def _by_seed(entry: Mapping[str, Any], name: str) -> dict[int, float | None]:
    values = entry.get(name) or [None] * len(entry["seeds"])
    return dict(zip(entry["seeds"], values, strict=True))


def depth_summaries(table: Mapping[str, Any],
                    tolerance: float = WITHIN) -> dict[str, DepthSummary]:
    """Per task of a table.json with depth-sweep methods, its `DepthSummary`."""
    out = {}
    for task, methods in table["tasks"].items():
        keys = {int(m.group(1)): k for k in methods if (m := DEPTH_RE.match(k))}
        if not keys:
            continue
        depths = sorted(keys)
        ref = _by_seed(methods.get(REFERENCE, {"seeds": []}), "acs")
        acs = {d: _by_seed(methods[keys[d]], "acs") for d in depths}
        leaves = {d: _by_seed(methods[keys[d]], "leaves") for d in depths}
        seeds = sorted(s for s, v in ref.items() if v is not None
                       and all(acs[d].get(s) is not None for d in depths))
        if not seeds:
            out[task] = DepthSummary(task, [], depths, [None] * len(depths),
                                     [None] * len(depths), None, None, tolerance)
            continue
        mean_acs = [float(np.mean([acs[d][s] for s in seeds])) for d in depths]
        mean_leaves = []
        for d in depths:
            known = [leaves[d].get(s) for s in seeds if leaves[d].get(s) is not None]
            mean_leaves.append(float(np.mean(known)) if known else None)
        reference = float(np.mean([ref[s] for s in seeds]))
        smallest = smallest_within(dict(zip(depths, mean_acs, strict=True)), reference,
                                   tolerance)
        out[task] = DepthSummary(task, seeds, depths, mean_leaves, mean_acs, reference,
                                 smallest, tolerance)
    return out
