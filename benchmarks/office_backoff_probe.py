"""How predictable the Office-like play data's arm commands are above the cube to be picked,
with and without the steps an oracle spends backing off after its subtask.

    python benchmarks/office_backoff_probe.py DATASET_ID [--out FILE]

For every step labelled with a cube subtask, the cube's offset from the effector (dx, dy, dz)
and the recorded action. "Above the cube" are the steps with the effector at least 12 cm above
that cube, within 6 cm of it in x-y, and the gripper commanded open: where OGBench's cube
oracle aligns over the cube before descending (its x-y command is then about 11 x the offset).
Per axis, a line fitted from the offset to the command, over all such steps and over those
before the subtask's completion only (the back-off comes after it). Prints and optionally
writes the JSON.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from skilltree.config.presets import PRESETS
from skilltree.envs.cube import OBJECT_FEATURES
from skilltree.envs.factory import load_play_data
from skilltree.envs.manipspace import ROBOT_FEATURES
from skilltree.io import write_json
from skilltree.subtasks import FAMILY_SUBTASKS

EFFECTOR = ROBOT_FEATURES.index("effector_x")


def offsets(episodes: Sequence[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(offset (N, 3), action (N, 5), before its completion (N,)) of every cube-labelled step."""
    names = FAMILY_SUBTASKS["office"]
    rows, acts, before = [], [], []
    for ep in episodes:
        obs, labels = ep.observations[:-1], ep.subtasks[: ep.length]
        done = np.asarray(ep.extras["subtask_done"], dtype=bool)
        for s in np.unique(labels[labels >= 0]):
            cube = names[s].split()[2]  # "put cube B in ...", "take cube B out", "stack cube B on"
            first = int(done[:, s].argmax()) if done[:, s].any() else ep.length
            at = np.flatnonzero(labels == s)
            base = len(ROBOT_FEATURES) + OBJECT_FEATURES.index(f"cube_{cube.lower()}_x")
            rows.append(obs[at, base:base + 3] - obs[at, EFFECTOR:EFFECTOR + 3])
            acts.append(np.clip(ep.actions[at], -1.0, 1.0))
            before.append(at <= first)
    return np.concatenate(rows), np.concatenate(acts), np.concatenate(before)


def line_fit(x: np.ndarray, y: np.ndarray) -> dict[str, float]:
    slope, intercept = np.polyfit(x, y, 1)
    residual = y - (slope * x + intercept)
    return {"slope": float(slope), "intercept": float(intercept),
            "residual_std": float(residual.std()), "steps": int(len(x))}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python benchmarks/office_backoff_probe.py")
    parser.add_argument("dataset_id")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    data = load_play_data(PRESETS["office"], args.dataset_id)
    off, act, before = offsets(data.episodes)
    above = ((off[:, 2] < -0.12) & (np.linalg.norm(off[:, :2], axis=1) < 0.06)
             & (act[:, 4] < 0))
    result: dict[str, Any] = {"dataset_id": args.dataset_id,
                              "labelled_steps": int(len(off)),
                              "share_after_completion": float(1.0 - before.mean()),
                              "above_the_cube": {}}
    for name, keep in (("all", above), ("before_completion", above & before)):
        result["above_the_cube"][name] = {axis: line_fit(off[keep, k], act[keep, k])
                                          for k, axis in enumerate("xy")}
    print(json.dumps(result, indent=1))
    if args.out is not None:
        write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
