"""The MuJoCo families' shared pieces of `get_state` / `set_state`: a snapshot's qpos and qvel,
checked, and a noise generator's state as an array (snapshots are stacked arrays)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np


def snapshot_qpos_qvel(state: Mapping[str, Any], model: Any, family: str
                       ) -> tuple[np.ndarray, np.ndarray]:
    """`state`'s qpos and qvel as float64, or a ValueError naming `family` when their shapes
    are not the model's (nq,) and (nv,): a snapshot of another scene is refused, not written."""
    qpos = np.asarray(state["qpos"], dtype=np.float64)
    qvel = np.asarray(state["qvel"], dtype=np.float64)
    if qpos.shape != (model.nq,) or qvel.shape != (model.nv,):
        raise ValueError(f"{family} state needs qpos ({model.nq},) and qvel ({model.nv},), "
                         f"got {qpos.shape} and {qvel.shape}")
    return qpos, qvel


_WORD = (1 << 64) - 1


def generator_words(rng: np.random.Generator) -> np.ndarray:
    """(6,) uint64: a PCG64 generator's whole state (its 128-bit state and increment in two
    words each, then the buffered 32-bit draw), so that a snapshot restores the same draws."""
    state = rng.bit_generator.state
    if state["bit_generator"] != "PCG64":
        raise ValueError(f"only PCG64 generators are snapshotted, got {state['bit_generator']}")
    inner, inc = int(state["state"]["state"]), int(state["state"]["inc"])
    return np.array([inner >> 64, inner & _WORD, inc >> 64, inc & _WORD,
                     int(state["has_uint32"]), int(state["uinteger"])], dtype=np.uint64)


def restore_generator_words(rng: np.random.Generator, words: np.ndarray) -> None:
    """Put `generator_words` output back into the PCG64 generator `rng`, in place."""
    w = [int(x) for x in np.asarray(words, dtype=np.uint64).reshape(-1)]
    if len(w) != 6:
        raise ValueError(f"a generator snapshot has 6 words, got {len(w)}")
    rng.bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {"state": (w[0] << 64) | w[1], "inc": (w[2] << 64) | w[3]},
        "has_uint32": w[4], "uinteger": w[5],
    }
