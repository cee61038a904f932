"""Failed artifact writes: the previous file stays byte-identical and the error names the file."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import numpy as np
import pytest

from skilltree import io, tensorfiles
from skilltree.errors import ArtifactError
from skilltree.io import WriteError, atomic_dir, write_json, write_text
from skilltree.tensorfiles import save_tensors


def _disk_full(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def _old(tmp_path: Path) -> tuple[Path, bytes]:
    path = tmp_path / "results.json"
    write_json(path, {"acs": 3.5})
    return path, path.read_bytes()


def _no_temporaries(folder: Path) -> bool:
    return not [p for p in folder.iterdir() if p.name.endswith(".tmp")]


def test_a_writer_that_raises_leaves_the_old_file(tmp_path, monkeypatch):
    path, before = _old(tmp_path)
    monkeypatch.setattr(Path, "write_text", _disk_full)
    with pytest.raises(WriteError) as exc:
        write_json(path, {"acs": 0.0})
    assert str(exc.value) == (f"{path}: cannot write it (No space left on device); the "
                              "previous version, if any, is unchanged")
    assert isinstance(exc.value, ArtifactError) and isinstance(exc.value, OSError)
    assert path.read_bytes() == before and _no_temporaries(tmp_path)
    with pytest.raises(WriteError, match="results.md: cannot write it"):
        write_text(tmp_path / "results.md", "x")


def test_a_failed_safetensors_write_leaves_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "model.safetensors"
    save_tensors(path, {"w": np.ones(3, np.float32)})
    before = path.read_bytes()
    monkeypatch.setattr(tensorfiles, "_np_save_file", _disk_full)
    with pytest.raises(WriteError, match="model.safetensors: cannot write it"):
        save_tensors(path, {"w": np.zeros(3, np.float32)})
    assert path.read_bytes() == before and _no_temporaries(tmp_path)


def test_a_failed_rename_leaves_the_old_file(tmp_path, monkeypatch):
    path, before = _old(tmp_path)
    monkeypatch.setattr(os, "replace", _disk_full)
    with pytest.raises(WriteError, match="results.json: cannot write it"):
        write_json(path, {"acs": 0.0})
    assert path.read_bytes() == before and _no_temporaries(tmp_path)


def test_a_directory_without_write_permission(tmp_path, monkeypatch):
    path, before = _old(tmp_path)
    denied = PermissionError(errno.EACCES, "Permission denied")
    monkeypatch.setattr(io.tempfile, "mkstemp", lambda *a, **k: (_ for _ in ()).throw(denied))
    with pytest.raises(WriteError, match="results.json: cannot write it \\(Permission denied\\)"):
        write_json(path, {"acs": 0.0})
    assert path.read_bytes() == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_a_read_only_directory(tmp_path):
    path, before = _old(tmp_path)
    tmp_path.chmod(0o555)
    try:
        with pytest.raises(WriteError, match="results.json: cannot write it"):
            write_json(path, {"acs": 0.0})
    finally:
        tmp_path.chmod(0o755)
    assert path.read_bytes() == before


def test_a_failed_dataset_move_keeps_the_old_dataset(tmp_path, monkeypatch):
    final = tmp_path / "play-v0"
    with atomic_dir(final) as tmp:
        (tmp / "data").write_text("old")
    real_replace = os.replace
    calls = []

    def fail_second(src, dst):
        calls.append(dst)
        if len(calls) == 2:  # the new dataset onto the final name
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", fail_second)
    with pytest.raises(WriteError, match="play-v0: cannot write it"):
        with atomic_dir(final) as tmp:
            (tmp / "data").write_text("new")
    assert (final / "data").read_text() == "old"
