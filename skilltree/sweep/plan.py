"""Planning a sweep: one `Cell` per (environment, method, seed), its fingerprint and order."""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

from skilltree.config import Config, build_config, deep_merge, load_override_file
from skilltree.config.run import validate_config
from skilltree.envs.factory import check_feature_options
from skilltree.errors import SkillTreeError
from skilltree.fingerprint import fingerprint, fingerprint_fields
from skilltree.io import read_json
from skilltree.runs import RunDir
from skilltree.sweep.config import SweepConfig
from skilltree.sweep.methods import METHODS, MethodSpec

DONE_STAGE = "sweep"
"""A finished cell is marked by `RunDir.mark_done("sweep", fingerprint)`: `sweep.done.json`."""
FAILED_MARKER = "sweep.failed.json"
ATTEMPT_MARKER = "sweep.attempt.json"
"""Written when a cell starts: a later attempt resumes checkpoints only under the same config."""
CELL_LOG = "sweep.log"
_RESERVED_KEYS = ("env", "budget", "seed", "run_name", "runs_root", "config", "resume",
                  "progress")
"""Config fields the sweep itself sets per cell; an override file or flag may not set them."""


@dataclass(frozen=True)
class Cell:
    """One (environment, method, seed) run: its full configuration and its run directory."""

    env: str
    method: str
    seed: int
    config: Config
    run: Callable[[Config], Any]
    fingerprint: str
    suffix: str = ""
    """Appended to the config's run directory name (a baseline's ``-<method>``)."""
    needs: tuple[str, ...] = ()
    """Methods of the same env and seed that must finish first (see `MethodSpec.needs`)."""
    sweep_root: Path = Path()
    """The folder of the sweep that planned the cell (`SweepConfig.root`)."""

    @property
    def run_dir(self) -> Path:
        path = self.config.run_dir_path
        return path.with_name(path.name + self.suffix)

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.env, self.method, self.seed)

    def place(self, method: str | None = None) -> tuple[Path, str, str, int]:
        """The key of this cell (or of `method`'s cell of the same env and seed) within its
        sweep: cells of several sweeps (a search's trials) can share one pool, and `needs`
        stay within each sweep."""
        return (self.sweep_root, self.env, method or self.method, self.seed)


@dataclass(frozen=True)
class CellOutcome:
    """What happened to one cell in this sweep invocation."""

    env: str
    method: str
    seed: int
    status: Literal["done", "skipped", "failed"]
    """done: ran now; skipped: finished before under the same config; failed: see `error`."""
    seconds: float
    """Seconds the cell's method ran (for a skipped cell: when it ran before)."""
    run_dir: str
    error: str | None = None


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """`["train.delta=2.0", "evaluate.episodes=20"]` -> nested dict (values parsed as JSON)."""
    out: dict[str, Any] = {}
    for item in items:
        key, eq, raw = item.partition("=")
        if not eq or not key:
            raise SkillTreeError(f"override '{item}': expected KEY=VALUE (e.g. train.delta=2.0)")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw  # a bare string; the config's field types coerce and check it
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise SkillTreeError(f"override '{item}': '{p}' is not a config section")
        node[leaf] = value
    return out


def cell_fingerprint(method: str, cfg: Config, ignores: Sequence[str] = ()) -> str:
    """Hash of what determines a cell's results: the method and its config, minus where it lives,
    how it is shown and the sections in `ignores`, so a moved sweep folder, another --progress
    or a change to a section the method never reads still resumes."""
    d = {k: v for k, v in fingerprint_fields(cfg).items() if k not in ignores}
    return fingerprint({"method": method, "config": d})


def plan_cells(sweep: SweepConfig, methods: Mapping[str, MethodSpec] | None = None) -> list[Cell]:
    """Every cell of the sweep, in (env, method, seed) order; bad names fail here, before work."""
    methods = METHODS if methods is None else methods
    if not sweep.envs or not sweep.methods or not sweep.seeds:
        raise SkillTreeError("a sweep needs at least one env, one method and one seed")
    for name in sweep.methods:
        if name not in methods:
            raise SkillTreeError(f"unknown method '{name}'; known methods: {', '.join(methods)}")
        reason = methods[name].available()
        if reason is not None:
            raise SkillTreeError(f"method '{name}' cannot run: {reason}")
    if len(set(sweep.seeds)) != len(sweep.seeds):
        raise SkillTreeError(f"repeated seeds in {list(sweep.seeds)}")
    own_seeds = method_seed_sets(sweep)
    shared = load_override_file(sweep.config) if sweep.config is not None else {}
    shared = deep_merge(shared, parse_overrides(sweep.overrides))
    reserved = sorted(set(shared) & set(_RESERVED_KEYS))
    if reserved:
        raise SkillTreeError(f"sweep overrides may not set {', '.join(reserved)}: the sweep sets "
                             f"them per cell (use --envs, --budget, --seeds, --runs-root)")
    cells = []
    for env in sweep.envs:
        base = build_config(env=env, budget=sweep.budget, file_overrides=shared)
        if sweep.tasks is not None:
            base = replace(base, tasks=sweep.tasks)
        # Cells of every env look for a finished Stage 1 anywhere in the sweep to reuse.
        base = replace(base, skill_cache=sweep.reuse_root or sweep.root)
        env_name = base.preset.name
        check_feature_options(base)
        base = with_threads(base, sweep.threads_per_cell)
        for method in sweep.methods:
            spec = methods[method]
            folder = sweep.root / env_name
            for seed in own_seeds.get(method, sweep.seeds):
                cfg = replace(base, seed=int(seed),
                              runs_root=folder if spec.suffix is not None else folder / method,
                              run_name=f"seed{seed}", resume=sweep.resume, progress=False)
                try:  # e.g. a development seed on the reserved test states
                    validate_config(cfg)
                except SkillTreeError as exc:
                    raise SkillTreeError(f"{env_name}/{method}/seed{seed}: {exc}") from None
                cells.append(Cell(env=env_name, method=method, seed=int(seed), config=cfg,
                                  run=spec.run,
                                  fingerprint=cell_fingerprint(method, cfg, spec.ignores),
                                  suffix=spec.suffix or "",
                                  needs=tuple(m for m in spec.needs if m in sweep.methods),
                                  sweep_root=sweep.root))
    if len({c.key for c in cells}) != len(cells):
        raise SkillTreeError(f"environments {list(sweep.envs)} name the same preset twice")
    return cells


def method_seed_sets(sweep: SweepConfig) -> dict[str, tuple[int, ...]]:
    """`sweep.method_seeds` parsed: method -> its seeds (in `sweep.seeds` order)."""
    out: dict[str, tuple[int, ...]] = {}
    for item in sweep.method_seeds:
        method, sep, text = item.partition("=")
        try:
            seeds = {int(x) for x in text.split(",")} if sep and text else None
        except ValueError:
            seeds = None
        if seeds is None:
            raise SkillTreeError(f"--method-seeds {item!r}: expected METHOD=SEED,SEED,...")
        if method not in sweep.methods:
            raise SkillTreeError(f"--method-seeds {item!r}: '{method}' is not among the "
                                 f"sweep's methods ({', '.join(sweep.methods)})")
        if method in out:
            raise SkillTreeError(f"--method-seeds: '{method}' given twice")
        extra = sorted(seeds - set(sweep.seeds))
        if extra:
            raise SkillTreeError(f"--method-seeds {item!r}: seeds {extra} are not in --seeds "
                                 f"{list(sweep.seeds)}")
        out[method] = tuple(s for s in sweep.seeds if s in seeds)
    return out


def with_threads(cfg: Config, threads: int) -> Config:
    """`cfg` with every stage's torch thread count set to `threads`."""
    if threads < 1:
        raise SkillTreeError(f"threads_per_cell must be >= 1, got {threads}")
    return replace(cfg, pretrain=replace(cfg.pretrain, num_threads=threads),
                   train=replace(cfg.train, num_threads=threads),
                   baselines=replace(cfg.baselines, num_threads=threads))


def next_ready(queue: list[Cell], in_flight: Sequence[Cell]) -> Cell | None:
    """Pop the first queued cell none of whose `needs` is still queued or in flight; None if
    all wait for cells in flight. With nothing in flight (only a cycle of `needs` can leave
    every queued cell waiting) the first queued cell runs, so a sweep always progresses."""
    waiting = {c.place() for c in queue} | {c.place() for c in in_flight}
    for i, cell in enumerate(queue):
        if not any(cell.place(need) in waiting for need in cell.needs):
            return queue.pop(i)
    return queue.pop(0) if queue and not in_flight else None


def is_cell_done(cell: Cell) -> bool:
    """Finished under this exact configuration, with its results on disk."""
    run_dir = RunDir(cell.run_dir)
    return run_dir.is_done(DONE_STAGE, cell.fingerprint) and run_dir.file("results.json").exists()


def skipped_outcome(cell: Cell) -> CellOutcome:
    """A finished cell's outcome as its done marker records it (its seconds)."""
    info = read_json(RunDir(cell.run_dir).done_marker(DONE_STAGE))
    return CellOutcome(cell.env, cell.method, cell.seed, "skipped",
                       float(info.get("seconds", 0.0)), str(cell.run_dir))
