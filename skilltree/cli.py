"""The `skilltree` command line: one command, a subcommand per pipeline stage.

Each subcommand takes the whole run configuration (`skilltree.config.Config`), so any field can be
set from the command line (`--train.delta 2.0`) or a JSON/YAML file (`--config file.yaml`), and
every stage of one run agrees on it. User errors print one line and exit with status 1.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

# OpenMP threads that spin while waiting thrash when the other core is busy; passive waiting
# must be set before torch loads (docs/design.md, "Threads").
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import tyro  # noqa: E402
from rich.console import Console  # noqa: E402

from skilltree.baselines.runner import run_baseline  # noqa: E402
from skilltree.config import Config, build_config, load_override_file  # noqa: E402
from skilltree.config.presets import PRESETS, resolve_preset  # noqa: E402
from skilltree.errors import SkillTreeError  # noqa: E402
from skilltree.pipeline import run_all, run_stage  # noqa: E402
from skilltree.subtasks import FAMILY_SUBTASKS  # noqa: E402
from skilltree.sweep import SweepConfig, run_sweep  # noqa: E402

console = Console(stderr=True)

COMMANDS: dict[str, str] = {
    "collect": "Generate the task-agnostic play dataset with the scripted demonstrator (Minari).",
    "pretrain": "Stage 1: learn K discrete skills (VQ-VAE, closed-loop decoder), the tree prior.",
    "train": "Stage 2: train the soft-tree policy by discrete SAC with a KL to the skill prior.",
    "distill": "Stage 3: distil the policy into CARTs (D, DC+D, DC+D+DAgger), measure fidelity.",
    "evaluate": "Evaluate SkillTree and its CARTs like the paper's Table 1 (ACS, success, leaves).",
    "explain": "Draw the tree, the skill x subtask matrix, a skill timeline and decision paths.",
    "run": "The whole pipeline: collect -> pretrain -> train -> distill -> evaluate -> explain.",
    "baseline": "A paper baseline (spirl, vq-spirl, bc-sac, cart) on the same data and budget.",
    "sweep": "Methods x seeds x environments in parallel (local pool or Ray); Table 1 and curves.",
    "tasks": "List each environment family's subtasks (for --tasks) and the presets' tasks.",
}
STANDALONE = {"sweep", "tasks"}
"""Commands that take their own configuration rather than one run's `Config`."""


FLAG_ALIASES: dict[str, dict[str, str]] = {
    "collect": {"--episodes": "--collect.episodes"},
}
"""Short flags for the most common option of a command (`skilltree collect --episodes 600`)."""


def _apply_aliases(command: str, args: list[str]) -> list[str]:
    aliases = FLAG_ALIASES.get(command, {})
    out = []
    for a in args:
        flag, eq, value = a.partition("=")
        out.append(aliases.get(flag, flag) + eq + value if flag in aliases else a)
    return out


def _usage() -> str:
    lines = ["usage: skilltree COMMAND [--help] [OPTIONS]", "", "commands:"]
    lines += [f"  {name:<10} {text}" for name, text in COMMANDS.items()]
    lines += ["", "Run `skilltree COMMAND --help` for the options of one command."]
    return "\n".join(lines)


def _prescan(args: Sequence[str], flag: str) -> str | None:
    """The value of `--flag X` or `--flag=X` in args, if present (last one wins)."""
    value = None
    for i, a in enumerate(args):
        if a == flag and i + 1 < len(args):
            value = args[i + 1]
        elif a.startswith(flag + "="):
            value = a.split("=", 1)[1]
    return value


def parse_config(command: str, args: Sequence[str]) -> Config:
    """Build the layered Config for `command` from preset, budget, override file and flags."""
    file_overrides = {}
    cfg_file = _prescan(args, "--config")
    if cfg_file is not None:
        file_overrides = load_override_file(cfg_file)
    default = build_config(
        env=_prescan(args, "--env") or file_overrides.get("env", "minikitchen-mkbl"),
        budget=_prescan(args, "--budget") or file_overrides.get("budget", "default"),
        file_overrides=file_overrides,
    )
    cfg = tyro.cli(
        Config,
        default=default,
        args=list(args),
        prog=f"skilltree {command}",
        description=COMMANDS[command],
    )
    cfg.preset  # noqa: B018 (an unknown --env or --tasks fails here, before any work)
    return cfg


def _run_baseline(cfg: Config) -> None:
    """`skilltree baseline NAME` / `skilltree run --method NAME`: one baseline, then its table."""
    if cfg.method == "skilltree":
        raise SkillTreeError("skilltree baseline: name a baseline (spirl, vq-spirl, bc-sac, "
                             "cart); `skilltree run` trains SkillTree itself")
    out = run_baseline(cfg, cfg.method)
    run_dir = Path(out["run_dir"])
    if out.get("skipped"):
        console.print(f"[bold]{cfg.method}[/bold]: already done in {run_dir}, skipped")
    results_md = run_dir / "results.md"
    if results_md.exists():
        console.rule("results")
        console.print(results_md.read_text())
    console.print(f"run directory: {run_dir}")


def _dispatch(command: str, cfg: Config) -> None:
    """Run `command` for one configuration: a stage, every stage, or a baseline."""
    if command == "baseline" or (command == "run" and cfg.method != "skilltree"):
        _run_baseline(cfg)
    elif command == "run":
        run_all(cfg)
    else:
        run_stage(cfg, command)


def _sweep(args: Sequence[str]) -> int:
    try:
        sweep = tyro.cli(SweepConfig, args=list(args), prog="skilltree sweep",
                         description=COMMANDS["sweep"])
        report = run_sweep(sweep)
    except SkillTreeError as exc:
        console.print(f"error: {exc}", markup=False, soft_wrap=True)
        return 1
    except KeyboardInterrupt:
        console.print("interrupted: rerun the same sweep to continue (finished cells are kept)")
        return 130
    return 1 if report["counts"]["failed"] else 0


@dataclass
class TasksArgs:
    """`skilltree tasks`: what `--tasks` accepts."""

    env: str | None = None
    """A preset or family (e.g. kitchen); default: every family."""


def _tasks(args: Sequence[str]) -> int:
    opts = tyro.cli(TasksArgs, args=list(args), prog="skilltree tasks",
                    description=COMMANDS["tasks"])
    try:
        families = ([resolve_preset(opts.env).family] if opts.env is not None
                    else list(FAMILY_SUBTASKS))
    except SkillTreeError as exc:
        console.print(f"error: {exc}", markup=False, soft_wrap=True)
        return 1
    for family in families:
        print(f"{family}: {', '.join(FAMILY_SUBTASKS[family])}")
        for name, preset in PRESETS.items():
            if preset.family == family:
                print(f"  --env {name}: {' -> '.join(preset.tasks)}")
    print('any ordered subset works, e.g. --tasks "kettle,light switch,slide cabinet"')
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    command, rest = args[0], args[1:]
    rest = _apply_aliases(command, rest)
    if command not in COMMANDS:
        console.print(f"error: unknown command '{command}'\n\n{_usage()}", markup=False)
        return 2
    if command == "sweep":
        return _sweep(rest)
    if command == "tasks":
        return _tasks(rest)
    if command == "baseline":  # `skilltree baseline NAME [OPTIONS]` = `--method NAME`
        if rest and not rest[0].startswith("-"):
            rest = ["--method", rest[0], *rest[1:]]
        elif not any(a in ("-h", "--help") for a in rest) and _prescan(rest, "--method") is None:
            console.print("error: usage: skilltree baseline NAME [OPTIONS] "
                          "(NAME: spirl, vq-spirl, bc-sac, cart)", markup=False)
            return 2
    try:
        config = parse_config(command, rest)
        _dispatch(command, config)
    except SkillTreeError as exc:
        console.print(f"error: {exc}", markup=False, soft_wrap=True)
        return 1
    except KeyboardInterrupt:
        console.print("interrupted: rerun with --resume to continue from the last checkpoint")
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
