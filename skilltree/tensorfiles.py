"""Safetensors files: flat name -> tensor maps saved atomically and loaded without executing
code (weights, optimiser state, RNG states, rollout arrays).

Kept apart from `skilltree.io` so that JSON and run-directory bookkeeping import no torch.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.numpy import load_file as _np_load_file
from safetensors.numpy import save_file as _np_save_file
from safetensors.torch import load_file as _torch_load_file
from safetensors.torch import save_file as _torch_save_file

from skilltree.errors import ArtifactError
from skilltree.io import atomic_path, write_error


def save_tensors(
    path: str | os.PathLike[str],
    tensors: Mapping[str, torch.Tensor | np.ndarray],
    metadata: Mapping[str, str] | None = None,
) -> None:
    """Save a flat name -> tensor mapping as safetensors, atomically.

    Torch tensors and NumPy arrays may not be mixed in one call.
    """
    tensors = dict(tensors)
    meta = {str(k): str(v) for k, v in (metadata or {}).items()}
    with atomic_path(path) as tmp:
        try:
            if tensors and all(isinstance(v, np.ndarray) for v in tensors.values()):
                _np_save_file({k: np.ascontiguousarray(v) for k, v in tensors.items()}, str(tmp),
                              meta)
            else:
                clean = {k: torch.as_tensor(v).detach().cpu().contiguous()
                         for k, v in tensors.items()}
                _torch_save_file(clean, str(tmp), meta)
        except SafetensorError as exc:  # its I/O errors (e.g. disk full) are not OSErrors
            raise write_error(Path(path), exc) from exc


def load_tensors(path: str | os.PathLike[str], as_numpy: bool = False) -> dict[str, Any]:
    """Load a safetensors file (no code execution), raising `ArtifactError` if unreadable."""
    path = Path(path)
    if not path.exists():
        raise ArtifactError(f"{path}: file not found")
    try:
        return _np_load_file(str(path)) if as_numpy else _torch_load_file(str(path))
    except Exception as exc:  # safetensors raises several types for corrupt headers
        raise ArtifactError(f"{path}: not a readable safetensors file ({exc})") from None
