"""Run directories and metric logging.

A run directory `runs/<name>/` holds everything one pipeline run produced::

    config.json      the full configuration (every field), written at the start
    dataset.json     the dataset id and path the run used
    checkpoints/     safetensors + JSON, written atomically
    metrics.csv      long format: stage, step, name, value, wall_time
    tb/              TensorBoard events of the same scalars
    figures/         PNG and SVG explanations
    results.json     evaluation results; results.md the same as a table

Each stage marks itself finished by writing `<stage>.done.json` holding a fingerprint of the
configuration it ran with and the size and SHA-256 of the final artifacts it wrote, so a later
stage (or `skilltree run`) can tell a finished artifact from a stale one produced under another
configuration, or from one damaged since (which is then re-made, never trusted).

A process writing a run directory holds its lock (`RunDir.lock()`): an advisory `flock` on
`.lock`, whose content names the holder (pid, host, command). A second process is refused with
that name; a lock file left by a process that died (the kernel drops its `flock`) is taken over
with a note, so a killed run never needs manual cleanup before `--resume`.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import hashlib
import json
import os
import shutil
import socket
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from skilltree.errors import ArtifactError
from skilltree.io import atomic_path, read_json, write_json

LOCK_NAME = ".lock"
"""The lock file of a run directory (empty while no process holds it)."""


class RunLockedError(ArtifactError):
    """Another live process holds the run directory's lock."""


_HELD: dict[Path, list[int]] = {}
"""Locks this process holds: resolved run directory -> [pid, fd, depth]. The pid tells a forked
child (which inherits the dict but not the right to write) from its parent."""


def _holder_text(fd: int) -> dict[str, Any] | None:
    """The holder recorded in an open lock file, or None when it is empty or unreadable."""
    try:
        raw = os.pread(fd, 4096, 0)
        info = json.loads(raw.decode()) if raw.strip() else None
    except (OSError, ValueError):
        return None
    return info if isinstance(info, dict) else None


def _describe(info: Mapping[str, Any] | None) -> str:
    if not info:
        return "another process (no holder recorded)"
    since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(info.get("time", 0))))
    return (f"pid {info.get('pid')} on {info.get('host')} (`{info.get('command')}`, "
            f"since {since})")


def _alive(pid: int) -> bool:
    """Whether `pid` names a running (not zombie) process on this host."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    with contextlib.suppress(OSError):
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[0] != "Z"
    return True


class RunDir:
    """Paths and stage bookkeeping for one run directory."""

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        self.checkpoints = self.path / "checkpoints"
        self.figures = self.path / "figures"

    def create(self) -> RunDir:
        """Make the directory tree; refuse (`RunLockedError`) if another process holds its lock."""
        for p in (self.path, self.checkpoints, self.figures):
            p.mkdir(parents=True, exist_ok=True)
        self.check_unlocked()
        return self

    # -- the lock -------------------------------------------------------------------------------
    @property
    def lock_path(self) -> Path:
        return self.path / LOCK_NAME

    def _held_here(self) -> list[int] | None:
        held = _HELD.get(self.path.resolve())
        return held if held is not None and held[0] == os.getpid() else None

    def check_unlocked(self) -> None:
        """Raise `RunLockedError` if a process other than this one holds the lock."""
        if self._held_here() is not None or not self.lock_path.exists():
            return
        try:
            fd = os.open(self.lock_path, os.O_RDONLY)
        except FileNotFoundError:
            return
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise self._locked_error(fd) from None
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def _locked_error(self, fd: int) -> RunLockedError:
        return RunLockedError(
            f"{self.path}: in use by {_describe(_holder_text(fd))}; wait for it to finish or "
            "stop it, then rerun (with --resume to continue its work)")

    @contextlib.contextmanager
    def lock(self, command: str | None = None) -> Iterator[RunDir]:
        """Hold the run directory's lock for the block (re-entrant within one process).

        Raises `RunLockedError` naming the holder's pid, host and command if another process
        holds it. A lock file that still names a holder whose `flock` is gone (the process
        died) is taken over, with a note on stderr."""
        held = self._held_here()
        if held is not None:
            held[2] += 1
            try:
                yield self
            finally:
                held[2] -= 1
            return
        self.path.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            error = self._locked_error(fd)
            os.close(fd)
            raise error from None
        previous = _holder_text(fd)
        if previous is not None:
            same_host = previous.get("host") == socket.gethostname()
            state = ("is no longer running" if same_host and not _alive(int(previous.get("pid", 0)))
                     else "no longer holds it")
            print(f"note: {self.path}: taking over the lock left by {_describe(previous)}, "
                  f"which {state}", file=sys.stderr)
        me = {"pid": os.getpid(), "host": socket.gethostname(),
              "command": command or " ".join(["skilltree", *sys.argv[1:]]), "time": time.time()}
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(me) + "\n").encode(), 0)
        key = self.path.resolve()
        _HELD[key] = [os.getpid(), fd, 1]
        try:
            yield self
        finally:
            del _HELD[key]
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)  # empty = released cleanly; the file itself stays
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)

    def file(self, name: str) -> Path:
        return self.path / name

    def copy_from(self, source: RunDir, files: Sequence[str]) -> None:
        """Copy each of `files` (paths inside a run directory) from `source` into this one,
        each atomically, so a finished stage can be reused rather than recomputed."""
        for name in files:
            with atomic_path(self.file(name)) as tmp:
                shutil.copyfile(source.file(name), tmp)

    # -- stage completion markers -------------------------------------------------------------
    def done_marker(self, stage: str) -> Path:
        return self.path / f"{stage}.done.json"

    def mark_done(self, stage: str, config_fingerprint: str,
                  artifacts: Sequence[str | os.PathLike[str]] = (), **extra: Any) -> None:
        """Record `stage` as finished, with the size and SHA-256 of each of its `artifacts`
        (paths inside the run directory: as `file()` gives them, or relative to it), so a
        damaged one is later noticed (`damaged`)."""
        sums = {}
        root = self.path.resolve()
        for a in artifacts:
            path = Path(a)
            if not (path.is_absolute() or path.is_relative_to(self.path)):
                path = self.path / path  # a name inside the run directory
            path = path.resolve()
            sums[path.relative_to(root).as_posix()] = _file_sum(path)
        write_json(
            self.done_marker(stage),
            {"stage": stage, "fingerprint": config_fingerprint, "time": time.time(),
             **({"artifacts": sums} if sums else {}), **extra},
        )

    def damaged(self, stage: str) -> list[str]:
        """The recorded final artifacts of `stage` that are missing or changed since it
        finished, as `path (why)`; empty when all read back as written (or none is recorded)."""
        info = self._marker(stage)
        out = []
        for rel, want in ((info or {}).get("artifacts") or {}).items():
            path = self.path / rel
            if not path.exists():
                out.append(f"{path} (missing)")
                continue
            got = _file_sum(path)
            if got["bytes"] != want.get("bytes"):
                out.append(f"{path} ({got['bytes']} bytes, {want.get('bytes')} when written)")
            elif got["sha256"] != want.get("sha256"):
                out.append(f"{path} (content differs from when it was written)")
        return out

    def _marker(self, stage: str) -> dict[str, Any] | None:
        """The done marker's content, or None if it is absent or unreadable."""
        marker = self.done_marker(stage)
        if not marker.exists():
            return None
        try:
            info = read_json(marker)
        except ArtifactError:
            return None
        return info if isinstance(info, dict) else None

    def is_done(self, stage: str, config_fingerprint: str) -> bool:
        """True if `stage` finished here under the same configuration fingerprint and its
        recorded artifacts read back as written (a damaged one means: run the stage again)."""
        info = self._marker(stage)
        if info is None or info.get("fingerprint") != config_fingerprint:
            return False
        return not self.damaged(stage)

    def require_done(self, stage: str, config_fingerprint: str, needed_by: str) -> dict[str, Any]:
        """Return the marker of a finished upstream stage, or raise a one-line `ArtifactError`."""
        marker = self.done_marker(stage)
        if not marker.exists():
            raise ArtifactError(
                f"{self.path}: `{needed_by}` needs the output of `{stage}`, which has not finished "
                f"in this run directory; run `skilltree {stage}` first (or `skilltree run`)"
            )
        info = read_json(marker)
        if info.get("fingerprint") != config_fingerprint:
            raise ArtifactError(
                f"{marker}: the `{stage}` artifact was produced under a different configuration "
                f"(fingerprint {info.get('fingerprint')} != {config_fingerprint}); rerun `{stage}` "
                f"or use another --run-name"
            )
        damaged = self.damaged(stage)
        if damaged:
            raise ArtifactError(
                f"{damaged[0]}: `{stage}`'s artifact is damaged; rerun `skilltree {stage}` "
                f"(or `skilltree run`) to make it again")
        return info


FIND_DEPTH = 6
"""How many directory levels below a runs root `find_finished` looks (a search trial's cell
is `<sweep>/trial<i>/<env>/<cell>/`, four levels down)."""


def find_finished(root: str | os.PathLike[str], stage: str, config_fingerprint: str,
                  files: Sequence[str], exclude: str | os.PathLike[str] | None = None,
                  ) -> RunDir | None:
    """The first run directory under `root` (in sorted path order, up to `FIND_DEPTH` levels
    down) where `stage` finished under `config_fingerprint`, intact, with every one of `files`
    (paths inside it); `exclude` is skipped. Lets a stage that does not depend on the task be
    copied rather than recomputed."""
    root, own = Path(root), Path(exclude).resolve() if exclude is not None else None
    for depth in range(1, FIND_DEPTH + 1):
        for marker in sorted(root.glob("/".join(["*"] * depth) + f"/{stage}.done.json")):
            candidate = RunDir(marker.parent)
            if (candidate.path.resolve() != own
                    and candidate.is_done(stage, config_fingerprint)
                    and all(candidate.file(f).exists() for f in files)):
                return candidate
    return None


def _file_sum(path: Path) -> dict[str, Any]:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return {"bytes": path.stat().st_size, "sha256": digest.hexdigest()}


class MetricsLogger:
    """Scalars to `metrics.csv` (long format) and TensorBoard, with truncation for exact resume."""

    FIELDS = ("stage", "step", "name", "value", "wall_time")

    def __init__(self, run_dir: RunDir, stage: str, tensorboard: bool = True):
        self.run_dir = run_dir
        self.stage = stage
        self.csv_path = run_dir.file("metrics.csv")
        self._writer = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(log_dir=str(run_dir.file("tb") / stage))
        new = not self.csv_path.exists()
        self._fh = self.csv_path.open("a", newline="")
        self._csv = csv.writer(self._fh)
        if new:
            self._csv.writerow(self.FIELDS)

    def log(self, step: int, scalars: Mapping[str, float], prefix: str = "") -> None:
        now = time.time()
        for name, value in scalars.items():
            key = f"{prefix}{name}"
            value = float(value)
            self._csv.writerow((self.stage, int(step), key, repr(value), f"{now:.3f}"))
            if self._writer is not None:
                self._writer.add_scalar(f"{self.stage}/{key}", value, int(step))
        self._fh.flush()

    def truncate_after(self, step: int) -> None:
        """Drop this stage's rows logged after `step` (they came after the checkpoint resumed)."""
        self._fh.close()
        rows = read_metrics(self.csv_path)
        kept = [r for r in rows if not (r["stage"] == self.stage and int(r["step"]) > step)]
        tmp = self.csv_path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=self.FIELDS)
            w.writeheader()
            w.writerows(kept)
        os.replace(tmp, self.csv_path)
        self._fh = self.csv_path.open("a", newline="")
        self._csv = csv.writer(self._fh)

    def close(self) -> None:
        self._fh.close()
        if self._writer is not None:
            self._writer.close()

    def __enter__(self) -> MetricsLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_metrics(path: str | os.PathLike[str]) -> list[dict[str, str]]:
    """Rows of a `metrics.csv` file as dicts."""
    path = Path(path)
    if not path.exists():
        raise ArtifactError(f"{path}: file not found")
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def metric_series(
    path: str | os.PathLike[str], stage: str, name: str
) -> tuple[list[int], list[float]]:
    """(steps, values) of one scalar of one stage."""
    steps, values = [], []
    for row in read_metrics(path):
        if row["stage"] == stage and row["name"] == name:
            steps.append(int(row["step"]))
            values.append(float(row["value"]))
    return steps, values
