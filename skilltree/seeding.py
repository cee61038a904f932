"""Seeding and pickle-free RNG state capture, for same-seed-same-result runs and exact resume."""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch


def seed_everything(seed: int) -> np.random.Generator:
    """Seed Python, NumPy's legacy global RNG and torch; return a fresh NumPy Generator.

    Code in this project draws from explicit `np.random.Generator`s and `torch.Generator`s where
    it can; the global seeds only guard library code that uses the global state.
    """
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def numpy_rng_state(rng: np.random.Generator) -> dict[str, Any]:
    """The JSON-serialisable state of a NumPy Generator."""
    return rng.bit_generator.state


def restore_numpy_rng(state: dict[str, Any]) -> np.random.Generator:
    """Rebuild a NumPy Generator from `numpy_rng_state` output."""
    name = state["bit_generator"]
    bit_gen = getattr(np.random, name)()
    bit_gen.state = state
    return np.random.Generator(bit_gen)


def torch_rng_state() -> torch.Tensor:
    """torch's global CPU RNG state, a uint8 tensor that safetensors can store."""
    return torch.get_rng_state().clone()


def restore_torch_rng(state: torch.Tensor) -> None:
    torch.set_rng_state(state.to(torch.uint8).cpu())
