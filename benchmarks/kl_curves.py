"""How fast each run's policy leaves its skill prior: KL(pi || prior) and alpha during Stage 2.

    python benchmarks/kl_curves.py RUN [RUN ...] [--at 50000 100000 150000] [--json OUT.json]

For every finished `skilltree run` directory (or a baseline's): the Stage-2 logged
`charts/kl` (the policy's KL to the prior, averaged over the update batches of each log
interval) and the tuned `charts/alpha` at the env steps given by `--at` (the logged point
nearest to each), the final row's ACS and its success on each subtask of the task. A policy that
stays close to its prior explores like the prior, and on MiniKitchen the runs that never learned
the last subtask were the ones whose KL was still low at 100k env steps
(docs/results/dev-stall.md). Prints Markdown; reads only `metrics.csv`, `config.json` and
`results.json`.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from skilltree.io import read_json, write_json
from skilltree.runs import RunDir, metric_series


def nearest(steps: list[int], values: list[float], step: int) -> float | None:
    """The value logged nearest to `step`; None if nothing was logged."""
    if not steps:
        return None
    i = min(range(len(steps)), key=lambda j: abs(steps[j] - step))
    return values[i]


def run_curves(path: str, at: list[int]) -> dict[str, Any]:
    run = RunDir(path)
    metrics = run.file("metrics.csv")
    out: dict[str, Any] = {"run": path}
    for name in ("kl", "alpha"):
        steps, values = metric_series(metrics, "train", f"charts/{name}")
        out[name] = {str(s): nearest(steps, values, s) for s in at}
    train = read_json(run.file("config.json"))["train"]
    out["settings"] = {k: train.get(k) for k in ("policy_lr", "router_lr", "alpha_init", "delta")}
    rows = read_json(run.file("results.json"))["rows"]
    first = next(r for r in rows if r.get("acs_mean") is not None
                 and not r["name"].startswith(("Prior", "VQ-SPiRL prior")))
    out["policy"] = {"name": first["name"], "acs": first["acs_mean"], "success": first["success"]}
    return out


def markdown(curves: list[dict[str, Any]], at: list[int]) -> str:
    steps = " / ".join(f"{s // 1000}k" for s in at)
    lines = ["| Run | policy lr | alpha_0 | delta | policy, ACS "
             f"| KL at {steps} | alpha at {steps} |", "|---|---|---|---|---|---|---|"]
    fmt = lambda v, spec: "-" if v is None else format(v, spec)  # noqa: E731
    for c in curves:
        s, p = c["settings"], c["policy"]
        kl = " / ".join(fmt(v, ".2f") for v in c["kl"].values())
        alpha = " / ".join(fmt(v, ".3f") for v in c["alpha"].values())
        lines.append(f"| {c['run']} | {s['policy_lr']:g} | {s['alpha_init']:g} | {s['delta']:g} | "
                     f"{p['name']} {p['acs']:.2f} | {kl} | {alpha} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--at", type=int, nargs="+", default=[50_000, 100_000, 150_000])
    parser.add_argument("--json", default=None, help="also write the numbers here")
    args = parser.parse_args()
    curves = [run_curves(p, args.at) for p in args.runs]
    print(markdown(curves, args.at))
    if args.json:
        write_json(Path(args.json), {"at": args.at, "runs": curves})


if __name__ == "__main__":
    main()
