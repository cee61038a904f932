"""Running one cell in a worker process: its log, its markers, and failures kept on disk."""

from __future__ import annotations

import contextlib
import time
import traceback
from dataclasses import replace
from pathlib import Path

import torch

from skilltree.errors import ArtifactError
from skilltree.io import read_json, write_json
from skilltree.runs import RunDir, RunLockedError
from skilltree.sweep.plan import (
    ATTEMPT_MARKER,
    CELL_LOG,
    DONE_STAGE,
    FAILED_MARKER,
    Cell,
    CellOutcome,
    is_cell_done,
    skipped_outcome,
)
from skilltree.sweep.table_json import git_commit, machine_spec


def init_worker() -> None:
    """One thread per worker process: N single-threaded cells beat N cells fighting over N
    cores."""
    torch.set_num_threads(1)


_COMMIT: str | None = None


def process_commit() -> str:
    """The commit of the checkout when this process first asked, i.e. before its first cell: the
    code a long-lived process runs, whatever lands while it runs."""
    global _COMMIT
    if _COMMIT is None:
        _COMMIT = git_commit()
    return _COMMIT


def execute_cell(cell: Cell) -> CellOutcome:
    """Run one cell, logging its console output to sweep.log; never raises for a cell's error.
    A cell that another process finished since the sweep was planned is reported as already
    finished, its marker (time, commit) left as that process wrote it."""
    init_worker()
    commit = process_commit()
    try:
        run_dir = RunDir(cell.run_dir).create()
    except RunLockedError as exc:  # another process runs this cell: leave its folder alone
        return CellOutcome(cell.env, cell.method, cell.seed, "failed", 0.0, str(cell.run_dir),
                           f"RunLockedError: {exc}".splitlines()[0])
    if is_cell_done(cell):
        return skipped_outcome(cell)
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
    run_dir.mark_done(DONE_STAGE, cell.fingerprint, seconds=seconds, commit=commit,
                      machine=machine_spec(), **ident)
    return CellOutcome(cell.env, cell.method, cell.seed, "done", seconds, str(cell.run_dir))


def _marker_fingerprint(path: Path) -> str | None:
    try:
        return read_json(path).get("fingerprint")
    except (ArtifactError, AttributeError):
        return None


def lost_outcome(cell: Cell, why: str) -> CellOutcome:
    """A cell whose worker vanished: record it on disk as execute_cell would have."""
    error = f"WorkerLost: {why}"
    with contextlib.suppress(OSError):
        write_json(RunDir(cell.run_dir).create().file(FAILED_MARKER),
                   {"env": cell.env, "method": cell.method, "seed": cell.seed, "error": error})
    return CellOutcome(cell.env, cell.method, cell.seed, "failed", 0.0, str(cell.run_dir), error)
