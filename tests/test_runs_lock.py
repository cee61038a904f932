"""The run-directory lock and the done markers' artifact checksums."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from skilltree.cli import main
from skilltree.errors import ArtifactError
from skilltree.runs import RunDir, RunLockedError

HOLDER = """
import sys, time
from skilltree.runs import RunDir
with RunDir(sys.argv[1]).lock("holder test"):
    print("held", flush=True)
    time.sleep(600)
"""


@pytest.fixture
def holder(tmp_path: Path):
    """A separate process holding the lock of `tmp_path / "runs" / "x"`."""
    run = tmp_path / "runs" / "x"
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(run)], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        yield proc, run
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def test_a_second_process_is_refused_naming_the_holder(holder, capsys):
    proc, run = holder
    with pytest.raises(RunLockedError, match=rf"in use by pid {proc.pid} on .*holder test"):
        with RunDir(run).lock():
            pass
    with pytest.raises(RunLockedError, match=f"pid {proc.pid}"):
        RunDir(run).create()
    # the CLI: one line, exit 1, before any work
    assert main(["evaluate", "--runs-root", str(run.parent), "--run-name", "x"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"in use by pid {proc.pid}" in err[0]
    assert not (run / "config.json").exists()


def test_a_lock_left_by_a_killed_process_is_taken_over(holder, capsys):
    proc, run = holder
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert json.loads((run / ".lock").read_text())["pid"] == proc.pid  # left behind
    with RunDir(run).lock("taker"):
        note = capsys.readouterr().err
        assert f"taking over the lock left by pid {proc.pid}" in note
        assert "is no longer running" in note
        assert json.loads((run / ".lock").read_text())["pid"] == os.getpid()
    assert (run / ".lock").read_text() == ""  # released cleanly: nothing to take over


def test_the_lock_is_reentrant_within_a_process_and_released_at_the_end(tmp_path):
    rd = RunDir(tmp_path / "r")
    with rd.lock():
        with rd.lock():
            rd.create()  # the holder may create and write
        assert json.loads(rd.lock_path.read_text())["pid"] == os.getpid()
    assert rd.lock_path.read_text() == ""
    child = subprocess.run([sys.executable, "-c", HOLDER.replace("time.sleep(600)", ""),
                            str(rd.path)], capture_output=True, text=True)
    assert child.returncode == 0 and "taking over" not in child.stderr


def test_a_damaged_artifact_makes_its_stage_not_done(tmp_path):
    rd = RunDir(tmp_path / "r").create()
    model = rd.checkpoints / "model.safetensors"
    model.write_bytes(b"x" * 100)
    rd.file("report.json").write_text("{}")
    rd.mark_done("pretrain", "fp", artifacts=[model, "report.json"])
    assert rd.is_done("pretrain", "fp") and rd.damaged("pretrain") == []
    rd.require_done("pretrain", "fp", needed_by="train")

    model.write_bytes(b"x" * 99 + b"y")  # same size, other content
    assert not rd.is_done("pretrain", "fp")
    assert rd.damaged("pretrain") == [f"{model} (content differs from when it was written)"]
    with pytest.raises(ArtifactError, match=r"model.safetensors .*`pretrain`'s artifact is "
                                            r"damaged; rerun `skilltree pretrain`"):
        rd.require_done("pretrain", "fp", needed_by="train")
    model.write_bytes(b"x" * 50)  # truncated
    assert rd.damaged("pretrain") == [f"{model} (50 bytes, 100 when written)"]
    model.unlink()
    assert rd.damaged("pretrain") == [f"{model} (missing)"]
    rd.done_marker("pretrain").write_text('{"stage": "pre')  # a torn marker: not done
    assert not rd.is_done("pretrain", "fp")


def test_a_sweep_cell_held_by_another_process_fails_without_touching_its_folder(holder):
    from skilltree.config import build_config
    from skilltree.sweep.plan import FAILED_MARKER, Cell
    from skilltree.sweep.worker import execute_cell

    proc, run = holder
    cfg = build_config("minikitchen")
    cfg = replace(cfg, runs_root=run.parent, run_name=run.name)
    ran = []
    cell = Cell("minikitchen-mkbl", "skilltree", 0, cfg, ran.append, "fp")
    assert cell.run_dir == run
    def files() -> list[str]:
        return sorted(str(p.relative_to(run)) for p in run.rglob("*") if p.is_file())

    before = files()
    outcome = execute_cell(cell)
    assert outcome.status == "failed" and not ran
    assert outcome.error.startswith("RunLockedError") and f"pid {proc.pid}" in outcome.error
    assert files() == before  # no marker written into the holder's folder
    assert not (run / FAILED_MARKER).exists()


def test_a_sweep_cell_another_process_finished_since_planning_is_skipped_as_it_left_it(tmp_path):
    """Two sweeps planned the same cell; the first finished it: the second reports it already
    finished and rewrites nothing (its marker keeps the first run's seconds and commit)."""
    from skilltree.config import build_config
    from skilltree.sweep.plan import DONE_STAGE, Cell
    from skilltree.sweep.worker import execute_cell

    cfg = replace(build_config("minikitchen"), runs_root=tmp_path, run_name="cell")
    ran: list = []

    def run(c):
        ran.append(c)
        (c.run_dir_path / "results.json").write_text("{}")

    cell = Cell("minikitchen-mkbl", "skilltree", 0, cfg, run, "fp")
    first = execute_cell(cell)
    assert first.status == "done" and len(ran) == 1
    marker = cell.run_dir / f"{DONE_STAGE}.done.json"
    written = json.loads(marker.read_text()) | {"seconds": 1234.5, "commit": "a" * 40}
    marker.write_text(json.dumps(written))  # as the first process left it after a long run
    again = execute_cell(cell)
    assert again.status == "skipped" and again.seconds == 1234.5 and len(ran) == 1
    assert json.loads(marker.read_text()) == written
    other = replace(cell, fingerprint="another configuration")
    assert execute_cell(other).status == "done" and len(ran) == 2  # not the same cell: run
