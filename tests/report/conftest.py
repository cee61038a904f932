"""Run directories for report tests, written the way the pipeline writes them.

`make_run` fits a real distilled tree (`fit_distilled_tree`) on random states and writes the
files a finished run holds (results.json, metrics.csv, explain.json, decision_paths.txt), so the
report code reads the same formats without running the training stages.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from skilltree.distill import DistillConfig, HighLevelDataset, fit_distilled_tree
from skilltree.explain.paths import decision_path_text
from skilltree.io import write_json, write_text

TASKS = ["microwave", "kettle"]
SUBTASKS = ["microwave", "kettle", "light switch"]
FEATURES = ["gripper_x", "gripper_y", "kettle_x", "microwave_angle", "goal"]
DESCRIPTIONS = ["mostly completes microwave (60%)", "<script>alert('x')</script> & co",
                "completes no subtask on its own", "used in kettle windows (80% of 10)"]


def _fit_tree(seed: int = 0, depth: int = 4, n: int = 400):
    """A real DistilledTree over FEATURES (the constant `goal` feature is left out)."""
    rng = np.random.default_rng(seed)
    states = rng.random((n, len(FEATURES)))
    states[:, -1] = 1.0
    labels = (states[:, 0] > 0.5).astype(int) + 2 * (states[:, 2] > 0.4)
    labels = np.where(rng.random(n) < 0.15, rng.integers(0, 4, n), labels)
    data = HighLevelDataset(states, labels, np.arange(n) // 20, np.full(n // 20, 1))
    cfg = DistillConfig(dc_threshold=None, max_depth=depth, heldout_fraction=0.2, seed=seed)
    tree, report = fit_distilled_tree(data, FEATURES, [f"skill {k}" for k in range(4)], cfg)
    return tree, report, states


def _row(name: str, mean: float, std: float, leaves: int | None) -> dict:
    return {"name": name, "acs_mean": mean, "acs_std": std, "leaves": leaves,
            "success": {"microwave": min(1.0, mean), "kettle": max(0.0, mean - 1.0)},
            "length_mean": 280.0, "episodes": 10,
            "out_of_order": {"microwave": 0.0, "kettle": 0.1}}


@pytest.fixture
def fit_tree():
    """`fit_tree(seed=0, depth=4, n=400)` -> (DistilledTree, its fit report, the states)."""
    return _fit_tree


@pytest.fixture
def descriptions() -> list[str]:
    """Skill descriptions of the 4 skills, one with HTML in it."""
    return list(DESCRIPTIONS)


@pytest.fixture
def make_run(tmp_path):
    """`make_run(name, seed=0, explain=True)` -> the path of a finished-looking run directory."""

    def make(name: str, seed: int = 0, explain: bool = True) -> Path:
        run = tmp_path / name
        (run / "checkpoints").mkdir(parents=True)
        (run / "figures").mkdir()
        tree, report, states = _fit_tree(seed)
        tree.save(run / "checkpoints" / "distilled_DCD.json")
        rows = [_row("SkillTree", 0.5 + 0.25 * seed, 0.5, 64),
                _row("SkillTree DC+D", 1.25 + 0.1 * seed, 0.4321, tree.n_leaves)]
        write_json(run / "results.json", {"env": "MiniKitchen-Test-v0", "tasks": TASKS,
                                          "seed": seed, "dataset_id": "test/data-v0",
                                          "episodes": 10, "rows": rows})
        write_json(run / "config.json", {"env": "minikitchen-test", "seed": seed,
                                         "budget": "tiny", "distill": {"dc_threshold": 2}})
        with (run / "metrics.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["stage", "step", "name", "value", "wall_time"])
            for step, acs in ((0, 0.1), (800, 0.4), (1600, 0.9), (1600, 1.0)):
                w.writerow(["train", step, "eval_soft/acs_mean", acs, 0.0])
                w.writerow(["train", step, "eval_soft/acs_std", 0.3, 0.0])
                for task in SUBTASKS:
                    w.writerow(["train", step, f"eval_soft/success/{task}", acs / 2, 0.0])
            w.writerow(["train", 1600, "eval/selection_score", 1.0, 0.0])
            w.writerow(["train", 400, "losses/critic", 3.0, 0.0])
        write_json(run / "distill.json", {"variants": {"DC+D": {**report,
                                                                "dc_threshold_used": -1}}})
        if explain:
            write_json(run / "explain.json", {
                "skill_descriptions": DESCRIPTIONS,
                "skill_subtask_matrix": [[0.6, 0.0, 0.1], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
                                         [0.0, 0.8, 0.0]],
                "subtasks": SUBTASKS,
                "trees": {"DC+D": "checkpoints/distilled_DCD.json"}, "explained_tree": "DC+D",
                "timeline": {"skills": [0, 0, 3, 3, 1, 2], "num_completed": 2,
                             "completions": [[1, "microwave"], [3, "kettle"]]},
            })
            lines = ["Decision paths of the DC+D tree for states from the recorded DC+D "
                     "episode.", ""]
            for i, s in enumerate(states[:3]):
                lines += [f"state {i}:", *[f"  {x}" for x in decision_path_text(
                    tree, s, DESCRIPTIONS)], ""]
            write_text(run / "figures" / "decision_paths.txt", "\n".join(lines))
        return run

    return make
