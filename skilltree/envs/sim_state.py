"""The MuJoCo families' shared piece of `set_state`: a snapshot's qpos and qvel, checked."""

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
