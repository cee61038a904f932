"""An equal hyperparameter search for every method: `run_search(sweep)` with `sweep.grid`.

Each grid point (a "trial") names method-agnostic SAC settings, e.g. ``policy_lr=3e-4`` and
``alpha_init=1.0``; each method receives them in its OWN config section (SkillTree's `train`,
a baseline's `baselines.<name>.sac`), so every method gets the same number of trials over the
same values. A trial is one ordinary sweep, ``<name>/trial<i>``, resumable like any other.

Trials are judged on VALIDATION start states only: the score of a cell is the validation ACS of
the policy its run kept (`train.json`'s ``eval``, the mean over its evaluation modes, as
`keep_best` selects it), averaged over the sweep's seeds, which should be development seeds.
CART has no RL settings of its own; it imitates the SPiRL agent of its trial. The result,
``<name>/search.json`` and ``search.md``, lists every trial's score per method and marks each
method's best; ``best-<env>.json`` is an override file (`skilltree sweep --config`) that gives
every method its own best settings, for the table run.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import fields, replace
from typing import Any

from skilltree.config import deep_merge
from skilltree.config.sac import SACSettings
from skilltree.errors import SkillTreeError
from skilltree.io import read_json, write_json, write_text
from skilltree.rl.loop import selection_score
from skilltree.sweep.config import SweepConfig
from skilltree.sweep.methods import METHODS, MethodSpec
from skilltree.sweep.plan import is_cell_done, parse_overrides, plan_cells
from skilltree.sweep.run import run_sweeps

SECTIONS: dict[str, str | None] = {
    "skilltree": "train",
    "spirl": "baselines.spirl.sac",
    "vq-spirl": "baselines.vq_spirl.sac",
    "bc-sac": "baselines.bc_sac.sac",
    "cart": None,
}
"""Where each method keeps its SAC settings (None: it has none; CART follows its teacher)."""

SEARCHABLE = tuple(f.name for f in fields(SACSettings))
"""Grid names: the SAC settings every method has."""


def parse_grid(grid: Sequence[str]) -> list[dict[str, Any]]:
    """``["policy_lr=3e-4,1e-3", "alpha_init=0.1,1"]`` -> every combination, in order (the
    last name varies fastest); values parse as JSON."""
    axes: list[tuple[str, list[Any]]] = []
    for item in grid:
        name, eq, raw = item.partition("=")
        if not eq or not raw:
            raise SkillTreeError(f"--grid '{item}': expected NAME=V1,V2,... "
                                 "(e.g. policy_lr=3e-4,1e-3)")
        if name not in SEARCHABLE:
            raise SkillTreeError(f"--grid '{item}': '{name}' is not a SAC setting every method "
                                 f"has; searchable: {', '.join(SEARCHABLE)}")
        if name in dict(axes):
            raise SkillTreeError(f"--grid: '{name}' is given twice")
        try:
            values = [json.loads(v) for v in raw.split(",")]
        except json.JSONDecodeError as exc:
            raise SkillTreeError(f"--grid '{item}': a value is not a number or JSON ({exc.msg})"
                                 ) from None
        axes.append((name, values))
    return [dict(zip([a for a, _ in axes], combo, strict=True))
            for combo in itertools.product(*[v for _, v in axes])]


def trial_overrides(trial: Mapping[str, Any], methods: Sequence[str]) -> tuple[str, ...]:
    """The ``KEY=VALUE`` overrides that give every method in `methods` the trial's settings."""
    out = []
    for method in methods:
        section = SECTIONS.get(method, "unknown")
        if section == "unknown":
            raise SkillTreeError(f"--grid: method '{method}' has no known SAC section; "
                                 f"searchable methods: {', '.join(SECTIONS)}")
        if section is not None:
            out += [f"{section}.{k}={json.dumps(v)}" for k, v in trial.items()]
        if section == "train" and "policy_lr" in trial:
            # the whole tree policy (leaves and inner nodes) learns at the trial's rate, as the
            # other methods' whole policy networks do
            out.append(f"train.router_lr={json.dumps(trial['policy_lr'])}")
    return tuple(out)


def trial_sweep(sweep: SweepConfig, index: int, trial: Mapping[str, Any]) -> SweepConfig:
    """The ordinary sweep that runs trial `index`."""
    return replace(sweep, name=f"{sweep.name}/trial{index}", grid=(),
                   reuse_root=sweep.reuse_root or sweep.root,
                   overrides=(*sweep.overrides, *trial_overrides(trial, sweep.methods)))


def validation_score(run_dir: Any) -> float | None:
    """The validation ACS of the policy a finished RL run kept, or None without one."""
    path = run_dir / "train.json"
    if not path.exists():
        return None
    chosen = read_json(path).get("eval")
    return selection_score(chosen) if chosen else None


def run_search(sweep: SweepConfig, methods: Mapping[str, MethodSpec] | None = None
               ) -> dict[str, Any]:
    """Run every trial of `sweep.grid` (finished cells are kept), then write and return the
    scores per environment, method and trial, with each method's best trial."""
    methods = METHODS if methods is None else methods
    trials = parse_grid(sweep.grid)
    if not trials:
        raise SkillTreeError("a search needs --grid NAME=V1,V2,...")
    subs = [trial_sweep(sweep, i, t) for i, t in enumerate(trials)]
    for sub in subs:  # every trial is planned (and checked) before any work starts
        plan_cells(sub, methods)
    sweep.root.mkdir(parents=True, exist_ok=True)
    write_json(sweep.root / "search.inputs.json", {"sweep": sweep.to_dict(), "trials": trials})
    run_sweeps(subs, methods)
    return write_search_report(sweep, trials, subs, methods)


def write_search_report(sweep: SweepConfig, trials: Sequence[Mapping[str, Any]],
                        subs: Sequence[SweepConfig], methods: Mapping[str, MethodSpec]
                        ) -> dict[str, Any]:
    """search.json and search.md from the trials' finished cells."""
    table: dict[str, dict[str, list[dict[str, Any]]]] = {}
    for i, (trial, sub) in enumerate(zip(trials, subs, strict=True)):
        for cell in plan_cells(sub, methods):
            if SECTIONS.get(cell.method) is None:
                continue
            rows = table.setdefault(cell.env, {}).setdefault(cell.method, [])
            if len(rows) <= i:
                rows.append({"trial": i, "settings": dict(trial), "seeds": [], "scores": []})
            score = validation_score(cell.run_dir) if is_cell_done(cell) else None
            rows[i]["seeds"].append(cell.seed)
            rows[i]["scores"].append(score)
    for per_method in table.values():
        for rows in per_method.values():
            for row in rows:
                done = [s for s in row["scores"] if s is not None]
                row["mean"] = (sum(done) / len(done)
                               if done and len(done) == len(row["scores"]) else None)
            # a best trial only once every trial has finished: a partial search picks nothing
            finished = all(r["mean"] is not None for r in rows)
            best = max(rows, key=lambda r: r["mean"]) if finished and rows else None
            for row in rows:
                row["best"] = row is best
    result = {"name": sweep.name, "grid": list(sweep.grid), "seeds": list(sweep.seeds),
              "budget": sweep.budget, "judged_on": "validation start states",
              "score": "validation ACS of the kept policy, mean over seeds", "tasks": table}
    write_json(sweep.root / "search.json", result)
    write_text(sweep.root / "search.md", search_markdown(result))
    for env, per_method in table.items():
        path = sweep.root / f"best-{env}.json"
        if all(any(r["best"] for r in rows) for rows in per_method.values()):
            write_json(path, best_overrides(per_method))
        else:  # unfinished: no override file a table run could mistake for the outcome
            path.unlink(missing_ok=True)
    return result


def best_overrides(per_method: Mapping[str, Sequence[Mapping[str, Any]]]) -> dict[str, Any]:
    """An override file (`--config`) giving each method its best trial's settings in its own
    section; methods without a complete trial are left out."""
    out: dict[str, Any] = {}
    for method, rows in per_method.items():
        best = next((r for r in rows if r["best"]), None)
        if best is not None:
            out = deep_merge(out, parse_overrides(trial_overrides(best["settings"], [method])))
    return out


def search_markdown(result: Mapping[str, Any]) -> str:
    """One table per environment: methods as rows, trials as columns, the best in bold."""
    lines = [f"# Hyperparameter search `{result['name']}`", "",
             f"Grid: {', '.join(result['grid'])}; seeds {result['seeds']}; budget "
             f"{result['budget']}. Score: {result['score']} (judged on "
             f"{result['judged_on']}; n/a: a cell has not finished; a method's best trial is "
             "bold, and `best-<env>.json` written, only once all its trials have finished).",
             ""]
    for env, per_method in result["tasks"].items():
        any_rows = next(iter(per_method.values()))
        heads = [", ".join(f"{k} {v}" for k, v in r["settings"].items()) for r in any_rows]
        lines += [f"## {env}", "", "| method | " + " | ".join(heads) + " |",
                  "|---|" + "---|" * len(heads)]
        for method, rows in per_method.items():
            cells = []
            for r in rows:
                text = "n/a" if r["mean"] is None or math.isnan(r["mean"]) else f"{r['mean']:.2f}"
                cells.append(f"**{text}**" if r["best"] else text)
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)
