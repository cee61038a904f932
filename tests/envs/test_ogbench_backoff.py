"""Where the OGBench oracles back off to after a subtask (`collect.oracle_backoff`): OGBench's
random pose, or one fixed home pose (needs the `ogbench` extra)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ogbench")

from skilltree.collect import collect  # noqa: E402
from skilltree.config.collect import CollectConfig  # noqa: E402
from skilltree.config.run import build_config, config_problems  # noqa: E402
from skilltree.data.minari_read import load_dataset  # noqa: E402
from skilltree.envs.manipspace import ROBOT_FEATURES  # noqa: E402
from skilltree.envs.ogbench_play import HOME_POSE, run_play_episode  # noqa: E402
from skilltree.errors import SkillTreeError  # noqa: E402

EFFECTOR = slice(ROBOT_FEATURES.index("effector_x"), ROBOT_FEATURES.index("effector_z") + 1)


@pytest.mark.parametrize(("family", "subtask", "start"), [
    ("cube", "put cube B in container B", None),
    ("scene", "open drawer", {"drawer_unlocked": 1, "drawer_pos": 0.0}),
])
def test_home_backoff_changes_only_what_follows_the_subtask(family, subtask, start):
    random = run_play_episode(family, seed=0, chain=(subtask,), start=start)
    home = run_play_episode(family, seed=0, chain=(subtask,), start=start, backoff="home")
    assert random.completed == home.completed == (True,)
    # The same draws: identical up to the completion, which comes before the back-off.
    done = int(np.asarray(home.episode.extras["subtask_done"]).any(1).argmax())
    np.testing.assert_array_equal(home.episode.observations[: done + 1],
                                  random.episode.observations[: done + 1])
    # The oracle's run ends where its back-off went: home, or OGBench's random pose.
    last = np.flatnonzero(home.episode.subtasks >= 0)[-1] + 1
    assert np.linalg.norm(home.episode.observations[last, EFFECTOR] - HOME_POSE[0]) < 0.05
    last = np.flatnonzero(random.episode.subtasks >= 0)[-1] + 1
    assert np.linalg.norm(random.episode.observations[last, EFFECTOR] - HOME_POSE[0]) > 0.05


def test_home_backoff_data_is_named_apart_and_not_reused_for_the_random_one(tmp_path):
    cfg = CollectConfig(episodes=1, workers=1, oracle_backoff="home")
    info = collect(cfg, "office", root=tmp_path, progress=False)
    assert info["dataset_id"] == "office/play-1ep-s0-home-v0" and not info["skipped"]
    ds = load_dataset(info["dataset_id"], root=tmp_path)
    assert ds.metadata["skilltree"]["extra"]["oracle_backoff"] == "home"
    assert collect(cfg, "office", root=tmp_path, progress=False)["skipped"]
    other = CollectConfig(episodes=1, workers=1, dataset_id=info["dataset_id"])
    with pytest.raises(SkillTreeError, match=r"oracle_backoff='home', not "
                                             r"collect.oracle_backoff='random'"):
        collect(other, "office", root=tmp_path, progress=False)


def test_home_backoff_is_refused_where_no_oracle_backs_off():
    for env in ("minikitchen", "kitchen-mkbl"):
        cfg = build_config(env, file_overrides={"collect": {"oracle_backoff": "home"}})
        assert any("collect.oracle_backoff is for the OGBench families" in p
                   for p in config_problems(cfg))
    with pytest.raises(SkillTreeError, match="collect.oracle_backoff is for the OGBench"):
        collect(CollectConfig(episodes=1, oracle_backoff="home"), "minikitchen", progress=False)
    calvin = build_config("calvin", file_overrides={"collect": {"oracle_backoff": "home"}})
    assert not config_problems(calvin) and calvin.dataset_ref().endswith("-home-v0")
