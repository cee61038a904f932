"""Where cells run: a local process pool, or Ray tasks (Ray imported only when used)."""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from skilltree.errors import SkillTreeError
from skilltree.sweep.plan import Cell, CellOutcome, next_ready
from skilltree.sweep.worker import execute_cell, init_worker, lost_outcome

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
                                 initializer=init_worker) as pool:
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
                        on_done(lost_outcome(cell, "a worker process died while this cell ran "
                                            "(killed, out of memory, or a native crash)"))
            for cell in running.values():  # lost with the broken pool
                on_done(lost_outcome(cell, "its worker pool broke when another cell's worker died"))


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
                    on_done(lost_outcome(cell, f"ray task failed ({type(exc).__name__}: "
                                        f"{str(exc).splitlines()[0] if str(exc) else ''})"))
    finally:
        if started_here:
            ray.shutdown()
