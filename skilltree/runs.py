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
configuration it ran with, so a later stage (or `skilltree run`) can tell a finished artifact from
a stale one produced under another configuration.
"""

from __future__ import annotations

import csv
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from skilltree.errors import ArtifactError
from skilltree.io import read_json, write_json


class RunDir:
    """Paths and stage bookkeeping for one run directory."""

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        self.checkpoints = self.path / "checkpoints"
        self.figures = self.path / "figures"

    def create(self) -> RunDir:
        for p in (self.path, self.checkpoints, self.figures):
            p.mkdir(parents=True, exist_ok=True)
        return self

    def file(self, name: str) -> Path:
        return self.path / name

    # -- stage completion markers -------------------------------------------------------------
    def done_marker(self, stage: str) -> Path:
        return self.path / f"{stage}.done.json"

    def mark_done(self, stage: str, config_fingerprint: str, **extra: Any) -> None:
        write_json(
            self.done_marker(stage),
            {"stage": stage, "fingerprint": config_fingerprint, "time": time.time(), **extra},
        )

    def is_done(self, stage: str, config_fingerprint: str) -> bool:
        """True if `stage` finished here under the same configuration fingerprint."""
        marker = self.done_marker(stage)
        if not marker.exists():
            return False
        return read_json(marker).get("fingerprint") == config_fingerprint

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
        return info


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
