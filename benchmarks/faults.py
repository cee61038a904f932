"""Fault injection: `skilltree run` killed with SIGKILL at random moments, resumed with --resume.

    python benchmarks/faults.py --budget tiny --kills 6 --workdir /tmp/faults [--sweep]

First one uninterrupted `skilltree run` (the reference) is timed stage by stage, by watching
which done-marker exists. Then the kills are spread over the six stages (collect, pretrain,
train, distill, evaluate, explain) in rounds: each round starts an empty run directory (and its
own dataset folder, so collect really runs), kills one `skilltree` process per stage in stage
order at a random moment inside that stage (a random fraction of the reference's duration of
it, after the stage is seen to start), relaunches with `--resume` after each kill, and finally
lets the resumed run finish. A round passes when its `results.json` equals the reference's and
every stage's recorded artifacts (the checksums in the done markers; figures and the reports
holding wall times aside) are the reference's byte for byte. `--sweep` adds one
`skilltree sweep` cell killed mid-run (the whole process group, pool workers included) and
rerun, compared with the same reference.

Prints one line per kill and a summary; `--json PATH` writes them. Nothing here is timed for
speed: the moments come from the reference's own stage durations on this machine.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

STAGES = ("collect", "pretrain", "train", "distill", "evaluate", "explain")
POLL = 0.02
"""Seconds between looks at the run directory."""


def skilltree_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "skilltree.cli", *args]


def run_args(budget: str, runs_root: Path, extra: list[str]) -> list[str]:
    return ["run", "--budget", budget, "--runs-root", str(runs_root), "--run-name", "faults",
            "--no-progress", *extra]


def _env(datasets: Path) -> dict[str, str]:
    return {**os.environ, "MINARI_DATASETS_PATH": str(datasets), "MPLBACKEND": "Agg"}


def stage_in_progress(run_dir: Path) -> str | None:
    """The first stage without a done marker (None when all are done)."""
    for stage in STAGES:
        if not (run_dir / f"{stage}.done.json").exists():
            return stage
    return None


def started(run_dir: Path, stage: str) -> bool:
    """Whether `stage` has begun: collect once the run directory is prepared, any other stage
    once the stage before it is marked done."""
    if stage == "collect":
        return (run_dir / "config.json").exists()
    return (run_dir / f"{STAGES[STAGES.index(stage) - 1]}.done.json").exists()


def reference_run(budget: str, work: Path, extra: list[str]) -> dict[str, Any]:
    """One uninterrupted run, with the wall time each stage took (from marker to marker)."""
    root, datasets = work / "reference" / "runs", work / "reference" / "minari"
    shutil.rmtree(work / "reference", ignore_errors=True)
    run_dir = root / "faults"
    log = (work / "reference.log").open("w")
    proc = subprocess.Popen(skilltree_cmd(*run_args(budget, root, extra)), env=_env(datasets),
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    t0 = time.monotonic()
    seen: dict[str, float] = {}
    while proc.poll() is None:
        now = time.monotonic() - t0
        if "prepared" not in seen and (run_dir / "config.json").exists():
            seen["prepared"] = now
        for stage in STAGES:
            if stage not in seen and (run_dir / f"{stage}.done.json").exists():
                seen[stage] = now
        time.sleep(POLL)
    if proc.returncode != 0:
        raise SystemExit(f"reference run failed (exit {proc.returncode}); see "
                         f"{work / 'reference.log'}")
    now = time.monotonic() - t0
    for stage in STAGES:
        seen.setdefault(stage, now)
    starts = [seen.get("prepared", 0.0), *(seen[s] for s in STAGES[:-1])]
    durations = {s: max(seen[s] - b, POLL) for s, b in zip(STAGES, starts, strict=True)}
    return {"run_dir": run_dir, "durations": durations, "seconds": now}


UNCOMPARED = ("dataset.json", "pretrain.json", "train.json")
"""Reports that record wall times or absolute paths, which differ between any two runs."""


def artifact_sums(run_dir: Path, stages: tuple[str, ...] = STAGES) -> dict[str, Any]:
    """The artifact checksums each stage's done marker recorded, except `UNCOMPARED` and the
    figures (their files embed the drawing library's metadata)."""
    out = {}
    for stage in stages:
        marker = json.loads((run_dir / f"{stage}.done.json").read_text())
        out[stage] = {k: v for k, v in (marker.get("artifacts") or {}).items()
                      if not k.startswith("figures/") and k not in UNCOMPARED}
    return out


def same_results(run_dir: Path, reference: Path) -> tuple[bool, bool]:
    """(results.json equal, every stage's artifacts byte-identical) against the reference."""
    results = json.loads((run_dir / "results.json").read_text())
    want = json.loads((reference / "results.json").read_text())
    return results == want, artifact_sums(run_dir) == artifact_sums(reference)


def kill_round(budget: str, work: Path, name: str, targets: list[str], ref: dict[str, Any],
               rng: random.Random, extra: list[str]) -> dict[str, Any]:
    """One run directory killed once in each of `targets` (in stage order), then finished."""
    root, datasets = work / name / "runs", work / name / "minari"
    shutil.rmtree(work / name, ignore_errors=True)
    run_dir = root / "faults"
    kills = []
    log = (work / f"{name}.log").open("w")
    for k, target in enumerate(targets):
        resume = ["--resume"] if k else []
        proc = subprocess.Popen(skilltree_cmd(*run_args(budget, root, extra), *resume),
                                env=_env(datasets), stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
        while proc.poll() is None and not started(run_dir, target):
            time.sleep(POLL)
        delay = rng.random() * ref["durations"][target]
        deadline = time.monotonic() + delay
        while proc.poll() is None and time.monotonic() < deadline:
            time.sleep(POLL)
        if proc.poll() is not None:  # finished before the moment came
            kills.append({"target": target, "hit": None, "delay": round(delay, 2),
                          "exit": proc.returncode})
            continue
        hit = stage_in_progress(run_dir)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        kills.append({"target": target, "hit": hit, "delay": round(delay, 2)})
        print(f"{name}: SIGKILL {delay:5.2f} s into {target:8s} (in progress: {hit})",
              flush=True)
    final = subprocess.run(skilltree_cmd(*run_args(budget, root, extra), "--resume"),
                           env=_env(datasets), stdout=log, stderr=subprocess.STDOUT)
    if final.returncode != 0:
        return {"name": name, "kills": kills, "exit": final.returncode, "results_equal": False,
                "artifacts_equal": False}
    results_equal, artifacts_equal = same_results(run_dir, ref["run_dir"])
    print(f"{name}: results.json {'equal' if results_equal else 'DIFFERENT'}, artifacts "
          f"{'identical' if artifacts_equal else 'DIFFERENT'}", flush=True)
    return {"name": name, "kills": kills, "exit": 0, "results_equal": results_equal,
            "artifacts_equal": artifacts_equal}


def sweep_cell(budget: str, work: Path, ref: dict[str, Any], rng: random.Random,
               extra: list[str]) -> dict[str, Any]:
    """One `skilltree sweep` cell (SkillTree, seed 0) killed in a random stage, then rerun."""
    root, datasets = work / "sweep" / "runs", work / "sweep" / "minari"
    shutil.rmtree(work / "sweep", ignore_errors=True)
    args = ["sweep", "--name", "faults", "--methods", "skilltree", "--seeds", "0", "--budget",
            budget, "--runs-root", str(root), "--workers", "1", "--no-progress",
            *(["--overrides", *(f"{a[2:]}={b}" for a, b in zip(extra[::2], extra[1::2],
                                                               strict=True))] if extra else [])]
    log = (work / "sweep.log").open("w")
    target = rng.choice(STAGES[1:])
    proc = subprocess.Popen(skilltree_cmd(*args), env=_env(datasets), stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)
    cell = None
    deadline = None
    while proc.poll() is None:
        if cell is None:
            found = [p.parent for p in root.rglob("config.json")]
            cell = found[0] if found else None
        if cell is not None and deadline is None and started(cell, target):
            deadline = time.monotonic() + rng.random() * ref["durations"][target]
        if deadline is not None and time.monotonic() >= deadline:
            break
        time.sleep(POLL)
    hit = stage_in_progress(cell) if cell is not None else None
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    print(f"sweep cell: SIGKILL in {target} (in progress: {hit})", flush=True)
    rerun = subprocess.run(skilltree_cmd(*args), env=_env(datasets), stdout=log,
                           stderr=subprocess.STDOUT)
    if rerun.returncode != 0 or cell is None:
        return {"target": target, "hit": hit, "exit": rerun.returncode, "results_equal": False}
    results_equal, artifacts_equal = same_results(cell, ref["run_dir"])
    print(f"sweep cell: results.json {'equal' if results_equal else 'DIFFERENT'}, artifacts "
          f"{'identical' if artifacts_equal else 'DIFFERENT'}", flush=True)
    return {"target": target, "hit": hit, "exit": 0, "results_equal": results_equal,
            "artifacts_equal": artifacts_equal}


def plan(kills: int) -> list[list[str]]:
    """`kills` stage targets in rounds of at most one per stage, spread over all stages."""
    targets = [STAGES[k % len(STAGES)] for k in range(kills)]
    return [targets[i:i + len(STAGES)] for i in range(0, kills, len(STAGES))]


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", default="small")
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    parser.add_argument("--workdir", type=Path, default=Path("runs/faults"))
    parser.add_argument("--sweep", action="store_true", help="also kill one sweep cell")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("flags", nargs="*", help="extra `skilltree run` flags, after --")
    args = parser.parse_args(argv)
    rng = random.Random(args.seed)
    args.workdir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    ref = reference_run(args.budget, args.workdir, args.flags)
    print("reference: " + ", ".join(f"{s} {d:.1f} s" for s, d in ref["durations"].items())
          + f" ({ref['seconds']:.0f} s)", flush=True)
    rounds = [kill_round(args.budget, args.workdir, f"round{i}", targets, ref, rng, args.flags)
              for i, targets in enumerate(plan(args.kills))]
    report: dict[str, Any] = {"budget": args.budget, "kills": args.kills, "seed": args.seed,
                              "reference_stage_seconds": ref["durations"], "rounds": rounds}
    if args.sweep:
        report["sweep"] = sweep_cell(args.budget, args.workdir, ref, rng, args.flags)
    landed = sum(1 for r in rounds for k in r["kills"] if k["hit"] is not None)
    matched = sum(len(r["kills"]) for r in rounds if r["results_equal"] and r["artifacts_equal"])
    report.update(kills_landed=landed, kills_in_matching_rounds=matched,
                  seconds=time.monotonic() - t0)
    print(f"{landed} of {args.kills} kills landed mid-run; {matched} of {args.kills} were in "
          f"rounds whose final results.json and artifacts equal the uninterrupted run's "
          f"({report['seconds']:.0f} s)")
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=2, default=str) + "\n")
    return report


if __name__ == "__main__":
    main()
