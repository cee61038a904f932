"""The checkpoint layer: exact round trip of modules, optimisers and RNGs; a corrupt newest
checkpoint skipped for the previous one; keep-two pruning; interrupted writes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

import skilltree.checkpoint as ck
from skilltree.checkpoint import Checkpoint, CheckpointStore, CheckpointWarning
from skilltree.errors import ArtifactError


def _net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(nn.Linear(3, 4), nn.BatchNorm1d(4), nn.Linear(4, 2))


def _opt(net: nn.Module) -> torch.optim.Optimizer:
    params = list(net.parameters())
    return torch.optim.Adam([{"params": params[:2], "lr": 1e-2, "name": "first"},
                             {"params": params[2:], "lr": 3e-3, "name": "rest"}],
                            betas=(0.8, 0.95))


def _train(net: nn.Module, opt: torch.optim.Optimizer, gen: torch.Generator, n: int) -> None:
    for _ in range(n):
        loss = net(torch.randn(8, 3, generator=gen)).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()


def _save(store: CheckpointStore, step: int) -> None:
    ckpt = Checkpoint(step=step, meta={"step_seen": step})
    ckpt.put_tensors("x", {"v": torch.full((3,), float(step))})
    ckpt.put_arrays("a", {"v": np.full(2, step, dtype=np.int64)})
    store.save(ckpt)


def test_round_trip_continues_bitwise(tmp_path) -> None:
    net, gen, np_rng = _net(), torch.Generator().manual_seed(1), np.random.default_rng(2)
    opt = _opt(net)
    _train(net, opt, gen, 3)
    np_rng.random(5)
    torch.manual_seed(7)
    torch.rand(2)
    ckpt = Checkpoint(step=3, meta={"note": "any JSON", "nested": {"k": [1, 2]}})
    ckpt.put_module("net", net)
    ckpt.put_optimizer("adam", opt)
    ckpt.put_generator("data", gen)
    ckpt.put_generator("np", np_rng)
    ckpt.put_torch_rng()
    ckpt.put_tensors("extra", {"mask": torch.tensor([True, False])})
    ckpt.put_arrays("replay", {"obs": np.arange(6, dtype=np.float32).reshape(3, 2),
                               "done": np.array([True, False, True])})
    store = CheckpointStore(tmp_path / "ck")
    store.save(ckpt)

    torch.manual_seed(99)  # scramble the global RNG; the checkpoint must bring it back
    net2 = _net()
    net2[0].weight.data.zero_()
    opt2 = _opt(net2)
    gen2 = torch.Generator().manual_seed(123)
    back = store.load()
    assert back.step == 3 and back.meta == ckpt.meta and back.path == store.path(3)
    back.restore_module("net", net2)
    back.restore_optimizer("adam", opt2)
    back.restore_generator("data", gen2)
    np_rng2 = back.numpy_generator("np")
    assert torch.equal(back.get_tensors("extra")["mask"], torch.tensor([True, False]))
    arrays = back.get_arrays("replay")
    assert arrays["done"].dtype == np.bool_ and arrays["obs"][2, 1] == 5.0
    back.restore_torch_rng()
    draw2 = torch.rand(3)
    ckpt.restore_torch_rng()
    assert torch.equal(torch.rand(3), draw2)

    assert [g["name"] for g in opt2.param_groups] == ["first", "rest"]
    assert opt2.param_groups[0]["betas"] == (0.8, 0.95)
    _train(net, opt, gen, 2)
    _train(net2, opt2, gen2, 2)
    for (name, a), b in zip(net.state_dict().items(), net2.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    assert np.array_equal(np_rng.random(4), np_rng2.random(4))


def test_restoring_into_another_architecture_is_a_one_line_error(tmp_path) -> None:
    ckpt = Checkpoint(step=1)
    ckpt.put_module("net", _net())
    store = CheckpointStore(tmp_path)
    store.save(ckpt)
    with pytest.raises(ArtifactError, match=r"tensors.safetensors: module 'net' does not match"):
        store.load().restore_module("net", nn.Linear(3, 2))
    with pytest.raises(ArtifactError, match="no optimiser 'adam'"):
        store.load().restore_optimizer("adam", _opt(_net()))


@pytest.mark.parametrize("damage", ["truncated tensors", "bad json", "missing arrays",
                                    "incomplete json"])
def test_corrupt_newest_is_skipped_for_the_previous(tmp_path, damage) -> None:
    store = CheckpointStore(tmp_path)
    _save(store, 10)
    _save(store, 20)
    newest = store.path(20)
    if damage == "truncated tensors":
        bad = newest / ck.TENSORS_FILE
        bad.write_bytes(bad.read_bytes()[:-7])
    elif damage == "bad json":
        bad = newest / ck.META_FILE
        bad.write_text(bad.read_text()[:30])
    elif damage == "missing arrays":
        bad = newest / ck.ARRAYS_FILE
        bad.unlink()
    else:
        bad = newest / ck.META_FILE
        bad.write_text('{"format": "skilltree.checkpoint"}')
    with pytest.warns(CheckpointWarning, match=str(bad)) as record:
        back = store.load()
    assert "step_00000010" in str(record[0].message)
    assert back.step == 10 and back.meta["step_seen"] == 10
    assert back.get_arrays("a")["v"].tolist() == [10, 10]

    (store.path(10) / ck.TENSORS_FILE).write_bytes(b"garbage")
    with pytest.warns(CheckpointWarning), pytest.raises(ArtifactError) as err:
        store.load()
    message = str(err.value)
    assert "\n" not in message and "no readable checkpoint" in message
    assert str(store.path(10) / ck.TENSORS_FILE) in message


def test_keeps_the_last_two_and_drops_an_abandoned_future(tmp_path) -> None:
    store = CheckpointStore(tmp_path)
    assert store.load() is None and store.steps() == []
    for step in (5, 10, 15, 20):
        _save(store, step)
    assert store.steps() == [15, 20]
    _save(store, 16)  # resumed from 15 after 20 was lost: 20 belongs to the abandoned run
    assert store.steps() == [15, 16]
    assert CheckpointStore(tmp_path / "one", keep=1).steps() == []
    one = CheckpointStore(tmp_path / "one", keep=1)
    _save(one, 1)
    _save(one, 2)
    assert one.steps() == [2]
    store.clear()
    assert store.steps() == [] and store.load() is None


def test_interrupted_write_leaves_the_previous_checkpoint_intact(tmp_path, monkeypatch) -> None:
    store = CheckpointStore(tmp_path)
    _save(store, 10)
    before = {p.name: p.read_bytes() for p in store.path(10).iterdir()}
    real = ck.save_tensors
    calls = []

    def failing(path, tensors, metadata=None):  # the second file hits a full disk
        calls.append(path)
        if len(calls) == 2:
            path.write_bytes(b"partial")
            raise OSError(28, "No space left on device", str(path))
        return real(path, tensors, metadata)

    monkeypatch.setattr(ck, "save_tensors", failing)
    with pytest.raises(OSError, match="No space left"):
        _save(store, 20)
    monkeypatch.setattr(ck, "save_tensors", real)
    assert store.steps() == [10]
    assert {p.name: p.read_bytes() for p in store.path(10).iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["step_00000010"]  # no temporary left

    # A write killed outright leaves its hidden temporary: ignored, then cleaned up.
    killed = tmp_path / ".step_00000020.abc.tmp"
    killed.mkdir()
    (killed / ck.TENSORS_FILE).write_bytes(b"half")
    assert store.load().step == 10
    _save(store, 20)
    assert not killed.exists() and store.steps() == [10, 20]


def test_part_names_must_be_dot_free() -> None:
    with pytest.raises(ValueError, match="dot-free"):
        Checkpoint(step=0).put_tensors("a.b", {})
