"""Multi-seed sweeps: methods x seeds x environments, the paper's Table 1 and learning curves.

A sweep plans one *cell* per (environment, method, seed), each with its own run directory, and
runs the cells in parallel: on a local process pool by default (one single-threaded worker per
core), or as Ray tasks (``backend="ray"``, a local Ray instance or ``ray_address``). SkillTree
and the built-in baselines share one run per (environment, seed), as `skilltree run` and
`skilltree baseline` do: SkillTree's cell is ``<runs_root>/<sweep name>/<env>/seed<k>`` and each
baseline's is beside it, ``seed<k>-<method>``, so VQ-SPiRL reuses SkillTree's skills and CART
imitates the SPiRL cell's agent instead of training their own; such a cell waits until the cell
it reuses has finished (`MethodSpec.needs`). Other registered methods run in
``<env>/<method>/seed<k>``. It is resumable at the cell level: a cell whose
``sweep.done.json`` marker holds the fingerprint of the same configuration and whose
``results.json`` exists is not run again, and the pipeline's own stage markers and checkpoints
resume a cell that was interrupted half-way. A cell that raises (or whose worker dies) is recorded
in ``sweep.failed.json`` and in the report; the sweep carries on with the others.

At the sweep root it writes ``results.json`` (every cell's status and seconds, the aggregated
table, the learning curves, the wall time), ``results.md`` (Table 1 per environment: ACS mean +-
std over seeds, the pooled std over all episodes, leaves) and ``learning_curves.png`` / ``.svg``
(evaluation ACS against environment steps, mean +- std over seeds, one line per method).

A *method* is a function ``run(cfg: Config) -> None`` that fills its cell's run directory
(``cfg.run_dir_path`` plus the method's `MethodSpec.suffix`) with a
``results.json`` in the pipeline's format (``rows`` of ``PolicyResult.to_dict()``) and logs its
evaluation ACS to ``metrics.csv``. SkillTree is ``pipeline.run_all``; the baselines call
``skilltree.baselines.runner.run_baseline``; `register_method` adds others.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import math
import multiprocessing
import os
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from skilltree.baselines.runner import run_baseline
from skilltree.collect import collect
from skilltree.config import Config, build_config, deep_merge, load_override_file
from skilltree.errors import ArtifactError, SkillTreeError
from skilltree.evaluate import format_out_of_order
from skilltree.fingerprint import fingerprint, fingerprint_fields
from skilltree.io import read_json, write_json, write_text
from skilltree.pipeline import run_all
from skilltree.runs import RunDir, read_metrics

DONE_STAGE = "sweep"
"""A finished cell is marked by `RunDir.mark_done("sweep", fingerprint)`: `sweep.done.json`."""
FAILED_MARKER = "sweep.failed.json"
ATTEMPT_MARKER = "sweep.attempt.json"
"""Written when a cell starts: a later attempt resumes checkpoints only under the same config."""
CELL_LOG = "sweep.log"
_RESERVED_KEYS = ("env", "budget", "seed", "run_name", "runs_root", "config", "resume",
                  "progress")
"""Config fields the sweep itself sets per cell; an override file or flag may not set them."""


# -- configuration ------------------------------------------------------------------------------
@dataclass
class SweepConfig:
    """What one `skilltree sweep` runs, where, and how."""

    name: str = "sweep"
    """Sweep name: its folder under runs_root holds every cell and the aggregated results."""
    envs: tuple[str, ...] = ("minikitchen-mkbl",)
    """Environment presets to run (e.g. minikitchen-mkbl minikitchen-mlsh)."""
    methods: tuple[str, ...] = ("skilltree",)
    """Methods to run: skilltree, and the baselines spirl, vq-spirl, bc-sac, cart."""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """Run seeds; Table 1 reports mean +- std over these (the paper uses 5)."""
    budget: str = "default"
    """Named compute budget of every cell: tiny (smoke test) or default."""
    runs_root: Path = Path("runs")
    """Folder holding the sweep folder."""
    config: Path | None = None
    """JSON or YAML file of overrides applied to every cell (nested like `Config`)."""
    overrides: tuple[str, ...] = ()
    """Overrides applied to every cell after the file, as KEY=VALUE (e.g. train.delta=2.0)."""
    backend: Literal["local", "ray"] = "local"
    """local: a process pool on this machine; ray: Ray tasks (needs the `ray` extra)."""
    workers: int | None = None
    """Cells run at once by the local pool (and CPUs of a local Ray instance); None = all cores."""
    start_method: Literal["fork", "spawn", "forkserver"] = "fork"
    """How the local pool starts workers; fork lets methods defined in scripts or tests run."""
    ray_address: str | None = None
    """Address of a running Ray cluster (`ray.init(address=...)`); None starts a local instance."""
    ray_cpus_per_cell: float = 1.0
    """CPUs Ray reserves for each cell."""
    threads_per_cell: int = 1
    """torch threads of every cell's stages (it replaces pretrain, train and baselines
    `num_threads`): cells run side by side, one per core, and extra threads only contend."""
    resume: bool = True
    """Continue a cell interrupted mid-stage from its last checkpoint instead of restarting it."""
    aggregate_only: bool = False
    """Run nothing: aggregate the cells already finished and write the tables and figure."""
    progress: bool = True
    """Show a progress bar over cells (cells themselves run without bars; see sweep.log)."""

    @property
    def root(self) -> Path:
        """The sweep folder."""
        return Path(self.runs_root) / self.name

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["runs_root"] = str(self.runs_root)
        d["config"] = None if self.config is None else str(self.config)
        return d


# -- methods ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MethodSpec:
    """How the sweep runs one method and where it finds the method's learning curve."""

    run: Callable[[Config], Any]
    """Runs one cell: fills `cfg.run_dir_path` + `suffix` with results.json (and metrics.csv)."""
    curve_metric: str = "eval/acs_mean"
    """metrics.csv scalar plotted against environment steps in the learning-curve figure."""
    curve_stage: str | None = None
    """Stage of that scalar in metrics.csv; None = whichever stage logged it."""
    prepare: Callable[[Config], Any] | None = None
    """Run once per dataset in the driver, before any cell (shared inputs, e.g. the play data)."""
    available: Callable[[], str | None] = lambda: None
    """Returns why the method cannot run here (a one-line reason), or None when it can."""
    suffix: str | None = None
    """None: the cell runs in ``<env>/<method>/seed<k>``. A string: in ``<env>/seed<k><suffix>``,
    beside the SkillTree run of the same env and seed (how baselines find what they reuse)."""
    needs: tuple[str, ...] = ()
    """Methods whose cell of the same env and seed must finish first when both are in the sweep
    (the runs this one reuses); if that cell fails, this one trains what it needs itself."""
    ignores: tuple[str, ...] = ()
    """Config sections the method never reads. They are left out of its cell fingerprint, so
    changing them (e.g. SkillTree's distillation) neither reruns its finished cells nor
    discards an interrupted cell's checkpoints."""


def prepare_dataset(cfg: Config) -> None:
    """Generate the preset's play dataset once, so parallel cells never write it concurrently."""
    if cfg.dataset is not None:
        return
    collect(cfg.collect, cfg.preset.family, progress=False)


def _run_skilltree(cfg: Config) -> None:
    run_all(cfg)


@dataclass(frozen=True)
class _BaselineRun:
    """A picklable callable running one baseline by name."""

    name: str

    def __call__(self, cfg: Config) -> None:
        run_baseline(cfg, self.name)


def _baselines_available() -> str | None:
    if importlib.util.find_spec("skilltree.baselines.runner") is None:
        return "skilltree.baselines.runner is not installed in this checkout"
    return None


METHODS: dict[str, MethodSpec] = {
    "skilltree": MethodSpec(run=_run_skilltree, curve_metric="eval_soft/acs_mean",
                            curve_stage="train", prepare=prepare_dataset, suffix=""),
    **{name: MethodSpec(run=_BaselineRun(name), curve_metric="eval/acs_mean",
                        prepare=prepare_dataset, available=_baselines_available,
                        suffix=f"-{name}", needs=needs, ignores=("distill", "explain"))
       for name, needs in (("spirl", ()), ("vq-spirl", ("skilltree",)), ("bc-sac", ()),
                           ("cart", ("spirl",)))},
}
"""The methods `skilltree sweep --methods` knows; `register_method` adds to it."""


def register_method(name: str, spec: MethodSpec) -> None:
    """Make `name` usable in `SweepConfig.methods` (the local pool needs `fork` or an importable
    `spec.run`; Ray pickles it with cloudpickle)."""
    METHODS[name] = spec


# -- planning -----------------------------------------------------------------------------------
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

    @property
    def run_dir(self) -> Path:
        path = self.config.run_dir_path
        return path.with_name(path.name + self.suffix)

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.env, self.method, self.seed)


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
    shared = load_override_file(sweep.config) if sweep.config is not None else {}
    shared = deep_merge(shared, parse_overrides(sweep.overrides))
    reserved = sorted(set(shared) & set(_RESERVED_KEYS))
    if reserved:
        raise SkillTreeError(f"sweep overrides may not set {', '.join(reserved)}: the sweep sets "
                             f"them per cell (use --envs, --budget, --seeds, --runs-root)")
    cells = []
    for env in sweep.envs:
        base = build_config(env=env, budget=sweep.budget, file_overrides=shared)
        env_name = base.preset.name
        base = with_threads(base, sweep.threads_per_cell)
        for method in sweep.methods:
            spec = methods[method]
            folder = sweep.root / env_name
            for seed in sweep.seeds:
                cfg = replace(base, seed=int(seed),
                              runs_root=folder if spec.suffix is not None else folder / method,
                              run_name=f"seed{seed}", resume=sweep.resume, progress=False)
                cells.append(Cell(env=env_name, method=method, seed=int(seed), config=cfg,
                                  run=spec.run,
                                  fingerprint=cell_fingerprint(method, cfg, spec.ignores),
                                  suffix=spec.suffix or "",
                                  needs=tuple(m for m in spec.needs if m in sweep.methods)))
    if len({c.key for c in cells}) != len(cells):
        raise SkillTreeError(f"environments {list(sweep.envs)} name the same preset twice")
    return cells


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
    waiting = {c.key for c in queue} | {c.key for c in in_flight}
    for i, cell in enumerate(queue):
        if not any((cell.env, need, cell.seed) in waiting for need in cell.needs):
            return queue.pop(i)
    return queue.pop(0) if queue and not in_flight else None


def is_cell_done(cell: Cell) -> bool:
    """Finished under this exact configuration, with its results on disk."""
    run_dir = RunDir(cell.run_dir)
    return run_dir.is_done(DONE_STAGE, cell.fingerprint) and run_dir.file("results.json").exists()


# -- running one cell (in a worker process) -------------------------------------------------------
def _init_worker() -> None:
    """One thread per worker process: N single-threaded cells beat N cells fighting over N
    cores."""
    torch.set_num_threads(1)


def execute_cell(cell: Cell) -> CellOutcome:
    """Run one cell, logging its console output to sweep.log; never raises for a cell's error."""
    _init_worker()
    run_dir = RunDir(cell.run_dir).create()
    run_dir.done_marker(DONE_STAGE).unlink(missing_ok=True)
    run_dir.file(FAILED_MARKER).unlink(missing_ok=True)
    # Resume checkpoints only if the interrupted attempt ran this same configuration; after a
    # config change the cell starts its changed stages afresh (unchanged finished stages are
    # still reused through their own markers).
    attempt = run_dir.file(ATTEMPT_MARKER)
    same = attempt.exists() and _marker_fingerprint(attempt) == cell.fingerprint
    cfg = replace(cell.config, resume=cell.config.resume and same)
    write_json(attempt, {"fingerprint": cell.fingerprint, "time": time.time(),
                         "resume": cfg.resume})
    started = time.perf_counter()
    ident = {"env": cell.env, "method": cell.method, "seed": cell.seed,
             "run_dir": str(cell.run_dir)}
    try:
        with run_dir.file(CELL_LOG).open("a") as log, contextlib.redirect_stdout(log), \
                contextlib.redirect_stderr(log):
            cell.run(cfg)
        if not run_dir.file("results.json").exists():
            raise ArtifactError(f"{cell.run_dir}: method '{cell.method}' finished without "
                                f"writing results.json")
    except Exception as exc:
        seconds = time.perf_counter() - started
        error = f"{type(exc).__name__}: {exc}".splitlines()[0]
        write_json(run_dir.file(FAILED_MARKER), {**ident, "error": error, "seconds": seconds,
                                                 "traceback": traceback.format_exc()})
        return CellOutcome(cell.env, cell.method, cell.seed, "failed", seconds,
                           str(cell.run_dir), error)
    seconds = time.perf_counter() - started
    run_dir.mark_done(DONE_STAGE, cell.fingerprint, seconds=seconds, **ident)
    return CellOutcome(cell.env, cell.method, cell.seed, "done", seconds, str(cell.run_dir))


def _marker_fingerprint(path: Path) -> str | None:
    try:
        return read_json(path).get("fingerprint")
    except (ArtifactError, AttributeError):
        return None


def _lost(cell: Cell, why: str) -> CellOutcome:
    """A cell whose worker vanished: record it on disk as execute_cell would have."""
    error = f"WorkerLost: {why}"
    with contextlib.suppress(OSError):
        write_json(RunDir(cell.run_dir).create().file(FAILED_MARKER),
                   {"env": cell.env, "method": cell.method, "seed": cell.seed, "error": error})
    return CellOutcome(cell.env, cell.method, cell.seed, "failed", 0.0, str(cell.run_dir), error)


# -- backends -----------------------------------------------------------------------------------
OnDone = Callable[[CellOutcome], None]


def run_local(cells: Sequence[Cell], workers: int, on_done: OnDone,
              start_method: str = "fork") -> None:
    """A process pool with at most `workers` cells in flight.

    Submitting no more than `workers` at a time means a worker that dies (killed, out of memory,
    a crash in native code) breaks the pool for at most the cells then running: they are
    recorded as failed, and a fresh pool takes the rest.
    """
    ctx = multiprocessing.get_context(start_method)
    queue = list(cells)
    while queue:
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                 initializer=_init_worker) as pool:
            running: dict[Any, Cell] = {}
            broken = False
            while (queue or running) and not broken:
                while len(running) < workers and (cell := next_ready(
                        queue, list(running.values()))) is not None:
                    running[pool.submit(execute_cell, cell)] = cell
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in finished:
                    cell = running.pop(fut)
                    try:
                        on_done(fut.result())
                    except BrokenProcessPool:
                        broken = True
                        on_done(_lost(cell, "a worker process died while this cell ran "
                                            "(killed, out of memory, or a native crash)"))
            for cell in running.values():  # lost with the broken pool
                on_done(_lost(cell, "its worker pool broke when another cell's worker died"))


def run_ray(cells: Sequence[Cell], on_done: OnDone, address: str | None = None,
            num_cpus: int | None = None, cpus_per_cell: float = 1.0) -> None:
    """Each cell as a Ray task; a local Ray instance unless `address` names a cluster.

    On a multi-node cluster every node needs skilltree installed and runs_root (and the Minari
    dataset root) on a shared filesystem: cells write their run directories where they run.
    """
    try:
        import ray
    except ImportError:
        raise SkillTreeError("the ray backend needs Ray: pip install 'skilltree[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        if address is not None:
            ray.init(address=address, log_to_driver=False)
        else:  # cells return small records, so a small object store is plenty
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False,
                     object_store_memory=128 * 1024**2)
    try:
        task = ray.remote(num_cpus=cpus_per_cell, max_retries=0)(execute_cell)
        queue, pending = list(cells), {}
        while queue or pending:
            while (cell := next_ready(queue, list(pending.values()))) is not None:
                pending[task.remote(cell)] = cell  # Ray queues tasks beyond its CPUs itself
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                cell = pending.pop(ref)
                try:
                    on_done(ray.get(ref))
                except Exception as exc:  # the worker died or the task could not be run
                    on_done(_lost(cell, f"ray task failed ({type(exc).__name__}: "
                                        f"{str(exc).splitlines()[0] if str(exc) else ''})"))
    finally:
        if started_here:
            ray.shutdown()


# -- aggregation --------------------------------------------------------------------------------
@dataclass(frozen=True)
class TableRow:
    """One line of Table 1: a method's policy in one environment, summarised over seeds."""

    env: str
    method: str
    policy: str
    seeds: tuple[int, ...]
    """Seeds whose results entered this row."""
    acs_mean: float
    """Mean over seeds of each seed's mean ACS over its evaluation episodes."""
    acs_std_seeds: float
    """Population std (ddof=0) over seeds of the per-seed mean ACS: the paper's +- spread."""
    acs_per_seed: tuple[float, ...]
    """Each seed's mean ACS, in the order of `seeds` (a mean hides whether one seed failed)."""
    acs_std_episodes: float
    """Std of ACS over all episodes of all seeds pooled (from each seed's mean, std, count)."""
    episodes: int
    """Evaluation episodes over all seeds."""
    leaves: float | None
    """Mean leaf count over seeds (None for policies without leaves)."""
    success: dict[str, float] = field(default_factory=dict)
    """Mean over seeds of each subtask's in-order success rate."""
    out_of_order: dict[str, float] | None = None
    """Mean over seeds of the fraction of episodes that completed each subtask before its turn
    (`PolicyResult.out_of_order`), over the seeds that recorded it; None if none did (results
    written before it existed)."""

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["seeds"] = list(self.seeds)
        d["acs_per_seed"] = list(self.acs_per_seed)
        return d


def aggregate_table(results: Sequence[tuple[str, str, int, Mapping[str, Any]]]) -> list[TableRow]:
    """Table 1 rows from per-cell results: (env, method, seed, results.json content) tuples.

    Rows keep the order in which environments, methods and policies first appear.
    """
    groups: dict[tuple[str, str, str], list[tuple[int, Mapping[str, Any]]]] = {}
    for env, method, seed, res in results:
        for row in res.get("rows", []):
            groups.setdefault((env, method, row["name"]), []).append((seed, row))
    table = []
    for (env, method, policy), items in groups.items():
        items = sorted(items, key=lambda t: t[0])
        means = np.array([r["acs_mean"] for _, r in items], dtype=np.float64)
        stds = np.array([r["acs_std"] for _, r in items], dtype=np.float64)
        counts = np.array([r["episodes"] for _, r in items], dtype=np.float64)
        pooled = float(np.sum(counts * means) / np.sum(counts))
        pooled_var = float(np.sum(counts * (stds**2 + (means - pooled) ** 2)) / np.sum(counts))
        leaves = [r["leaves"] for _, r in items if r.get("leaves") is not None]
        subtasks = list(items[0][1].get("success", {}))
        success = {t: float(np.mean([r.get("success", {}).get(t, np.nan) for _, r in items]))
                   for t in subtasks}
        early = [r["out_of_order"] for _, r in items if r.get("out_of_order")]
        out_of_order = {t: float(np.mean([e.get(t, 0.0) for e in early]))
                        for t in dict.fromkeys(t for e in early for t in e)} if early else None
        table.append(TableRow(
            env=env, method=method, policy=policy, seeds=tuple(s for s, _ in items),
            acs_mean=float(means.mean()), acs_std_seeds=float(means.std()),
            acs_per_seed=tuple(float(m) for m in means),
            acs_std_episodes=math.sqrt(max(pooled_var, 0.0)), episodes=int(counts.sum()),
            leaves=float(np.mean(leaves)) if leaves else None, success=success,
            out_of_order=out_of_order,
        ))
    return table


def _fmt_leaves(leaves: float | None) -> str:
    if leaves is None:
        return "-"
    return str(int(leaves)) if float(leaves).is_integer() else f"{leaves:.1f}"


def table_markdown(rows: Sequence[TableRow], expected_seeds: int | None = None) -> str:
    """Table 1 per environment: ACS mean +- std over seeds, pooled episode std, leaves, success."""
    out = []
    for env in dict.fromkeys(r.env for r in rows):
        env_rows = [r for r in rows if r.env == env]
        subtasks = list(dict.fromkeys(t for r in env_rows for t in r.success))
        head = ["Method", "Policy", "ACS (mean ± std over seeds)", "per seed", "ACS std (episodes)",
                "Leaves", "Seeds", *subtasks, "Out of order"]
        out += [f"### {env}", "", "| " + " | ".join(head) + " |",
                "|" + "|".join(["---"] * len(head)) + "|"]
        for r in env_rows:
            seeds = str(len(r.seeds))
            if expected_seeds is not None and len(r.seeds) != expected_seeds:
                seeds += f" of {expected_seeds}"
            cells = [r.method, r.policy, f"{r.acs_mean:.2f} ± {r.acs_std_seeds:.2f}",
                     ", ".join(f"{a:.2f}" for a in r.acs_per_seed), f"{r.acs_std_episodes:.2f}",
                     _fmt_leaves(r.leaves), seeds,
                     *[f"{r.success[t]:.2f}" if t in r.success else "-" for t in subtasks],
                     format_out_of_order(r.out_of_order)]
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    out.append("ACS = subtasks completed in the prescribed order per episode. The ± is the "
               "population std over seeds of each seed's mean over its evaluation episodes "
               "('per seed' lists those means in seed order); 'ACS std (episodes)' pools every "
               "episode of every seed. Leaves = mean over seeds; subtask columns = mean over "
               "seeds of the in-order success rate; out of order = mean over seeds of the "
               "fraction of episodes that completed a subtask before its turn, those of at least "
               "0.005 ('-': none; 'n/a': not recorded by these results).")
    return "\n".join(out) + "\n"


# -- learning curves ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Curve:
    """A method's evaluation ACS against environment steps, summarised over seeds."""

    env: str
    method: str
    metric: str
    steps: list[float]
    mean: list[float]
    std: list[float]
    """Population std over seeds at each step."""
    seeds: int


def summarize_curves(series: Sequence[tuple[np.ndarray, np.ndarray]]
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over seeds on a common step grid.

    Seeds count environment steps in batches of whole episodes, so their evaluation steps differ
    slightly; each seed is linearly interpolated onto the union of all evaluation steps inside
    the range every seed covers (the whole union when the ranges do not overlap, extending each
    seed's first and last values).
    """
    series = [(np.asarray(s, np.float64), np.asarray(v, np.float64)) for s, v in series if len(s)]
    if not series:
        empty = np.zeros(0)
        return empty, empty, empty
    ordered = [(s[np.argsort(s, kind="stable")], v[np.argsort(s, kind="stable")])
               for s, v in series]
    union = np.unique(np.concatenate([s for s, _ in ordered]))
    lo, hi = max(s[0] for s, _ in ordered), min(s[-1] for s, _ in ordered)
    grid = union[(union >= lo) & (union <= hi)]
    if grid.size == 0:
        grid = union
    stacked = np.stack([np.interp(grid, s, v) for s, v in ordered])
    return grid, stacked.mean(axis=0), stacked.std(axis=0)


def read_curve(run_dir: Path, spec: MethodSpec) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of the method's curve scalar in a cell's metrics.csv (empty if absent).

    A step logged twice (e.g. by a resumed stage) keeps its last value.
    """
    path = Path(run_dir) / "metrics.csv"
    if not path.exists():
        return np.zeros(0), np.zeros(0)
    by_step: dict[int, float] = {}
    for row in read_metrics(path):
        if row["name"] != spec.curve_metric:
            continue
        if spec.curve_stage is not None and row["stage"] != spec.curve_stage:
            continue
        by_step[int(row["step"])] = float(row["value"])
    steps = np.array(sorted(by_step), dtype=np.float64)
    return steps, np.array([by_step[int(s)] for s in steps], dtype=np.float64)


def plot_learning_curves(curves: Sequence[Curve], path_stem: Path) -> list[Path]:
    """One panel per environment, one line per method (mean, shaded +- std); PNG and SVG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = list(dict.fromkeys(c.env for c in curves)) or ["(no curves)"]
    fig, axes = plt.subplots(1, len(envs), figsize=(5.5 * len(envs), 4), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        for c in (c for c in curves if c.env == env):
            steps, mean, std = (np.asarray(x) for x in (c.steps, c.mean, c.std))
            (line,) = ax.plot(steps, mean, marker="o", markersize=3,
                              label=f"{c.method} ({c.seeds} seed{'s' if c.seeds != 1 else ''})")
            ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2)
        ax.set_title(env)
        ax.set_xlabel("environment steps")
        ax.set_ylabel("evaluation ACS (mean ± std over seeds)")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize="small")
    fig.tight_layout()
    path_stem = Path(path_stem)
    path_stem.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for ext in ("png", "svg"):
        target = path_stem.with_suffix(f".{ext}")
        tmp = target.with_name(f".{target.stem}.tmp.{ext}")  # matplotlib picks format by suffix
        fig.savefig(tmp, dpi=150)
        os.replace(tmp, target)
        written.append(target)
    plt.close(fig)
    return written


# -- the sweep ----------------------------------------------------------------------------------
def _skipped_outcome(cell: Cell) -> CellOutcome:
    info = read_json(RunDir(cell.run_dir).done_marker(DONE_STAGE))
    return CellOutcome(cell.env, cell.method, cell.seed, "skipped",
                       float(info.get("seconds", 0.0)), str(cell.run_dir))


def _prepare_inputs(cells: Sequence[Cell], methods: Mapping[str, MethodSpec],
                    on_failed: OnDone) -> list[Cell]:
    """Run each method's `prepare` once per dataset; cells whose inputs failed are dropped."""
    ready, results = [], {}
    for cell in cells:
        prepare = methods[cell.method].prepare
        if prepare is None:
            ready.append(cell)
            continue
        key = (id(prepare), cell.env, cell.config.dataset_ref())
        if key not in results:
            try:
                prepare(cell.config)
                results[key] = None
            except Exception as exc:
                results[key] = f"{type(exc).__name__}: {exc}".splitlines()[0]
        if results[key] is None:
            ready.append(cell)
        else:
            error = f"preparing inputs failed: {results[key]}"
            write_json(RunDir(cell.run_dir).create().file(FAILED_MARKER),
                       {"env": cell.env, "method": cell.method, "seed": cell.seed,
                        "error": error})
            on_failed(CellOutcome(cell.env, cell.method, cell.seed, "failed", 0.0,
                                  str(cell.run_dir), error))
    return ready


def _progress(enabled: bool, total: int):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(TextColumn("sweep"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   TextColumn("{task.fields[info]}"), disable=not enabled)
    return bar, bar.add_task("sweep", total=total, info="")


def run_sweep(sweep: SweepConfig, methods: Mapping[str, MethodSpec] | None = None
              ) -> dict[str, Any]:
    """Run every unfinished cell, then aggregate all finished ones; return the root results."""
    started = time.perf_counter()
    methods = METHODS if methods is None else methods
    cells = plan_cells(sweep, methods)
    sweep.root.mkdir(parents=True, exist_ok=True)
    write_json(sweep.root / "sweep.json", sweep.to_dict())
    outcomes: dict[tuple[str, str, int], CellOutcome] = {}
    todo = []
    for cell in cells:
        if is_cell_done(cell):
            outcomes[cell.key] = _skipped_outcome(cell)
        elif not sweep.aggregate_only:
            todo.append(cell)
    if todo:
        bar, task = _progress(sweep.progress, len(todo))
        counts = {"done": 0, "failed": 0}

        def on_done(outcome: CellOutcome) -> None:
            outcomes[(outcome.env, outcome.method, outcome.seed)] = outcome
            counts[outcome.status] += 1
            bar.update(task, advance=1, info=f"done {counts['done']}  failed {counts['failed']}"
                       + (f"  last failure: {outcome.method}/seed{outcome.seed}"
                          if counts["failed"] else ""))

        with bar:
            ready = _prepare_inputs(todo, methods, on_done)
            workers = max(1, min(sweep.workers or os.cpu_count() or 1, len(ready) or 1))
            if ready and sweep.backend == "ray":
                run_ray(ready, on_done, address=sweep.ray_address,
                        num_cpus=sweep.workers or os.cpu_count(),
                        cpus_per_cell=sweep.ray_cpus_per_cell)
            elif ready:
                run_local(ready, workers, on_done, start_method=sweep.start_method)
    wall = time.perf_counter() - started
    report = write_report(sweep, cells, outcomes, methods, wall)
    _print_summary(sweep, report)
    return report


def _print_summary(sweep: SweepConfig, report: Mapping[str, Any]) -> None:
    from rich.console import Console

    console = Console()
    n = report["counts"]
    console.print(f"sweep {sweep.name}: {n['done']} ran, {n['skipped']} already finished, "
                  f"{n['failed']} failed, {n['not run']} not run in {report['wall_time_s']:.1f} s"
                  f" -> {sweep.root / 'results.md'}", markup=False)
    for c in report["cells"]:
        if c["status"] == "failed":
            console.print(f"  failed: {c['env']}/{c['method']}/seed{c['seed']}: {c['error']} "
                          f"(see {Path(c['run_dir']) / FAILED_MARKER})", markup=False,
                          soft_wrap=True)


def write_report(sweep: SweepConfig, cells: Sequence[Cell],
                 outcomes: Mapping[tuple[str, str, int], CellOutcome],
                 methods: Mapping[str, MethodSpec], wall_seconds: float) -> dict[str, Any]:
    """Aggregate every finished cell into results.json, results.md and the curve figure."""
    outcomes = dict(outcomes)
    finished, per_cell = [], []
    for c in cells:
        if c.key not in outcomes or outcomes[c.key].status == "failed":
            continue
        try:
            per_cell.append((c.env, c.method, c.seed, read_json(c.run_dir / "results.json")))
            finished.append(c)
        except ArtifactError as exc:  # deleted or corrupted since: report it, keep the rest
            outcomes[c.key] = replace(outcomes[c.key], status="failed", error=str(exc))
    rows = aggregate_table(per_cell)
    curves = []
    for env in dict.fromkeys(c.env for c in cells):
        for method in dict.fromkeys(c.method for c in cells):
            group = [c for c in finished if c.env == env and c.method == method]
            series = [read_curve(c.run_dir, methods[method]) for c in group]
            series = [s for s in series if len(s[0])]
            if not series:
                continue
            steps, mean, std = summarize_curves(series)
            curves.append(Curve(env, method, methods[method].curve_metric, steps.tolist(),
                                mean.tolist(), std.tolist(), len(series)))
    figures = plot_learning_curves(curves, sweep.root / "learning_curves")
    cell_records = []
    for c in cells:
        o = outcomes.get(c.key)
        cell_records.append({"env": c.env, "method": c.method, "seed": c.seed,
                             "status": "not run" if o is None else o.status,
                             "seconds": None if o is None else o.seconds,
                             "run_dir": str(c.run_dir), "fingerprint": c.fingerprint,
                             "error": None if o is None else o.error})
    status_counts = {s: sum(r["status"] == s for r in cell_records)
                     for s in ("done", "skipped", "failed", "not run")}
    compute = sum(r["seconds"] or 0.0 for r in cell_records if r["status"] in ("done", "skipped"))
    report = {
        "name": sweep.name, "sweep": sweep.to_dict(), "wall_time_s": wall_seconds,
        "cell_seconds_total": compute, "counts": status_counts, "cells": cell_records,
        "table": [r.to_dict() for r in rows], "curves": [asdict(c) for c in curves],
        "figures": [p.name for p in figures],
    }
    write_json(sweep.root / "results.json", report)
    write_text(sweep.root / "results.md", _report_markdown(sweep, rows, cell_records,
                                                           status_counts, wall_seconds, compute))
    return report


def _report_markdown(sweep: SweepConfig, rows: Sequence[TableRow], cells: Sequence[dict],
                     counts: Mapping[str, int], wall: float, compute: float) -> str:
    lines = [f"# Sweep `{sweep.name}`", "",
             f"Environments: {', '.join(dict.fromkeys(c['env'] for c in cells))}; methods: "
             f"{', '.join(sweep.methods)}; seeds: {', '.join(map(str, sweep.seeds))}; "
             f"budget: {sweep.budget}; backend: {sweep.backend}.", "",
             f"Cells: {counts['done']} ran, {counts['skipped']} already finished, "
             f"{counts['failed']} failed, {counts['not run']} not run. Wall time of this sweep "
             f"invocation: {wall:.1f} s; cell time of all finished cells: {compute:.1f} s.", ""]
    lines.append(table_markdown(rows, expected_seeds=len(sweep.seeds)) if rows
                 else "No finished cells yet.\n")
    lines += ["![learning curves](learning_curves.png)", ""]
    failed = [c for c in cells if c["status"] == "failed"]
    if failed:
        lines += ["## Failed cells", "", "Rerun the sweep to retry them; each run directory has "
                  f"`{FAILED_MARKER}` (with the traceback) and `{CELL_LOG}`.", ""]
        lines += [f"- {c['env']} / {c['method']} / seed {c['seed']}: {c['error']}"
                  for c in failed]
        lines.append("")
    return "\n".join(lines)
