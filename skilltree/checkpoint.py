"""The one checkpoint layer: everything a resumed loop needs, written atomically, the last two kept.

A `Checkpoint` is a bag of named parts filled with ``put_*`` and read back with ``restore_*`` /
``get_*``: module state dicts, optimisers (tensors in safetensors, the rest JSON, one flattening
scheme), RNG states (NumPy Generators as JSON, torch Generators and the global torch RNG as
tensors), extra torch tensors, NumPy arrays (replay contents, env state) and JSON metadata
(step, fingerprints). A `CheckpointStore` writes each checkpoint as one directory::

    <root>/step_00000020/   checkpoint.json      format, step, optimiser JSON, NumPy RNGs, meta
                            tensors.safetensors  module.<m>.<key>, optim.<o>.<pid>.<key>,
                                                 rng.<g>, tensor.<t>.<key>
                            arrays.safetensors   <group>.<key> (NumPy arrays)
    <root>/step_00000030/   the newest

The directory appears complete or not at all (`skilltree.io.atomic_dir`), and the previous
checkpoint is kept, so a checkpoint damaged after it was written (a truncated copy, a disk
error) costs the steps since the one before it rather than the run: `CheckpointStore.load`
returns the newest checkpoint that reads back completely, warning with the name of each
corrupt file it skips. Everything is pickle-free, so loading never executes code.
"""

from __future__ import annotations

import re
import shutil
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from skilltree.errors import ArtifactError
from skilltree.io import atomic_dir, read_json, write_json
from skilltree.seeding import numpy_rng_state, restore_numpy_rng, restore_torch_rng, torch_rng_state
from skilltree.tensorfiles import load_tensors, save_tensors

FORMAT = "skilltree.checkpoint"
META_FILE = "checkpoint.json"
TENSORS_FILE = "tensors.safetensors"
ARRAYS_FILE = "arrays.safetensors"
_STEP_DIR = re.compile(r"^step_(\d{8,})$")
_TORCH_RNG = "torch"


class CheckpointWarning(UserWarning):
    """A checkpoint was skipped because one of its files is corrupt or missing."""


# -- optimiser state <-> flat tensors + JSON ----------------------------------------------------


def flatten_optimizer(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Split ``opt.state_dict()`` into tensors keyed ``<param id>.<key>`` and a JSON remainder
    (``param_groups`` and the non-tensor per-parameter state)."""
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    rest: dict[str, Any] = {"param_groups": sd["param_groups"], "state": {}}
    for pid, st in sd["state"].items():
        scalars = rest["state"].setdefault(str(pid), {})
        for key, value in st.items():
            if torch.is_tensor(value):
                tensors[f"{pid}.{key}"] = value
            else:
                scalars[key] = value
    return tensors, rest


def unflatten_optimizer(opt: torch.optim.Optimizer, tensors: Mapping[str, torch.Tensor],
                        rest: Mapping[str, Any]) -> None:
    """Load what `flatten_optimizer` produced into ``opt`` (JSON lists back to betas tuples)."""
    state: dict[int, dict[str, Any]] = {int(pid): dict(st) for pid, st in rest["state"].items()}
    for key, value in tensors.items():
        pid, name = key.split(".", 1)
        state.setdefault(int(pid), {})[name] = value
    groups = [dict(g, betas=tuple(g["betas"])) if "betas" in g else dict(g)
              for g in rest["param_groups"]]
    opt.load_state_dict({"state": state, "param_groups": groups})


# -- one checkpoint -----------------------------------------------------------------------------


def _check_name(name: str) -> str:
    if not name or "." in name:
        raise ValueError(f"checkpoint part names must be non-empty and dot-free, got {name!r}")
    return name


def _sub(flat: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    return {k[len(prefix):]: v for k, v in flat.items() if k.startswith(prefix)}


@dataclass
class Checkpoint:
    """Named parts of one checkpoint; ``path`` is set on a checkpoint read from disk."""

    step: int
    meta: dict[str, Any] = field(default_factory=dict)
    """Free JSON metadata (counters, fingerprints, component state), keyed by the caller."""
    tensors: dict[str, torch.Tensor] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    optimizers: dict[str, dict[str, Any]] = field(default_factory=dict)
    generators: dict[str, dict[str, Any]] = field(default_factory=dict)
    path: Path | None = None

    def _where(self, file: str) -> str:
        return str(self.path / file) if self.path is not None else f"checkpoint step {self.step}"

    # -- writing --------------------------------------------------------------------------------
    def put_module(self, name: str, module: nn.Module) -> None:
        prefix = f"module.{_check_name(name)}."
        self.tensors |= {prefix + k: v for k, v in module.state_dict().items()}

    def put_optimizer(self, name: str, opt: torch.optim.Optimizer) -> None:
        prefix = f"optim.{_check_name(name)}."
        tensors, rest = flatten_optimizer(opt)
        self.tensors |= {prefix + k: v for k, v in tensors.items()}
        self.optimizers[name] = rest

    def put_generator(self, name: str, gen: np.random.Generator | torch.Generator) -> None:
        """A NumPy Generator (state as JSON) or a torch Generator (state as a tensor)."""
        _check_name(name)
        if isinstance(gen, torch.Generator):
            self.tensors[f"rng.{name}"] = gen.get_state()
        else:
            self.generators[name] = numpy_rng_state(gen)

    def put_torch_rng(self) -> None:
        """torch's global CPU RNG (model init and dropout draw from it)."""
        self.tensors[f"rng.{_TORCH_RNG}"] = torch_rng_state()

    def put_tensors(self, name: str, tensors: Mapping[str, torch.Tensor]) -> None:
        prefix = f"tensor.{_check_name(name)}."
        self.tensors |= {prefix + k: v for k, v in tensors.items()}

    def put_arrays(self, name: str, arrays: Mapping[str, np.ndarray]) -> None:
        prefix = f"{_check_name(name)}."
        self.arrays |= {prefix + k: np.asarray(v) for k, v in arrays.items()}

    # -- reading --------------------------------------------------------------------------------
    def restore_module(self, name: str, module: nn.Module) -> None:
        state = _sub(self.tensors, f"module.{name}.")
        try:
            module.load_state_dict(state, strict=True)
        except RuntimeError as exc:
            raise ArtifactError(f"{self._where(TENSORS_FILE)}: module {name!r} does not match "
                                f"({str(exc).splitlines()[0]})") from None

    def restore_optimizer(self, name: str, opt: torch.optim.Optimizer) -> None:
        if name not in self.optimizers:
            raise ArtifactError(f"{self._where(META_FILE)}: no optimiser {name!r}")
        unflatten_optimizer(opt, _sub(self.tensors, f"optim.{name}."), self.optimizers[name])

    def numpy_generator(self, name: str) -> np.random.Generator:
        if name not in self.generators:
            raise ArtifactError(f"{self._where(META_FILE)}: no generator {name!r}")
        return restore_numpy_rng(self.generators[name])

    def restore_generator(self, name: str, gen: torch.Generator) -> None:
        gen.set_state(self._tensor(f"rng.{name}"))

    def restore_torch_rng(self) -> None:
        restore_torch_rng(self._tensor(f"rng.{_TORCH_RNG}"))

    def get_tensors(self, name: str) -> dict[str, torch.Tensor]:
        return _sub(self.tensors, f"tensor.{name}.")

    def get_arrays(self, name: str) -> dict[str, np.ndarray]:
        return _sub(self.arrays, f"{name}.")

    def _tensor(self, key: str) -> torch.Tensor:
        if key not in self.tensors:
            raise ArtifactError(f"{self._where(TENSORS_FILE)}: no tensor {key!r}")
        return self.tensors[key]


# -- the store ----------------------------------------------------------------------------------


class CheckpointStore:
    """Checkpoints of one loop under ``root``, one ``step_XXXXXXXX`` directory each."""

    def __init__(self, root: str | Path, keep: int = 2):
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        self.root, self.keep = Path(root), keep

    def steps(self) -> list[int]:
        """Steps of the checkpoint directories present, oldest first (readable or not)."""
        if not self.root.is_dir():
            return []
        found = (_STEP_DIR.match(p.name) for p in self.root.iterdir() if p.is_dir())
        return sorted(int(m.group(1)) for m in found if m)

    def path(self, step: int) -> Path:
        return self.root / f"step_{step:08d}"

    def save(self, ckpt: Checkpoint) -> Path:
        """Write ``ckpt`` atomically; then drop checkpoints older than the last `keep` and any
        newer than this one (left by a timeline this run abandoned on resume)."""
        target = self.path(ckpt.step)
        with atomic_dir(target) as tmp:
            # Non-empty metadata: safetensors writes an unreadable header for an empty mapping
            # with empty metadata.
            save_tensors(tmp / TENSORS_FILE, ckpt.tensors, metadata={"format": FORMAT})
            save_tensors(tmp / ARRAYS_FILE, ckpt.arrays, metadata={"format": FORMAT})
            write_json(tmp / META_FILE, {"format": FORMAT, "step": ckpt.step,
                                         "optimizers": ckpt.optimizers,
                                         "generators": ckpt.generators, "meta": ckpt.meta})
        older = [s for s in self.steps() if s < ckpt.step]
        stale = older[: max(len(older) - (self.keep - 1), 0)]
        stale += [s for s in self.steps() if s > ckpt.step]
        for step in stale:
            shutil.rmtree(self.path(step), ignore_errors=True)
        for leftover in self.root.glob(".step_*"):  # temporaries of a killed write
            shutil.rmtree(leftover, ignore_errors=True)
        return target

    def load(self) -> Checkpoint | None:
        """The newest checkpoint that reads back completely, or None if there is none.

        A corrupt or incomplete one is skipped with a `CheckpointWarning` naming the file; if
        checkpoints exist but none reads back, a one-line `ArtifactError`.
        """
        steps = self.steps()
        problems = []
        for step in reversed(steps):
            try:
                return self._read(self.path(step))
            except ArtifactError as exc:
                problems.append(str(exc))
                earlier = [s for s in steps if s < step]
                then = (f"trying the previous one ({self.path(earlier[-1]).name})" if earlier
                        else "no earlier checkpoint")
                warnings.warn(f"skipping a corrupt checkpoint: {exc}; {then}", CheckpointWarning,
                              stacklevel=2)
        if problems:
            raise ArtifactError(f"{self.root}: no readable checkpoint ({'; '.join(problems)})")
        return None

    def clear(self) -> None:
        """Remove every checkpoint (a fresh run must not resume an older run's state)."""
        shutil.rmtree(self.root, ignore_errors=True)

    @staticmethod
    def _read(path: Path) -> Checkpoint:
        head = read_json(path / META_FILE)
        keys = ("format", "step", "optimizers", "generators", "meta")
        if not isinstance(head, dict) or any(k not in head for k in keys) \
                or head["format"] != FORMAT:
            raise ArtifactError(f"{path / META_FILE}: not a complete {FORMAT} file")
        tensors = load_tensors(path / TENSORS_FILE)
        arrays = load_tensors(path / ARRAYS_FILE, as_numpy=True)
        return Checkpoint(step=int(head["step"]), meta=head["meta"], tensors=tensors,
                          arrays=arrays, optimizers=head["optimizers"],
                          generators=head["generators"], path=path)
