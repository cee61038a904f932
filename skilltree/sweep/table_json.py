"""The results JSON of a table (`<sweep>/table.json`): one schema for every sweep, for programs.

    {"protocol": str, "commit": str, "machine": str,
     "tasks": {TASK: {METHOD: {"seeds": [int], "acs": [float | null],
                               "leaves": [float | null] | null}}}}

TASK is the environment id (the preset name), METHOD the row's short name (`POLICY_KEYS`, e.g.
`skilltree`, `dc+d` (the paper's), `dc+d-best` (ours), `vq-spirl`; the depth sweep's trees are
`dc+d-depth1` ... `dc+d-depth6`). `acs[i]` and `leaves[i]` belong to `seeds[i]`, which lists
every seed the sweep planned for that method; a seed whose cell did not finish, did not report
that policy or reported it n/a (e.g. the paper's DC+D when too few roll-outs passed its
threshold) is null, never 0, so a program checking a table sees what is missing. `leaves` is
null for a method none of whose policies has leaves. `table_json_markdown` renders the JSON as
the markdown table the sweep puts in its report, so the file and the report cannot disagree.
"""

from __future__ import annotations

import os
import re
import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from skilltree.errors import ArtifactError
from skilltree.io import read_json, write_json
from skilltree.sweep.depths import BESIDE, DEPTH_METHOD, REFERENCE, depth_summaries

POLICY_KEYS: dict[str, str] = {
    "SkillTree": "skilltree",
    "SkillTree (greedy)": "skilltree-greedy",
    "SkillTree (hard)": "skilltree-hard",
    "SkillTree D": "d",
    "SkillTree DC+D": "dc+d",
    "SkillTree DC+D+DAgger": "dc+d-dagger",
    "Prior (reference)": "skilltree-prior",
    "VQ-SPiRL": "vq-spirl",
    "VQ-SPiRL (greedy)": "vq-spirl-greedy",
    "VQ-SPiRL prior (reference)": "vq-spirl-prior",
    "VQ-SPiRL D (ours: distilled)": "vq-spirl-d",
    "VQ-SPiRL DC+D (ours: distilled)": "vq-spirl-dc+d",
    "SPiRL": "spirl",
    "SPiRL (deterministic)": "spirl-deterministic",
    "CART": "cart",
    "BC (before SAC)": "bc",
    "BC+SAC": "bc-sac",
    "BC+SAC (deterministic)": "bc-sac-deterministic",
}
"""METHOD key of each policy name in results.json rows; the depth sweep's `SkillTree DC+D depth
<d>` get `dc+d-depth<d>`, our trees under criterion c `d-<c>` and `dc+d-<c>` (`d-best` and
`dc+d-best` at the default), other names `slug(name)`."""
_DEPTH_ROW = re.compile(r"^SkillTree DC\+D depth (\d+)$")
_OURS_ROW = re.compile(r"^SkillTree (D|DC\+D) \(ours: (\w+) criterion(?:, threshold fallback)?\)$")

CellKey = tuple[str, str, int]
"""(env, method, seed) of a planned cell."""


def slug(name: str) -> str:
    """Lower case, every run of characters other than a-z, 0-9 and '+' as one '-'."""
    return re.sub(r"[^a-z0-9+]+", "-", name.lower()).strip("-") or "policy"


def policy_key(policy: str) -> str:
    """The METHOD key of a results.json row name."""
    depth = _DEPTH_ROW.match(policy)
    if depth is not None:
        return DEPTH_METHOD.format(int(depth.group(1)))
    ours = _OURS_ROW.match(policy)
    if ours is not None:  # our trees under any criterion: d-<criterion>, dc+d-<criterion>
        return f"{ours.group(1).lower()}-{ours.group(2)}"
    return POLICY_KEYS.get(policy) or slug(policy)


def result_rows(res: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    """A cell's rows for the table: its results.json `rows`, then its DC+D depth sweep's, each
    named `SkillTree DC+D depth <d>`."""
    depths = (res.get("depth_sweep") or {}).get("rows") or []
    return [*res.get("rows", []),
            *({"name": d.get("name") or f"SkillTree DC+D depth {d['depth']}",
               "acs_mean": d.get("acs_mean"), "leaves": d.get("leaves")} for d in depths)]


def build_table_json(planned: Sequence[CellKey],
                     results: Sequence[tuple[str, str, int, Mapping[str, Any]]], *,
                     protocol: str, commit: str, machine: str) -> dict[str, Any]:
    """The table of `results` ((env, method, seed, results.json) of finished cells).

    Every planned (env, method) appears: its policies in the order they first appear in
    `results`, or, with no finished cell, one row under the method's own name, all null. Two
    rows of one task with the same key are both qualified as ``<method>/<key>``.
    """
    seeds: dict[tuple[str, str], list[int]] = {}
    for env, method, seed in planned:
        seeds.setdefault((env, method), []).append(int(seed))
    policies: dict[tuple[str, str], list[str]] = {k: [] for k in seeds}
    values: dict[tuple[str, str, str, int], Mapping[str, Any]] = {}
    for env, method, seed, res in results:
        group = policies.setdefault((env, method), [])
        seeds.setdefault((env, method), [])
        if int(seed) not in seeds[(env, method)]:
            seeds[(env, method)].append(int(seed))
        for row in result_rows(res):
            if row["name"] not in group:
                group.append(row["name"])
            values[(env, method, row["name"], int(seed))] = row
    tasks: dict[str, dict[str, Any]] = {}
    for env in dict.fromkeys(env for env, _ in seeds):
        rows: list[tuple[str, str | None, str]] = []  # (method, policy or None, key)
        for (e, method), names in policies.items():
            if e != env:
                continue
            rows += ([(method, name, policy_key(name)) for name in names] if names
                     else [(method, None, method)])
        counts: dict[str, int] = {}
        for _, _, key in rows:
            counts[key] = counts.get(key, 0) + 1
        table = {}
        for method, policy, key in rows:
            order = sorted(seeds[(env, method)])
            found = [None if policy is None else values.get((env, method, policy, s))
                     for s in order]
            leaves = [None if r is None or r.get("leaves") is None else float(r["leaves"])
                      for r in found]
            table[key if counts[key] == 1 else f"{method}/{key}"] = {
                "seeds": order,
                "acs": [None if r is None or r.get("acs_mean") is None else float(r["acs_mean"])
                        for r in found],
                "leaves": leaves if any(v is not None for v in leaves) else None,
            }
        tasks[env] = table
    return {"protocol": protocol, "commit": commit, "machine": machine, "tasks": tasks}


def write_table_json(path: Path, table: Mapping[str, Any]) -> None:
    """Write `table` atomically, after checking it against the schema."""
    check_table_json(table, str(path))
    write_json(path, dict(table))


def read_table_json(path: Path) -> dict[str, Any]:
    """Read and check a table.json; a malformed one raises a one-line `ArtifactError`."""
    table = read_json(path)
    check_table_json(table, str(path))
    return table


def check_table_json(table: Any, source: str) -> None:
    """Raise `ArtifactError` naming the first field of `table` that breaks the schema."""
    def bad(where: str, problem: str) -> ArtifactError:
        return ArtifactError(f"{source}: {where}: {problem}")

    if not isinstance(table, Mapping):
        raise bad("top level", "not an object")
    for key in ("protocol", "commit", "machine"):
        if not isinstance(table.get(key), str):
            raise bad(key, "missing or not a string")
    if not isinstance(table.get("tasks"), Mapping):
        raise bad("tasks", "missing or not an object")
    for task, methods in table["tasks"].items():
        if not isinstance(methods, Mapping):
            raise bad(f"tasks.{task}", "not an object")
        for method, entry in methods.items():
            where = f"tasks.{task}.{method}"
            if not isinstance(entry, Mapping):
                raise bad(where, "not an object")
            seeds = entry.get("seeds")
            if not isinstance(seeds, list) or not all(isinstance(s, int) for s in seeds):
                raise bad(f"{where}.seeds", "missing or not a list of integers")
            for name in ("acs", "leaves"):
                values = entry.get(name)
                if values is None and name == "leaves":
                    continue
                if not isinstance(values, list) or len(values) != len(seeds):
                    raise bad(f"{where}.{name}", f"not a list of {len(seeds)} values (one per "
                              "seed)")
                if not all(v is None or isinstance(v, int | float) for v in values):
                    raise bad(f"{where}.{name}", "values must be numbers or null")


def _fmt_leaves(values: Sequence[float]) -> str:
    mean = float(np.mean(values))
    return str(int(mean)) if mean.is_integer() else f"{mean:.1f}"


def table_json_markdown(table: Mapping[str, Any]) -> str:
    """Per task: each METHOD's ACS mean +- std over the seeds it has, every seed's value
    ('missing' where null), mean leaves and how many of its seeds it has; with a depth sweep,
    the smallest tree within 5% of SkillTree beside `dc+d`."""
    out = [f"Protocol `{table['protocol']}`; commit `{table['commit']}`; machine: "
           f"{table['machine']}.", ""]
    summaries = depth_summaries(table)
    for task, methods in table["tasks"].items():
        head = ["Method", "ACS (mean ± std over seeds)", "per seed", "Leaves", "Seeds"]
        summary = summaries.get(task)
        if summary is not None:
            head.append(f"Smallest tree within {100 * summary.tolerance:.0f}% of `{REFERENCE}`")
        out += [f"#### {task}", "", "| " + " | ".join(head) + " |",
                "|" + "|".join(["---"] * len(head)) + "|"]
        for method, entry in methods.items():
            acs = [v for v in entry["acs"] if v is not None]
            leaves = [v for v in (entry["leaves"] or []) if v is not None]
            n = len(entry["seeds"])
            cells = [
                f"`{method}`",
                f"{np.mean(acs):.2f} ± {np.std(acs):.2f}" if acs else "missing",
                ", ".join("missing" if v is None else f"{v:.2f}" for v in entry["acs"]),
                _fmt_leaves(leaves) if leaves else "-",
                str(n) if len(acs) == n else f"{len(acs)} of {n}",
            ]
            if summary is not None:
                cells.append(summary.text() if method == BESIDE else "")
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    out.append("From `table.json`: per seed, each seed's mean ACS over its evaluation episodes, "
               "in seed order ('missing': the cell did not finish, did not report that row, or "
               "reported it n/a); the ± is the population std over the seeds present; leaves = "
               "mean over them. `dc+d-depth<d>`: the paper's DC+D at depth d on the same "
               "roll-outs; the smallest tree within 5% is the smallest depth whose mean ACS is at "
               f"least 95% of `{REFERENCE}`'s, both over the seeds that have every depth.")
    return "\n".join(out) + "\n"


def git_commit(where: Path | None = None) -> str:
    """`git rev-parse HEAD` of the checkout holding this package (or `where`); "unknown" when
    there is none (an installed wheel) or git is missing."""
    cwd = Path(where) if where is not None else Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True,
                             text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    commit = out.stdout.strip()
    return commit if re.fullmatch(r"[0-9a-f]{40}", commit) else "unknown"


def cells_value(done_markers: Sequence[Path], key: str, current: str) -> str:
    """What the finished cells' done markers record under `key` (the commit or the machine they
    ran on): the value when they agree, else each value (or "unrecorded", for markers written
    before cells recorded it) with its number of cells; with no cell, `current`."""
    counts: dict[str, int] = {}
    for marker in done_markers:
        try:
            value = read_json(marker).get(key) or "unrecorded"
        except ArtifactError:
            value = "unrecorded"
        counts[value] = counts.get(value, 0) + 1
    if not counts:
        return current
    if len(counts) == 1:
        return next(iter(counts))
    return ", ".join(f"{v} ({n} cell{'' if n == 1 else 's'})" for v, n in sorted(counts.items()))


def machine_spec(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """One line naming the machine by spec, e.g. '2-core Intel(R) Xeon(R) CPU @ 2.20GHz, no
    GPU', so a table's timings can be read against the hardware that produced them."""
    model = "unknown CPU"
    try:
        for line in cpuinfo.read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and value.strip():
                model = " ".join(value.split())
                break
    except OSError:
        pass
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    return f"{os.cpu_count() or 1}-core {model}, {gpu}"
