"""The `skilltree` command line: one command, a subcommand per pipeline stage.

Each subcommand takes the whole run configuration (`skilltree.config.Config`), so any field can be
set from the command line (`--train.delta 2.0`) or a JSON/YAML file (`--config file.yaml`), and
every stage of one run agrees on it. User errors print one line and exit with status 1.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import typing
from collections.abc import Sequence
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path

# OpenMP threads that spin while waiting thrash when the other core is busy; passive waiting
# must be set before torch loads (docs/design.md, "Threads").
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import tyro  # noqa: E402
from rich.console import Console  # noqa: E402

from skilltree.baselines.runner import run_baseline  # noqa: E402
from skilltree.config import Config, build_config, load_override_file  # noqa: E402
from skilltree.config.presets import PRESETS, resolve_preset  # noqa: E402
from skilltree.config.run import suggest, validate_config  # noqa: E402
from skilltree.envs.factory import check_feature_options  # noqa: E402
from skilltree.errors import SkillTreeError  # noqa: E402
from skilltree.pipeline import run_all, run_stage  # noqa: E402
from skilltree.report.command import ReportConfig, run_report  # noqa: E402
from skilltree.subtasks import FAMILY_SUBTASKS  # noqa: E402
from skilltree.sweep import SweepConfig, run_search, run_sweep  # noqa: E402

console = Console(stderr=True)

COMMANDS: dict[str, str] = {
    "collect": "Generate the task-agnostic play dataset with the scripted demonstrator (Minari).",
    "pretrain": "Stage 1: learn K discrete skills (VQ-VAE, closed-loop decoder), the tree prior.",
    "train": "Stage 2: train the soft-tree policy by discrete SAC with a KL to the skill prior.",
    "distill": "Stage 3: distil the policy into CARTs (the paper's D and DC+D, ours, DC+D+DAgger, "
               "the depth sweep), measure fidelity.",
    "evaluate": "Evaluate SkillTree and its CARTs like the paper's Table 1 (ACS, success, leaves).",
    "explain": "Draw the tree, the skill x subtask matrix, a skill timeline and decision paths.",
    "run": "The whole pipeline: collect -> pretrain -> train -> distill -> evaluate -> explain.",
    "baseline": "A paper baseline (spirl, vq-spirl, bc-sac, cart) on the same data and budget.",
    "sweep": "Methods x seeds x environments in parallel (local pool or Ray); Table 1 and curves.",
    "tasks": "List each environment family's subtasks (for --tasks) and the presets' tasks.",
    "report": "A self-contained HTML report of a run, or comparing several runs or a sweep.",
}
STANDALONE = {"sweep", "tasks", "report"}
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


def _flags(cls: type, prefix: str = "--") -> dict[str, tuple[typing.Any, bool]]:
    """Every flag of dataclass `cls` (hyphenated, as tyro spells them) -> (annotation, takes a
    value); a bool field `x` is the two flags `--x` and `--no-x` (`--section.no-x`)."""
    hints = typing.get_type_hints(cls, localns={"Path": Path})
    out: dict[str, tuple[typing.Any, bool]] = {}
    for f in fields(cls):
        name, hint = f.name.replace("_", "-"), hints[f.name]
        if is_dataclass(hint):
            out.update(_flags(hint, f"{prefix}{name}."))
        elif hint is bool:
            out[f"{prefix}{name}"] = out[f"{prefix}no-{name}"] = (bool, False)
        else:
            out[f"{prefix}{name}"] = (hint, True)
    return out


def _check_value(flag: str, text: str, hint: typing.Any) -> None:
    """Refuse a flag value that cannot become the field's type, in one line (tyro would print
    a multi-line box)."""
    args = typing.get_args(hint)
    if type(None) in args and text == "None":
        return
    kinds = [a for a in args if a is not type(None)] if args else [hint]
    if typing.get_origin(hint) is typing.Literal:
        if text not in [str(a) for a in args]:
            raise SkillTreeError(f"{flag}: {text!r} is not one of {', '.join(map(str, args))}")
        return
    for kind, convert, what in ((int, int, "an integer"), (float, float, "a number")):
        if kind in kinds and not any(k in kinds for k in (str, Path)):
            try:
                convert(text)
            except ValueError:
                raise SkillTreeError(f"{flag}: expected {what}, got {text!r}") from None
            return


def check_flags(command: str, args: Sequence[str]) -> None:
    """Refuse an unknown flag (with the closest known one) or a value of the wrong type."""
    known = _flags(Config)
    args = list(args)
    i = 0
    while i < len(args):
        flag, eq, value = args[i].partition("=")
        i += 1
        if not flag.startswith("-"):
            continue  # a further value of a list flag; tyro checks those
        name = flag.replace("_", "-")
        if name not in known:
            raise SkillTreeError(f"unknown option '{flag}'" + suggest(
                name, known, listing=f" (`skilltree {command} --help` lists the options)"))
        hint, takes_value = known[name]
        if not takes_value:
            continue
        if not eq:
            if i >= len(args) or args[i].startswith("--"):
                if typing.get_origin(hint) in (tuple, list):
                    continue  # an empty list, e.g. `--distill.depth-sweep` to fit none
                raise SkillTreeError(f"{flag}: missing value")
            value = args[i]
            i += 1
        _check_value(flag, value, hint)


def _one_line_tyro_error(text: str) -> str:
    """The first line of tyro's boxed error message, without the box."""
    for line in text.splitlines():
        line = line.strip(" │╭╮╰╯─").strip()
        if line and not line.startswith(("Unrecognized options ", "Value error", "Parsing error")):
            return line
    return "cannot parse the command line"


def parse_config(command: str, args: Sequence[str]) -> Config:
    """Build the layered Config for `command` from preset, budget, override file and flags,
    and check it (unknown keys, types, ranges) before anything runs."""
    if not any(a in ("-h", "--help") for a in args):
        check_flags(command, args)
    file_overrides = {}
    cfg_file = _prescan(args, "--config")
    if cfg_file is not None:
        file_overrides = load_override_file(cfg_file)
    default = build_config(
        env=_prescan(args, "--env") or file_overrides.get("env", "minikitchen-mkbl"),
        budget=_prescan(args, "--budget") or file_overrides.get("budget", "default"),
        file_overrides=file_overrides,
        source=str(cfg_file) if cfg_file is not None else "config",
    )
    errors = io.StringIO()
    try:
        with contextlib.redirect_stderr(errors):
            cfg = tyro.cli(Config, default=default, args=list(args), prog=f"skilltree {command}",
                           description=COMMANDS[command])
    except SystemExit as exc:
        if exc.code in (0, None):
            raise
        raise SkillTreeError(_one_line_tyro_error(errors.getvalue())) from None
    validate_config(cfg)  # an unknown --env or --tasks fails here too, before any work
    check_feature_options(cfg)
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


def _search_complete(result: dict) -> bool:
    """Every trial of every method finished (a failed cell leaves its trial's mean n/a)."""
    return all(row["mean"] is not None for per_method in result["tasks"].values()
               for rows in per_method.values() for row in rows)


def _sweep(args: Sequence[str]) -> int:
    try:
        sweep = tyro.cli(SweepConfig, args=list(args), prog="skilltree sweep",
                         description=COMMANDS["sweep"])
        if sweep.grid:
            result = run_search(sweep)
            console.print(f"search {sweep.name}: {sweep.root / 'search.md'}", markup=False)
            return 0 if _search_complete(result) else 1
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


def _report(args: Sequence[str]) -> int:
    try:
        path = run_report(tyro.cli(ReportConfig, args=list(args), prog="skilltree report",
                                   description=COMMANDS["report"]))
    except SkillTreeError as exc:
        console.print(f"error: {exc}", markup=False, soft_wrap=True)
        return 1
    console.print(f"report: {path}", markup=False, soft_wrap=True)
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
    if command == "report":
        return _report(rest)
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
    except OSError as exc:  # disk full, permission denied, ... outside the atomic writers
        where = f"{exc.filename}: " if exc.filename else ""
        console.print(f"error: {where}{exc.strerror or exc}", markup=False, soft_wrap=True)
        return 1
    except KeyboardInterrupt:
        console.print("interrupted: rerun with --resume to continue from the last checkpoint")
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
