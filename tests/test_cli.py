"""CLI smoke tests: every command's --help, `collect`, and one-line errors with non-zero exit."""

import subprocess
import sys

import h5py
import numpy as np
import pytest

from skilltree.cli import COMMANDS, STANDALONE, main
from skilltree.data.minari_read import load_dataset


def test_top_level_help_lists_commands(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in COMMANDS:
        assert name in out


@pytest.mark.parametrize("command", [c for c in COMMANDS if c not in STANDALONE])
def test_every_command_has_real_help(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert f"skilltree {command}" in out
    assert "--train.delta" in out and "Target divergence" in out  # field docstrings shown
    assert "--env" in out and "--resume" in out


def test_sweep_help_shows_its_own_options(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["sweep", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "skilltree sweep" in out and "--seeds" in out and "--backend" in out


def test_unknown_command_fails(capsys):
    assert main(["fly"]) == 2
    assert "unknown command" in capsys.readouterr().err


def test_collect_writes_a_labelled_minari_dataset(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    args = ["collect", "--env", "minikitchen", "--episodes", "6", "--no-progress",
            "--runs-root", str(tmp_path / "runs")]
    assert main(args) == 0
    ds = load_dataset("minikitchen/play-6ep-s0-v0", root=tmp_path / "datasets")
    assert len(ds.episodes) == 6
    assert ds.feature_names[0] == "gripper_x"
    assert all(ep.subtasks is not None and (ep.subtasks >= 0).any() for ep in ds.episodes)
    run = tmp_path / "runs" / "minikitchen-mkbl-seed0"
    assert (run / "config.json").exists() and (run / "dataset.json").exists()
    # A second collect finds the complete dataset and does not rewrite it.
    mtime = (ds.path / "data" / "main_data.hdf5").stat().st_mtime_ns
    assert main(args) == 0
    assert (ds.path / "data" / "main_data.hdf5").stat().st_mtime_ns == mtime


def test_collect_names_a_noise_apart_and_never_reuses_other_settings(tmp_path, monkeypatch,
                                                                     capsys):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    base = ["collect", "--env", "minikitchen", "--episodes", "2", "--no-progress",
            "--runs-root", str(tmp_path / "runs")]
    assert main([*base, "--collect.noise", "0.1"]) == 0
    noisy = load_dataset("minikitchen/play-2ep-s0-n0p1-v0", root=tmp_path / "datasets")
    assert noisy.metadata["skilltree"]["extra"]["noise"] == 0.1
    # An explicit id written with noise 0.1 is refused for noise 0.2, before any work.
    capsys.readouterr()
    other = [*base, "--collect.noise", "0.2", "--collect.dataset-id", noisy.dataset_id,
             "--run-name", "other"]
    assert main(other) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(noisy.path) in err
    assert "generated with noise=0.1, not collect.noise=0.2" in err


def test_bad_dataset_gives_one_line_error_and_exit_1(tmp_path, monkeypatch):
    root = tmp_path / "datasets"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    assert main(["collect", "--episodes", "3", "--no-progress",
                 "--runs-root", str(tmp_path / "runs")]) == 0
    hdf5 = root / "minikitchen" / "play-3ep-s0-v0" / "data" / "main_data.hdf5"
    with h5py.File(hdf5, "r+") as f:
        obs = f["episode_1/observations"]
        bad = obs[...]
        bad[4, 2] = np.nan
        obs[...] = bad
    proc = subprocess.run(
        [sys.executable, "-m", "skilltree.cli", "pretrain", "--dataset", str(hdf5),
         "--runs-root", str(tmp_path / "runs"), "--no-progress"],
        capture_output=True, text=True, env={**__import__("os").environ},
    )
    assert proc.returncode == 1
    lines = [line for line in proc.stderr.strip().splitlines() if line]
    assert len(lines) == 1, proc.stderr
    assert "main_data.hdf5" in lines[0] and "episode 1" in lines[0]
    assert "observations" in lines[0] and "NaN" in lines[0]
    assert "Traceback" not in proc.stderr
