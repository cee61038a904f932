"""Run-directory bookkeeping and atomic, pickle-free artifact I/O."""

import os
import stat
from pathlib import Path

import numpy as np
import pytest
import torch

from skilltree.errors import ArtifactError
from skilltree.fingerprint import fingerprint
from skilltree.io import atomic_dir, atomic_path, read_json, write_json
from skilltree.runs import MetricsLogger, RunDir, find_finished, metric_series, read_metrics
from skilltree.tensorfiles import load_tensors, save_tensors


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "a.json"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


def test_atomic_path_replaces_and_is_readable_by_others(tmp_path):
    target = tmp_path / "a.json"
    write_json(target, {"x": 1})
    write_json(target, {"x": np.float32(2.5), "arr": np.arange(3)})
    assert read_json(target) == {"x": 2.5, "arr": [0, 1, 2]}
    assert stat.S_IMODE(os.stat(target).st_mode) & 0o044  # not the 0600 of mkstemp


def test_atomic_dir_keeps_old_version_until_done(tmp_path):
    target = tmp_path / "ds"
    with atomic_dir(target) as tmp:
        (tmp / "f").write_text("v1")
    with pytest.raises(RuntimeError), atomic_dir(target) as tmp:
        (tmp / "f").write_text("v2")
        raise RuntimeError
    assert (target / "f").read_text() == "v1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_tensors_round_trip_and_corrupt_file(tmp_path):
    t = {"a": torch.randn(3, 4), "b": torch.arange(5)}
    save_tensors(tmp_path / "t.safetensors", t)
    back = load_tensors(tmp_path / "t.safetensors")
    assert all(torch.equal(t[k], back[k]) for k in t)
    (tmp_path / "bad.safetensors").write_bytes(b"\x00garbage")
    with pytest.raises(ArtifactError, match="bad.safetensors"):
        load_tensors(tmp_path / "bad.safetensors")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ArtifactError, match="bad.json: not valid JSON"):
        read_json(tmp_path / "bad.json")


def test_done_markers_tie_stages_to_configs(tmp_path):
    rd = RunDir(tmp_path / "run").create()
    fp_a, fp_b = fingerprint({"lr": 1}), fingerprint({"lr": 2})
    assert fp_a != fp_b
    with pytest.raises(ArtifactError, match="has not finished"):
        rd.require_done("pretrain", fp_a, needed_by="train")
    rd.mark_done("pretrain", fp_a)
    assert rd.is_done("pretrain", fp_a) and not rd.is_done("pretrain", fp_b)
    rd.require_done("pretrain", fp_a, needed_by="train")
    with pytest.raises(ArtifactError, match="different configuration"):
        rd.require_done("pretrain", fp_b, needed_by="train")


def test_metrics_logger_truncates_rows_after_resume_point(tmp_path):
    rd = RunDir(tmp_path / "run").create()
    with MetricsLogger(rd, "train", tensorboard=False) as log:
        for step in range(5):
            log.log(step, {"loss": float(step)})
    with MetricsLogger(rd, "pretrain", tensorboard=False) as log:
        log.log(9, {"loss": 9.0})
    with MetricsLogger(rd, "train", tensorboard=False) as log:
        log.truncate_after(2)
        log.log(3, {"loss": 30.0})
    steps, values = metric_series(rd.file("metrics.csv"), "train", "loss")
    assert steps == [0, 1, 2, 3] and values == [0.0, 1.0, 2.0, 30.0]
    assert [r["stage"] for r in read_metrics(rd.file("metrics.csv"))].count("pretrain") == 1


def test_artifacts_of_a_run_directory_given_relative_to_the_cwd(tmp_path, monkeypatch) -> None:
    """`skilltree run` with the default runs_root: the run directory is a relative path, and so
    is every `run_dir.file(...)` artifact; the marker still finds and checks them."""
    monkeypatch.chdir(tmp_path)
    run_dir = RunDir(Path("runs") / "r").create()
    write_json(run_dir.file("dataset.json"), {"id": 1})
    run_dir.mark_done("collect", "fp", artifacts=[run_dir.file("dataset.json"), "dataset.json"])
    assert run_dir.is_done("collect", "fp") and run_dir.damaged("collect") == []
    marker = read_json(run_dir.done_marker("collect"))
    assert list(marker["artifacts"]) == ["dataset.json"]
    run_dir.file("dataset.json").write_text("{}")
    assert run_dir.damaged("collect") == [f"{run_dir.file('dataset.json')} (2 bytes, 14 when "
                                          "written)"]


def test_find_finished_reaches_a_search_trials_cells_and_skips_stale_ones(tmp_path) -> None:
    # <sweep>/trial<i>/<env>/<cell>/ is four levels below the runs root
    def finished(rel: str, fp: str, with_file: bool = True) -> RunDir:
        run = RunDir(tmp_path / rel).create()
        if with_file:
            (run.checkpoints / "model.json").write_text("{}")
        run.mark_done("pretrain", fp, artifacts=["checkpoints/model.json"] if with_file else ())
        return run

    own = finished("search/trial1/env/seed0", "other")
    finished("search/trial0/env/seed0-stale", "old")
    finished("search/trial0/env/seed0-empty", "fp", with_file=False)
    source = finished("search/trial0/env/seed0", "fp")
    files = ["checkpoints/model.json"]
    found = find_finished(tmp_path, "pretrain", "fp", files, exclude=own.path)
    assert found is not None and found.path == source.path
    (source.checkpoints / "model.json").write_text('{"changed": 1}')  # damaged since: not trusted
    assert find_finished(tmp_path, "pretrain", "fp", files) is None
    assert find_finished(tmp_path, "pretrain", "other", files, exclude=own.path) is None
