"""The CALVIN-like and Office-like presets in the pipeline (the `ogbench` extra).

Fast: `skilltree collect` -> `skilltree pretrain` on a two-trajectory dataset, from a working
directory with the default (relative) runs root, the dataset read back bit-exact. Slow: the whole
`skilltree run --budget tiny` in a subprocess, as a user runs it.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

pytest.importorskip("ogbench")

from skilltree.cli import main  # noqa: E402
from skilltree.config import build_config  # noqa: E402
from skilltree.data.minari_read import load_dataset  # noqa: E402
from skilltree.envs import cube, scene  # noqa: E402
from skilltree.envs.manipspace import ROBOT_FEATURES  # noqa: E402
from skilltree.envs.ogbench_play import (  # noqa: E402
    generate_cube_play_episodes,
    generate_scene_play_episodes,
)
from skilltree.explain.filmstrip import renderer_problem, strip_size  # noqa: E402
from skilltree.models.skill_model import SkillModel  # noqa: E402
from skilltree.pretrain import FINAL_MODEL_NAME  # noqa: E402
from skilltree.subtasks import FAMILY_SUBTASKS  # noqa: E402

FAMILIES = {
    # preset: (play env id, object features, regenerate the dataset's first episode)
    "calvin": ("Scene-v0", scene.OBJECT_FEATURES,
               lambda: generate_scene_play_episodes(1, seed=0, workers=1)[0]),
    "office": ("Cube-v0", cube.OBJECT_FEATURES,
               lambda: generate_cube_play_episodes(1, seed=0, workers=1)[0]),
}
ROWS = ["Prior (reference)", "SkillTree", "SkillTree (greedy)", "SkillTree (hard)",
        "SkillTree D", "SkillTree DC+D", "SkillTree D (ours: best criterion)",
        "SkillTree DC+D (ours: best criterion, threshold fallback)", "SkillTree DC+D+DAgger"]


def test_the_tiny_budget_is_smaller_for_these_presets_only():
    for env in FAMILIES:
        tiny, default = build_config(env, "tiny"), build_config(env)
        assert (tiny.evaluate.episodes, tiny.evaluate.num_envs, tiny.train.num_envs) == (2, 2, 2)
        assert tiny.train.total_env_steps == 1600 and tiny.distill.episodes == 8
        assert tiny.distill.dc_min_fraction * tiny.distill.episodes >= 2  # our DC+D keeps >= 2
        assert (default.evaluate.episodes, default.train.eval_every) == (30, 50_000)
        assert tiny.pretrain.action_norm == default.pretrain.action_norm == "std"
    kitchen = build_config("minikitchen", "tiny")
    assert (kitchen.evaluate.episodes, kitchen.train.num_envs) == (4, 4)
    assert kitchen.pretrain.action_norm == "none"  # MiniKitchen keeps the paper's raw actions


@pytest.mark.parametrize("env", list(FAMILIES))
def test_collect_then_pretrain_from_the_cli(env, tmp_path, monkeypatch):
    play_id, objects, regenerate = FAMILIES[env]
    width = len(ROBOT_FEATURES) + len(objects)
    monkeypatch.chdir(tmp_path)  # default runs root `runs`, relative to the working directory
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "datasets"))
    flags = ["--env", env, "--budget", "tiny", "--collect.episodes", "2",
             "--collect.workers", "1", "--no-progress"]
    assert main(["collect", *flags]) == 0
    ds = load_dataset(f"{env}/play-2ep-s0-v0", root=tmp_path / "datasets")
    names = FAMILY_SUBTASKS[env]
    assert ds.env_id == play_id and len(ds.episodes) == 2 and ds.subtask_names == names
    assert ds.feature_names == (*ROBOT_FEATURES, *objects)
    first = regenerate()  # same seed, same trajectory, stored bit-exact
    for field in ("observations", "actions", "subtasks"):
        np.testing.assert_array_equal(getattr(ds.episodes[0], field), getattr(first, field))
    np.testing.assert_array_equal(ds.episodes[0].extras["subtask_done"],
                                  first.extras["subtask_done"])
    assert ds.episodes[0].reset_seed == first.reset_seed is not None
    for ep in ds.episodes:
        assert ep.extras["subtask_done"][-1].sum() >= 2  # each does >= 2 subtasks
        assert set(np.unique(ep.subtasks).tolist()) - {-1} <= set(range(len(names)))

    assert main(["pretrain", *flags]) == 0
    run_dir = tmp_path / "runs" / f"{env}-seed0-tiny"
    report = json.loads((run_dir / "pretrain.json").read_text())
    closed = report["closed_loop"]
    assert report["summary"]["steps"] == 20 and closed["episodes"] == 1
    assert closed["demo_completions"] >= 2  # the held-out trajectory was replayed and scored
    # restarted exactly from its stored reset seed, so its replay redoes what was recorded
    assert closed["exact_starts"] == 1
    assert closed["reference_recovers"] == closed["recorded_completions"] >= 2
    assert 0 <= closed["reproduced_completions"] <= closed["demo_completions"]
    model = SkillModel.load(run_dir / "checkpoints" / FINAL_MODEL_NAME)
    cfg = build_config(env, "tiny")
    assert model.codebook.shape[0] == cfg.pretrain.num_skills == {"calvin": 8, "office": 16}[env]
    assert model.config.obs_dim == width and model.config.act_dim == 5


@pytest.mark.slow
@pytest.mark.parametrize("env", list(FAMILIES))
def test_tiny_run_end_to_end(env, tmp_path):
    """`skilltree run --env ENV --budget tiny` in a fresh working directory, as a user runs it."""
    environ = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path / "datasets"),
               "MPLBACKEND": "Agg"}
    done = subprocess.run([sys.executable, "-m", "skilltree.cli", "run", "--env", env,
                           "--budget", "tiny", "--no-progress"], cwd=tmp_path, env=environ,
                          capture_output=True, text=True, timeout=3600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    run_dir = tmp_path / "runs" / f"{env}-seed0-tiny"
    results = json.loads((run_dir / "results.json").read_text())
    preset = build_config(env, "tiny").preset
    assert results["env"] == preset.env_id and results["tasks"] == list(preset.tasks)
    assert [r["name"] for r in results["rows"]] == ROWS
    for row in results["rows"]:
        if row["name"] == "SkillTree DC+D" and row["acs_mean"] is None:
            assert "the paper's threshold is not lowered" in row["unavailable"]
            continue  # too few tiny roll-outs passed the paper's threshold: n/a, said so
        assert math.isfinite(row["acs_mean"]) and 0 <= row["acs_mean"] <= len(preset.tasks)
        assert row["episodes"] == 2 and row["leaves"] >= 1
    explain = json.loads((run_dir / "explain.json").read_text())
    for tree in explain["trees"].values():
        assert (run_dir / tree).stat().st_size > 0
    figures = run_dir / "figures"
    assert (figures / "tree_distilled_DCD_best.png").stat().st_size > 0
    assert (figures / "skill_subtask_matrix.png").stat().st_size > 0
    film = explain["filmstrip"]
    if renderer_problem() is None:  # rendered: one frame per listed frame, in the report too
        assert Image.open(figures / film["file"]).size == strip_size(len(film["frames"]))
        assert film["frames"][0]["step"] == 0 and film["frames"][-1]["skill"] is None
        assert 'class="filmstrip"' in (run_dir / "report.html").read_text()
    else:
        assert film == {"skipped": renderer_problem()}
    assert (run_dir / "report.html").stat().st_size > 0
    assert Path(run_dir / "evaluate.done.json").exists()
