"""Parallel simulation: the N envs of a batched environment split over W worker processes.

`ParallelEnv` has the interface of the family's serial batched env (`BatchedMiniKitchen`,
`BatchedKitchenEnv`, `BatchedTaskEnv`): the attributes the stages read (`num_envs`, `obs_dim`,
`act_dim`, `subtasks`, `tasks`, `feature_names`), `reset(seed, mask)`, `step(actions)` with the
same (N, ...) info arrays, `reset_to_observations(obs, mask)`, `get_state() / set_state(state)`
and `close()`, and no auto-reset, so the collector, the evaluator and every stage run on it
unchanged. Worker w owns the family's own batched env (its simulations) for the contiguous env
indices `slices[w]`.

The conventions are Gymnasium's `AsyncVectorEnv`'s where they fit: one command pipe per worker,
observations and actions in shared memory, `step_async` / `step_wait`, the attributes read from a
probe env built in the parent, and the `spawn` or `forkserver` start methods only (never a fork
of a parent that holds torch threads or MuJoCo state).

Seeding is by env index, not by worker: the parent draws every reset's randomness for all N envs
exactly as the serial env draws it (`skilltree.envs.reset_seeding`: start observations for
MiniKitchen, one seed per env for the MuJoCo families) and each worker applies its rows, so the
same seeds give the same transitions with any number of workers.

A failure ends the run rather than hanging it: a worker that dies, raises, or sends no reply
within `timeout_s` (of this process's waiting: a paused job does not age it) raises a one-line
`EnvWorkerError` naming the worker, its env indices and the cause (the signal or exit code, or
the exception's first line), after every worker is stopped.
Replies are awaited together with the workers' process sentinels, so a death is noticed at once.
Workers are stopped by `close()`, by any failure, when the env is garbage collected or the
interpreter exits (`weakref.finalize`), and stop by themselves when the parent's pipe closes.
"""

from __future__ import annotations

import multiprocessing
import signal
import time
import traceback
import weakref
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any

import numpy as np

from skilltree.envs.reset_seeding import Plan, ResetSeeding
from skilltree.envs.tasks import env_mask
from skilltree.errors import EnvWorkerError, SkillTreeError

EnvMaker = Callable[[int], Any]
"""``make(num_envs)`` -> the family's serial batched env of that many envs. Workers are started
with `spawn` or `forkserver`, so it must pickle: a module-level class or a `functools.partial`
of one."""

MIRRORED = ("obs_dim", "act_dim", "subtasks", "tasks", "feature_names", "max_episode_steps")
"""Attributes of the serial env that `ParallelEnv` offers too (those the probe env has)."""

STOP_GRACE_S = 5.0
"""How long workers get to close their envs before they are terminated."""

WAIT_SLICE_S = 1.0
"""The longest single wait for a worker's reply; the reply timeout counts these slices, so a
run paused with its workers (Ctrl-Z, then fg) resumes instead of timing out."""
_clock = time.monotonic
"""The clock the reply timeout reads (a module attribute, so a test can make it jump)."""


def env_slices(num_envs: int, workers: int) -> list[tuple[int, int]]:
    """Contiguous [start, stop) env indices of each worker, sizes differing by at most one
    (larger first, as `numpy.array_split`)."""
    base, extra = divmod(num_envs, workers)
    bounds = np.cumsum([0] + [base + (w < extra) for w in range(workers)])
    return [(int(bounds[w]), int(bounds[w + 1])) for w in range(workers)]


def default_start_method() -> str:
    """`forkserver` where the platform has it (workers start from a small clean process),
    else `spawn`."""
    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


class ParallelEnv:
    """N envs of one family stepped in `workers` processes (see the module docstring).

    ``make(n)`` builds the family's serial batched env of n envs; ``seeding`` says how that
    env draws its reset randomness; ``seed`` seeds the reset generator as the serial env's
    ``seed`` does. ``timeout_s`` bounds every wait for a worker's reply, ``start_timeout_s``
    the wait for its env to be built (imports and simulator construction take longer).
    """

    def __init__(self, make: EnvMaker, num_envs: int, workers: int, seed: int | None,
                 seeding: ResetSeeding, timeout_s: float = 120.0,
                 start_timeout_s: float = 600.0, start_method: str | None = None) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.num_envs = int(num_envs)
        self.workers = min(int(workers), self.num_envs)
        self.slices = env_slices(self.num_envs, self.workers)
        self.seeding = seeding
        self.timeout_s = float(timeout_s)
        probe = make(1)
        try:
            for name in MIRRORED:
                if hasattr(probe, name):
                    setattr(self, name, getattr(probe, name))
        finally:
            getattr(probe, "close", lambda: None)()
        method = start_method or default_start_method()
        ctx = multiprocessing.get_context(method)
        if method == "forkserver":  # workers fork with this module (NumPy, Gymnasium) loaded
            ctx.set_forkserver_preload([__name__])
        obs_buf = ctx.RawArray("f", self.num_envs * self.obs_dim)  # float32
        act_buf = ctx.RawArray("d", self.num_envs * self.act_dim)  # float64: any float exactly
        self._obs = np.frombuffer(obs_buf, dtype=np.float32).reshape(self.num_envs, -1)
        self._act = np.frombuffer(act_buf, dtype=np.float64).reshape(self.num_envs, -1)
        self._procs: list[Any] = []
        self._conns: list[Connection] = []
        self._pending = False
        self._closed = False
        self._stop = weakref.finalize(self, _stop_workers, self._procs, self._conns)
        shapes = (self.num_envs, self.obs_dim, self.act_dim)
        for w, (lo, hi) in enumerate(self.slices):
            parent_end, child_end = ctx.Pipe()
            proc = ctx.Process(target=_work, name=f"skilltree-env-worker-{w}", daemon=True,
                               args=(make, seeding, lo, hi, shapes, obs_buf, act_buf, child_end))
            proc.start()
            child_end.close()  # the child's copy alone: its exit shows as EOF here
            self._procs.append(proc)
            self._conns.append(parent_end)
        self._gather("start", range(self.workers), start_timeout_s)
        self._rng = np.random.default_rng(seed)
        plan = seeding.plan_initial(self._rng, self.num_envs)
        if plan is not None:
            self._scatter("reset_to_observations", plan, np.ones(self.num_envs, dtype=bool))

    # -- the batched-env protocol --------------------------------------------------------------
    def reset(self, seed: int | None = None, mask: np.ndarray | None = None) -> np.ndarray:
        """Start new episodes (all, or where `mask` is True); return all observations. `seed`
        re-seeds the reset generator first, as in the serial env."""
        self._check_idle()
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        mask = self._mask(mask)
        self._scatter("reset", self.seeding.plan_reset(self._rng, mask), mask)
        return self._obs.copy()

    def reset_to_observations(self, obs: np.ndarray, mask: np.ndarray | None = None
                              ) -> np.ndarray:
        """Start each env (or those where `mask` is True) from the state its row of `obs`
        describes, as the serial env's `reset_to_observations`; return all observations."""
        self._check_idle()
        obs = np.asarray(obs)
        if obs.shape != (self.num_envs, self.obs_dim):
            raise ValueError(f"obs must have shape {(self.num_envs, self.obs_dim)}, "
                             f"got {obs.shape}")
        mask = self._mask(mask)
        self._scatter("reset_to_observations",
                      self.seeding.plan_reset_to_observations(self._rng, obs, mask), mask)
        return self._obs.copy()

    def reset_to_seeds(self, seeds: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Reset env i (or those where `mask` is True) with its own `seeds[i]`, as the serial
        env's `reset_to_seeds`; only for families seeded per env (`PerEnvSeeding`)."""
        self._check_idle()
        plan_seeds = getattr(self.seeding, "plan_reset_to_seeds", None)
        if plan_seeds is None:
            raise SkillTreeError(f"{type(self.seeding).__name__} envs have no per-env seeded "
                                 "reset (reset_to_seeds)")
        seeds = np.asarray(seeds)
        if seeds.shape != (self.num_envs,):
            raise ValueError(f"expected {self.num_envs} seeds, got shape {seeds.shape}")
        mask = self._mask(mask)
        self._scatter("reset", plan_seeds(seeds, mask), mask)
        return self._obs.copy()

    def step(self, actions: np.ndarray) -> tuple[
            np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Advance every env one step: `step_async` then `step_wait`."""
        self.step_async(actions)
        return self.step_wait()

    def step_async(self, actions: np.ndarray) -> None:
        """Hand the actions (N, act_dim) to the workers and return at once; the caller may work
        while the envs step, then collects the results with `step_wait`."""
        self._check_idle()
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, self.act_dim):
            raise ValueError(f"actions must have shape {(self.num_envs, self.act_dim)}, "
                             f"got {actions.shape}")
        self._act[...] = actions
        for w in range(self.workers):
            self._send(w, "step", actions.dtype.str)
        self._pending = True

    def step_wait(self) -> tuple[
            np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """The results of the pending `step_async`, as the serial env's `step` returns them."""
        if not self._pending:
            raise RuntimeError("step_wait called without a pending step_async")
        results = self._gather("step", range(self.workers))
        self._pending = False
        parts = [results[w] for w in range(self.workers)]
        reward, terminated, truncated = (np.concatenate([p[i] for p in parts]) for i in range(3))
        info = {key: np.concatenate([p[3][key] for p in parts]) for key in parts[0][3]}
        return self._obs.copy(), reward, terminated, truncated, info

    def get_state(self) -> dict[str, np.ndarray]:
        """The workers' `get_state()` arrays joined along the env axis."""
        self._check_idle()
        for w in range(self.workers):
            self._send(w, "get_state", None)
        parts = self._gather("get_state", range(self.workers))
        return {key: np.concatenate([parts[w][key] for w in range(self.workers)])
                for key in parts[0]}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore a `get_state` result: each worker gets its rows of every array."""
        self._check_idle()
        state = {key: np.asarray(value) for key, value in state.items()}
        for key, value in state.items():
            if value.ndim == 0 or len(value) != self.num_envs:
                raise ValueError(f"state[{key!r}]: shape {value.shape}, expected "
                                 f"({self.num_envs}, ...)")
        for w, (lo, hi) in enumerate(self.slices):
            self._send(w, "set_state", {key: value[lo:hi] for key, value in state.items()})
        self._gather("set_state", range(self.workers))

    def close(self) -> None:
        """Stop every worker (each closes its envs); idempotent."""
        self._closed = True
        self._pending = False
        self._stop()

    def __enter__(self) -> ParallelEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def pids(self) -> list[int | None]:
        """The worker processes' ids, in worker order."""
        return [proc.pid for proc in self._procs]

    # -- messaging -----------------------------------------------------------------------------
    def _mask(self, mask: np.ndarray | None) -> np.ndarray:
        return env_mask(mask, self.num_envs)

    def _check_idle(self) -> None:
        if self._closed:
            raise RuntimeError("the ParallelEnv is closed")
        if self._pending:
            raise RuntimeError("a step is pending: call step_wait first")

    def _scatter(self, command: str, plan: Plan, mask: np.ndarray) -> None:
        """Send each worker with a masked env its rows of `plan` and of `mask`; wait for all."""
        busy = [w for w, (lo, hi) in enumerate(self.slices) if mask[lo:hi].any()]
        for w in busy:
            lo, hi = self.slices[w]
            self._send(w, command, ({key: value[lo:hi] for key, value in plan.items()},
                                    mask[lo:hi]))
        self._gather(command, busy)

    def _send(self, w: int, command: str, payload: Any) -> None:
        try:
            self._conns[w].send((command, payload))
        except (BrokenPipeError, ConnectionResetError, EOFError):
            self._fail(w, self._death(w))

    def _gather(self, command: str, workers: Sequence[int] | range,
                timeout_s: float | None = None) -> dict[int, Any]:
        """Each listed worker's reply to `command` within `timeout_s` (default: the env's);
        any failure raises `EnvWorkerError`."""
        waiting, out = list(workers), {}
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        waited = 0.0
        while waiting:
            if waited >= timeout_s:
                self._procs[waiting[0]].kill()  # a worker that does not answer is not asked
                self._fail(waiting[0], f"sent no reply to '{command}' within {timeout_s:g} s")
            handles = [self._conns[w] for w in waiting]
            slice_s = min(WAIT_SLICE_S, timeout_s - waited)
            started = _clock()
            ready = wait(handles + [self._procs[w].sentinel for w in waiting], slice_s)
            # A wait is credited at most its slice: while this process was stopped (Ctrl-Z,
            # SIGSTOP of the job) the clock ran on, but the workers were not being waited for.
            waited += min(_clock() - started, slice_s)
            for w in list(waiting):
                conn, dead = self._conns[w], self._procs[w].sentinel in ready
                if conn in ready or (dead and conn.poll()):
                    try:
                        status, value = conn.recv()
                    except (EOFError, OSError):
                        self._fail(w, self._death(w))
                    if status == "error":
                        self._fail(w, f"raised {value[0]}", value[1])
                    out[w] = value
                    waiting.remove(w)
                elif dead:
                    self._fail(w, self._death(w))
        return out

    def _death(self, w: int) -> str:
        proc = self._procs[w]
        proc.join(timeout=STOP_GRACE_S)
        code = proc.exitcode
        if code is None:
            return "closed its pipe but is still running"
        if code < 0:
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = f"signal {-code}"
            return f"died: killed by {name} (exit code {code})"
        return f"died with exit code {code}"

    def _fail(self, w: int, cause: str, worker_traceback: str | None = None) -> None:
        lo, hi = self.slices[w]
        envs = f"env {lo}" if hi - lo == 1 else f"envs {lo}-{hi - 1}"
        self.close()
        error = EnvWorkerError(f"env worker {w} of {self.workers} ({envs}) {cause}")
        error.worker_traceback = worker_traceback  # type: ignore[attr-defined]
        raise error


def _stop_workers(procs: list[Any], conns: list[Connection]) -> None:
    """Ask every worker to close its envs, then terminate (and kill) the ones still running."""
    for conn in conns:
        try:
            conn.send(("close", None))
        except (OSError, EOFError):
            pass
    deadline = time.monotonic() + STOP_GRACE_S
    for proc in procs:
        proc.join(timeout=max(0.0, deadline - time.monotonic()))
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout=1.0)
        if proc.is_alive():
            proc.kill()
            proc.join()
    for conn in conns:
        conn.close()


def _describe(exc: BaseException) -> tuple[str, str]:
    """("Type: first line of the message", the full traceback) of an exception in a worker."""
    lines = str(exc).strip().splitlines()
    head = f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__
    return head, "".join(traceback.format_exception(exc))


def _work(make: EnvMaker, seeding: ResetSeeding, lo: int, hi: int,
          shapes: tuple[int, int, int], obs_buf: Any, act_buf: Any, conn: Connection) -> None:
    """A worker's life: build the batched env of envs [lo, hi), then answer commands until
    `close` or until the parent's end of the pipe closes; an exception is sent back, then the
    worker stops."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    num_envs, obs_dim, act_dim = shapes
    obs = np.frombuffer(obs_buf, dtype=np.float32).reshape(num_envs, obs_dim)[lo:hi]
    act = np.frombuffer(act_buf, dtype=np.float64).reshape(num_envs, act_dim)[lo:hi]
    env = None
    try:
        try:
            env = make(hi - lo)
        except Exception as exc:
            conn.send(("error", _describe(exc)))
            return
        conn.send(("ok", None))
        while True:
            try:
                command, payload = conn.recv()
            except (EOFError, OSError):
                return  # the parent is gone
            if command == "close":
                return
            try:
                result = _run(command, payload, env, seeding, obs, act)
            except Exception as exc:
                conn.send(("error", _describe(exc)))
                return
            conn.send(("ok", result))
    except (OSError, EOFError):
        return  # the parent closed the pipe while a reply was being sent
    finally:
        if env is not None:
            try:
                getattr(env, "close", lambda: None)()
            except Exception:  # stopping anyway; the parent reports the failure that matters
                pass
        conn.close()


def _run(command: str, payload: Any, env: Any, seeding: ResetSeeding, obs: np.ndarray,
         act: np.ndarray) -> Any:
    """One command on the worker's batched env; observations go to shared memory."""
    if command == "step":
        new_obs, reward, terminated, truncated, info = env.step(act.astype(payload))
        new_obs = np.asarray(new_obs)
        if new_obs.dtype != np.float32:
            raise TypeError(f"the env returned {new_obs.dtype} observations; ParallelEnv "
                            "carries float32")
        obs[...] = new_obs
        return reward, terminated, truncated, info
    if command == "reset":
        plan, mask = payload
        seeding.apply_reset(env, plan, mask, obs)
        return None
    if command == "reset_to_observations":
        plan, mask = payload
        seeding.apply_reset_to_observations(env, plan, mask, obs)
        return None
    if command == "get_state":
        return env.get_state()
    if command == "set_state":
        seeding.apply_set_state(env, payload, obs)
        return None
    raise ValueError(f"unknown command {command!r}")
