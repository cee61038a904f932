"""Minari datasets (`minari_write`, `minari_read`, `minari_layout`): write/load round trips,
atomic writes, and refusal of damaged dataset files.

Every test writes under its own `tmp_path` root and runs offline. The environment is Gymnasium's
`Pendulum-v1` (obs 3, act 1), plus a tiny env defined here (written to a temporary module so it
has the string entry point Minari needs) for names taken from the env.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import struct
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import h5py
import minari
import numpy as np
import pytest

from skilltree.data.episode import Episode
from skilltree.data.minari_layout import dataset_root
from skilltree.data.minari_read import (
    DatasetNotFoundError,
    OfflineDataset,
    list_local_datasets,
    load_dataset,
)
from skilltree.data.minari_write import write_dataset
from skilltree.errors import DatasetError

DATASET_ID = "pend/play-v0"
LENGTHS = (5, 6, 7)
DATA_FILE = "root/pend/play-v0/data/main_data.hdf5"
META_FILE = "root/pend/play-v0/data/metadata.json"


def make_episodes(seed: int = 0, lengths=LENGTHS) -> list[Episode]:
    rng = np.random.default_rng(seed)
    episodes = []
    for i, t in enumerate(lengths):
        episodes.append(Episode(
            observations=rng.standard_normal((t + 1, 3)).astype(np.float32),
            actions=rng.uniform(-2, 2, (t, 1)).astype(np.float32),
            rewards=rng.standard_normal(t).astype(np.float32),
            terminations=np.arange(t) == t - 1 if i == 0 else np.zeros(t, bool),
            truncations=np.zeros(t, bool) if i == 0 else np.arange(t) == t - 1,
            subtasks=rng.integers(-1, 2, t),
            id=i,
            extras={"phase": rng.integers(0, 4, t).astype(np.int32),
                    "progress": rng.random((t, 2))},
            reset_seed=None if i == 2 else 1000 + i,
        ))
    return episodes


@pytest.fixture
def root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A private dataset root; cwd = tmp_path so error messages show `root/...` paths."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    return tmp_path / "root"


def write_default(root: Path, episodes: list[Episode] | None = None) -> Path:
    return write_dataset(
        DATASET_ID, make_episodes() if episodes is None else episodes, "Pendulum-v1", {"g": 9.81},
        description="test data", algorithm_name="random", root=root,
        extra_metadata={"subtask_names": ["swing", "balance"],
                        "feature_names": ["cos", "sin", "omega"], "seed": np.int64(7)},
    )


def assert_same_episodes(got: list[Episode], want: list[Episode]) -> None:
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g.observations, w.observations)
        np.testing.assert_array_equal(g.actions, w.actions)
        np.testing.assert_array_equal(g.rewards, w.rewards)
        np.testing.assert_array_equal(g.terminations, w.terminations)
        np.testing.assert_array_equal(g.truncations, w.truncations)
        np.testing.assert_array_equal(g.subtasks, w.subtasks)
        assert g.id == w.id and g.reset_seed == w.reset_seed
        assert set(g.extras) == set(w.extras)
        for k in w.extras:
            np.testing.assert_array_equal(g.extras[k], w.extras[k])
            assert g.extras[k].dtype == w.extras[k].dtype


# ------------------------------------------------------------------------------ round trips


def test_round_trip_by_id_is_exact(root: Path) -> None:
    episodes = make_episodes()
    path = write_default(root, episodes)
    assert path == root / "pend" / "play-v0"
    ds = load_dataset(DATASET_ID, root=root)
    assert isinstance(ds, OfflineDataset)
    assert_same_episodes(ds.episodes, episodes)
    assert ds.episodes[0].observations.dtype == np.float32
    assert ds.episodes[0].terminations.dtype == bool
    assert ds.episodes[0].subtasks.dtype == np.int64
    assert ds.dataset_id == DATASET_ID and ds.path == path
    assert (ds.observation_dim, ds.action_dim) == (3, 1)
    assert ds.num_steps == 5 + 6 + 7
    assert ds.subtask_names == ("swing", "balance")
    assert ds.feature_names == ("cos", "sin", "omega")
    assert ds.env_id == "Pendulum-v1" and ds.env_kwargs == {"g": 9.81}
    assert ds.metadata["skilltree"]["extra"] == {"seed": 7}
    assert ds.metadata["description"] == "test data"
    assert ds.metadata["algorithm_name"] == "random"
    assert ds.metadata["total_episodes"] == 3 and ds.metadata["total_steps"] == 18
    with pytest.raises(dataclasses.FrozenInstanceError):
        ds.env_id = "other"  # type: ignore[misc]


@pytest.mark.parametrize("which", ["dataset_dir", "data_dir", "hdf5_file", "relative_str"])
def test_round_trip_by_path(root: Path, which: str) -> None:
    episodes = make_episodes()
    path = write_default(root, episodes)
    arg = {"dataset_dir": path, "data_dir": path / "data",
           "hdf5_file": path / "data" / "main_data.hdf5",
           "relative_str": "root/pend/play-v0"}[which]
    ds = load_dataset(arg, root=root / "elsewhere")
    assert_same_episodes(ds.episodes, episodes)
    assert ds.path == path
    assert ds.subtask_names == ("swing", "balance")


def test_minari_reads_what_we_write_with_reset_padded_infos(
    root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    episodes = make_episodes()
    write_default(root, episodes)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    assert DATASET_ID in minari.list_local_datasets()
    assert "pend" in minari.namespace.list_local_namespaces()
    ds = minari.load_dataset(DATASET_ID)
    assert ds.total_episodes == 3 and ds.total_steps == 18
    ep = next(iter(ds.iterate_episodes([1])))
    np.testing.assert_array_equal(ep.observations, episodes[1].observations)
    # infos follow Minari's T + 1 layout: the reset entry (a -1 filler) comes first
    assert ep.infos["subtask"].shape == (7,)
    assert ep.infos["subtask"][0] == -1
    np.testing.assert_array_equal(ep.infos["subtask"][1:], episodes[1].subtasks)
    assert ep.infos["extras"]["progress"].shape == (7, 2)
    np.testing.assert_array_equal(ep.infos["extras"]["progress"][0], [-1.0, -1.0])
    # the reset seed is Minari's own episode seed (absent where the episode has none)
    seeds = [m.get("seed") for m in ds.storage.get_episode_metadata([0, 1, 2])]
    assert seeds == [1000, 1001, None]
    env = ds.recover_environment()
    assert env.unwrapped.g == 9.81
    env.close()


def test_dataset_root_env_var_and_cwd_default(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    assert dataset_root() == tmp_path / "data" / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "shared"))
    assert dataset_root() == tmp_path / "shared"


def test_default_root_is_used_when_root_is_none(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    path = write_dataset("pend/default-v0", make_episodes(), "Pendulum-v1")
    assert path == tmp_path / "data" / "minari" / "pend" / "default-v0"
    assert load_dataset("pend/default-v0").num_steps == 18
    assert list_local_datasets() == ["pend/default-v0"]
    assert "MINARI_DATASETS_PATH" not in os.environ  # restored after the write


def test_list_local_datasets_and_not_found(root: Path) -> None:
    assert list_local_datasets(root) == []
    write_default(root)
    write_dataset("solo-v2", make_episodes(lengths=(2,)), "Pendulum-v1", root=root)
    assert list_local_datasets(root) == ["pend/play-v0", "solo-v2"]
    assert load_dataset("solo-v2", root=root).num_steps == 2
    with pytest.raises(DatasetNotFoundError, match=r"dataset 'pend/other-v0' not found under") as e:
        load_dataset("pend/other-v0", root=root)
    assert isinstance(e.value, FileNotFoundError)
    with pytest.raises(FileNotFoundError, match="no Minari dataset there"):
        load_dataset(root / "nowhere")


# ---------------------------------------------------------------------------- names from env

TINY_ENV_SOURCE = '''
import gymnasium as gym
import numpy as np


class TinyEnv(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    feature_names = ("x", "y")
    subtasks = ("left", "right", "stay")

    def __init__(self, scale=1.0):
        self.scale = scale

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, False, False, {}
'''


@pytest.fixture(scope="module")
def tiny_env_id(tmp_path_factory: pytest.TempPathFactory) -> str:
    folder = tmp_path_factory.mktemp("tiny_env")
    (folder / "skilltree_test_tiny_env.py").write_text(TINY_ENV_SOURCE)
    sys.path.insert(0, str(folder))
    env_id = "SkilltreeTestTiny-v0"
    if env_id not in gym.registry:
        gym.register(env_id, entry_point="skilltree_test_tiny_env:TinyEnv")
    yield env_id
    sys.path.remove(str(folder))


def test_names_come_from_the_env_when_not_given(root: Path, tiny_env_id: str) -> None:
    ep = Episode(np.zeros((4, 2), np.float32), np.zeros((3, 1), np.float32),
                 np.zeros(3, np.float32), np.zeros(3, bool), np.array([0, 0, 1], bool),
                 subtasks=np.array([2, -1, 0]))
    write_dataset("tiny/a-v0", [ep], tiny_env_id, {"scale": 2.0}, root=root)
    ds = load_dataset("tiny/a-v0", root=root)
    assert ds.feature_names == ("x", "y")
    assert ds.subtask_names == ("left", "right", "stay")
    assert ds.env_id == tiny_env_id and ds.env_kwargs == {"scale": 2.0}
    np.testing.assert_array_equal(ds.episodes[0].subtasks, [2, -1, 0])
    # a label beyond the env's 3 subtask names is refused before anything is written
    bad = dataclasses.replace(ep, subtasks=np.array([3, 0, 0]))
    with pytest.raises(DatasetError, match=r"episode 0: field 'subtasks': label 3 out of range"):
        write_dataset("tiny/b-v0", [bad], tiny_env_id, root=root)
    assert list_local_datasets(root) == ["tiny/a-v0"]


def test_unstorable_env_spec_is_refused(root: Path) -> None:
    class Inline(gym.Env):
        observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    if "SkilltreeTestInline-v0" not in gym.registry:
        gym.register("SkilltreeTestInline-v0", entry_point=Inline)
    with pytest.raises(DatasetError, match="cannot be stored as JSON .*string entry point"):
        write_dataset("pend/inline-v0", make_episodes(), "SkilltreeTestInline-v0", root=root)


# ------------------------------------------------------------------------ refused before write


def test_write_refuses_invalid_episodes_and_writes_nothing(root: Path) -> None:
    episodes = make_episodes()
    obs = episodes[1].observations.copy()
    obs[2, 1] = np.nan
    episodes[1] = dataclasses.replace(episodes[1], observations=obs)
    with pytest.raises(DatasetError) as e:
        write_default(root, episodes)
    assert str(e.value) == ("pend/play-v0 (before writing): episode 1: field 'observations': "
                            "contains NaN at step 2")
    assert not (root / "pend" / "play-v0").exists()
    wrong_dim = make_episodes(lengths=(4,))
    wrong_dim[0] = dataclasses.replace(wrong_dim[0], observations=np.zeros((5, 4), np.float32))
    with pytest.raises(DatasetError, match=r"episode 0: field 'observations': 4 features per "
                       r"step, expected 3 from the space"):
        write_dataset(DATASET_ID, wrong_dim, "Pendulum-v1", root=root)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"dataset_id": "pend/no-version"}, r"malformed dataset id"),
        ({"env_id": "NoSuchEnv-v0"}, r"gymnasium.make\('NoSuchEnv-v0'\) failed"),
        ({"env_kwargs": {"no_such_kwarg": 1}}, r"gymnasium.make\('Pendulum-v1'\) failed"),
        ({"extra_metadata": {"feature_names": ["a", "b"]}},
         r"field 'feature_names': 2 names for 3 observation features"),
        ({"extra_metadata": {"subtask_names": "swing"}}, r"must be a list of strings"),
        ({"extra_metadata": {"blob": object()}}, r"extra_metadata: object is not JSON"),
        ({"episodes": []}, r"no episodes"),
    ],
)
def test_write_refuses_bad_arguments(root: Path, kwargs: dict, message: str) -> None:
    args = {"dataset_id": DATASET_ID, "episodes": make_episodes(), "env_id": "Pendulum-v1",
            "env_kwargs": None, "root": root, **kwargs}
    with pytest.raises(DatasetError, match=message):
        write_dataset(**args)
    assert list_local_datasets(root) == []


# ----------------------------------------------------------------------------------- atomicity


@pytest.mark.parametrize("exc_type", [RuntimeError, KeyboardInterrupt])
def test_interrupted_write_is_never_visible_and_leaves_nothing(
    root: Path, monkeypatch: pytest.MonkeyPatch, exc_type: type[BaseException]
) -> None:
    real = minari.create_dataset_from_buffers
    seen = {}

    def write_then_fail(*args, **kwargs):
        real(*args, **kwargs)  # the whole dataset is on disk, in the temporary directory
        seen["visible"] = list_local_datasets(root)
        with pytest.raises(DatasetNotFoundError):
            load_dataset(DATASET_ID, root=root)
        raise exc_type("interrupted")

    monkeypatch.setattr(minari, "create_dataset_from_buffers", write_then_fail)
    with pytest.raises(exc_type, match="interrupted"):
        write_default(root)
    assert seen["visible"] == []
    assert not (root / "pend" / "play-v0").exists()
    leftovers = [p.name for p in (root / "pend").iterdir()] if (root / "pend").exists() else []
    assert not [n for n in leftovers if "play-v0" in n]


def test_replacing_a_dataset_keeps_the_old_one_readable_until_the_new_one_is_complete(
    root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    write_default(root, make_episodes(seed=0))
    real = minari.create_dataset_from_buffers
    during = {}

    def write_and_peek(*args, **kwargs):
        out = real(*args, **kwargs)
        during["num_steps"] = load_dataset(DATASET_ID, root=root).num_steps
        return out

    monkeypatch.setattr(minari, "create_dataset_from_buffers", write_and_peek)
    new = make_episodes(seed=1, lengths=(2, 3))
    write_default(root, new)
    assert during["num_steps"] == 18  # the old, complete dataset
    ds = load_dataset(DATASET_ID, root=root)
    assert_same_episodes(ds.episodes, new)
    assert sorted(p.name for p in (root / "pend").iterdir()) == [
        "namespace_metadata.json", "play-v0"]


def test_a_killed_writers_hidden_leftover_is_ignored(
    root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    leftover = root / "pend" / ".play-v0.abc123.tmp" / ".stage" / "pend" / "play-v0" / "data"
    leftover.mkdir(parents=True)
    (leftover / "metadata.json").write_text('{"dataset_id": "pend/play-v0", "total_ep')
    assert list_local_datasets(root) == []
    with pytest.raises(DatasetNotFoundError):
        load_dataset(DATASET_ID, root=root)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    assert minari.list_local_datasets() == {}
    monkeypatch.delenv("MINARI_DATASETS_PATH")
    write_default(root)
    assert list_local_datasets(root) == [DATASET_ID]


# ------------------------------------------------------------------------ damaged files refused


def replace_field(group: h5py.Group, name: str, data: np.ndarray) -> None:
    del group[name]
    group.create_dataset(name, data=data)


def load_error(root: Path, **kwargs) -> str:
    with pytest.raises(DatasetError) as e:
        load_dataset(DATASET_ID, root=root, **kwargs)
    message = str(e.value)
    assert "\n" not in message
    return message


@pytest.mark.parametrize(
    ("episode", "field", "index", "value", "problem"),
    [
        (1, "observations", (3, 0), np.nan, "contains NaN at step 3"),
        (2, "observations", (7, 2), -np.inf, "contains inf at step 7"),
        (2, "actions", (4, 0), np.inf, "contains inf at step 4"),
        (0, "rewards", (1,), np.nan, "contains NaN at step 1"),
    ],
)
def test_non_finite_values_are_refused(
    root: Path, episode: int, field: str, index: tuple, value: float, problem: str
) -> None:
    write_default(root)
    with h5py.File(root / "pend/play-v0/data/main_data.hdf5", "a") as f:
        f[f"episode_{episode}/{field}"][index] = value
    assert load_error(root) == f"{DATA_FILE}: episode {episode}: field '{field}': {problem}"


def test_nan_in_an_earlier_step_than_inf_reports_the_first_bad_step(root: Path) -> None:
    write_default(root)
    with h5py.File(DATA_FILE, "a") as f:
        f["episode_1/observations"][5, 0] = np.nan
        f["episode_1/observations"][2, 2] = np.inf
    assert load_error(root).endswith("episode 1: field 'observations': contains inf at step 2")


def test_wrong_shapes_are_refused_against_metadata_and_caller_spaces(root: Path) -> None:
    write_default(root)
    with h5py.File(DATA_FILE, "a") as f:
        replace_field(f["episode_0"], "observations", np.zeros((6, 4), np.float32))
    assert load_error(root) == (f"{DATA_FILE}: episode 0: field 'observations': step shape "
                                "(4,), expected (3,) from the space")

    write_default(root)
    with h5py.File(DATA_FILE, "a") as f:
        replace_field(f["episode_2"], "actions", np.zeros((7, 2), np.float32))
    assert load_error(root) == (f"{DATA_FILE}: episode 2: field 'actions': step shape (2,), "
                                "expected (1,) from the space")

    write_default(root)  # valid data, but the caller expects other spaces: the caller wins
    box4 = gym.spaces.Box(-1, 1, (4,), np.float32)
    assert load_error(root, observation_space=box4) == (
        f"{DATA_FILE}: episode 0: field 'observations': step shape (3,), expected (4,) from "
        "the space")
    box2 = gym.spaces.Box(-1, 1, (2,), np.float32)
    assert "field 'actions': step shape (1,), expected (2,)" in load_error(root,
                                                                          action_space=box2)


@pytest.mark.parametrize(
    ("field", "data", "problem"),
    [
        ("observations", np.zeros((6, 3), np.float32),
         "6 steps, expected 7 (one more than the 6 actions)"),
        ("observations", np.zeros((8, 3), np.float32),
         "8 steps, expected 7 (one more than the 6 actions)"),
        ("rewards", np.zeros(5, np.float32), "length 5, expected 6 (one per action)"),
        ("terminations", np.zeros(7, bool), "length 7, expected 6 (one per action)"),
        ("truncations", np.zeros(2, bool), "length 2, expected 6 (one per action)"),
    ],
)
def test_wrong_lengths_are_refused(root: Path, field: str, data: np.ndarray, problem: str) -> None:
    write_default(root)
    with h5py.File(DATA_FILE, "a") as f:
        replace_field(f["episode_1"], field, data)
    assert load_error(root) == f"{DATA_FILE}: episode 1: field '{field}': {problem}"


def test_empty_episode_is_refused(root: Path) -> None:
    write_default(root)
    with h5py.File(DATA_FILE, "a") as f:
        g = f["episode_2"]
        replace_field(g, "observations", np.zeros((1, 3), np.float32))
        replace_field(g, "actions", np.zeros((0, 1), np.float32))
        for name, dtype in (("rewards", np.float32), ("terminations", bool),
                            ("truncations", bool)):
            replace_field(g, name, np.zeros(0, dtype))
        del g["infos"]
    assert load_error(root) == f"{DATA_FILE}: episode 2: field 'actions': empty episode (0 actions)"


def test_missing_keys_are_refused(root: Path) -> None:
    write_default(root)
    with h5py.File(DATA_FILE, "a") as f:
        del f["episode_1/actions"]
    assert load_error(root) == f"{DATA_FILE}: episode 1: field 'actions': missing"

    write_default(root)
    with h5py.File(DATA_FILE, "a") as f:
        del f["episode_2"]
    assert load_error(root) == f"{DATA_FILE}: episode 2: group 'episode_2' missing"

    write_default(root)
    with h5py.File(DATA_FILE, "a") as f:
        replace_field(f["episode_0/infos"], "subtask", np.zeros(5, np.int64))
    assert load_error(root) == (f"{DATA_FILE}: episode 0: field 'infos/subtask': length 5, "
                                "expected 6 (reset entry + one per action)")


def test_truncated_file_is_refused(root: Path) -> None:
    write_default(root, make_episodes(lengths=(40,) * 6))
    data = Path(DATA_FILE).read_bytes()
    Path(DATA_FILE).write_bytes(data[: len(data) // 2])
    # the metadata alone still looks fine to Minari: the damage shows only when data is read
    assert minari.MinariDataset(root / "pend/play-v0/data").total_episodes == 6
    message = load_error(root)
    assert message.startswith(f"{DATA_FILE}: cannot open, truncated or corrupt (")
    assert "truncated file" in message


def test_truncation_hidden_from_the_superblock_names_the_episode(root: Path) -> None:
    """A cut that also rewrites the superblock's end-of-file address opens fine; HDF5 then
    fails on the first object past the cut, which must name the episode being read."""
    write_default(root, make_episodes(lengths=(40,) * 6))
    data = bytearray(Path(DATA_FILE).read_bytes())
    assert data[8] == 0  # superblock version 0: end-of-file address at bytes 40..48
    cut = int(len(data) * 0.95)
    data = data[:cut]
    data[40:48] = struct.pack("<Q", cut)
    Path(DATA_FILE).write_bytes(bytes(data))
    message = load_error(root)
    assert re.fullmatch(re.escape(DATA_FILE) + r": episode [1-5]: (field '\w+': )?unreadable, "
                        r"the file is truncated or corrupt \(.*\)", message), message


def test_corrupt_files_are_refused(root: Path) -> None:
    write_default(root)
    Path(DATA_FILE).write_bytes(b"this is not an hdf5 file" * 10)
    assert load_error(root).startswith(f"{DATA_FILE}: cannot open, truncated or corrupt (")

    write_default(root)
    Path(META_FILE).write_text('{"dataset_id": "pend/play-v0", "total_episodes": ')
    assert load_error(root).startswith(f"{META_FILE}: not valid JSON (")

    write_default(root)
    meta = json.loads(Path(META_FILE).read_text())
    meta["observation_space"] = '{"type": "NoSuchSpace"}'
    Path(META_FILE).write_text(json.dumps(meta))
    assert load_error(root).startswith(f"{META_FILE}: field 'observation_space': not a "
                                       "readable space")

    write_default(root)
    meta = json.loads(Path(META_FILE).read_text())
    meta["skilltree"]["feature_names"] = ["a", "b"]
    Path(META_FILE).write_text(json.dumps(meta))
    assert load_error(root) == (f"{META_FILE}: field 'skilltree.feature_names': 2 names for 3 "
                                "observation features")

    write_default(root)
    Path(DATA_FILE).unlink()
    assert load_error(root) == f"{DATA_FILE}: file not found"


# ---------------------------------------------------------------------------- dict observations


def write_dict_dataset(root: Path, monkeypatch: pytest.MonkeyPatch, bad_kettle: bool = False
                       ) -> list[dict]:
    """A FrankaKitchen-like dataset: observation + achieved/desired goals keyed by task."""
    box = lambda n: gym.spaces.Box(-10, 10, (n,), np.float64)  # noqa: E731
    goal = gym.spaces.Dict({"kettle": box(2), "microwave": box(1)})
    obs_space = gym.spaces.Dict({"observation": box(4), "achieved_goal": goal,
                                 "desired_goal": goal})
    act_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    rng = np.random.default_rng(3)
    raw, buffers = [], []
    for i, t in enumerate((4, 5)):
        obs = {
            "observation": rng.standard_normal((t + 1, 4)),
            "achieved_goal": {"kettle": rng.standard_normal((t + 1, 3 if bad_kettle else 2)),
                              "microwave": rng.standard_normal((t + 1, 1))},
            "desired_goal": {"kettle": np.tile([0.5, -0.25], (t + 1, 1)),
                             "microwave": np.full((t + 1, 1), -0.75)},
        }
        act = rng.uniform(-1, 1, (t, 2)).astype(np.float32)
        raw.append({"obs": obs, "act": act})
        buffers.append(minari.data_collector.EpisodeBuffer(
            id=i, observations=obs, actions=act, rewards=np.zeros(t),
            terminations=np.zeros(t, bool), truncations=np.arange(t) == t - 1))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Minari's reminder to name an evaluation env
        minari.create_dataset_from_buffers(
            "D4RL/kitchen/fake-v0", buffers, observation_space=obs_space,
            action_space=act_space, author="test", author_email="t@example.org",
            algorithm_name="random", code_permalink="none", description="fake kitchen")
    monkeypatch.delenv("MINARI_DATASETS_PATH")
    return raw


def test_dict_observations_are_flattened_with_obs_keys(
    root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    raw = write_dict_dataset(root, monkeypatch)
    ds = load_dataset("D4RL/kitchen/fake-v0", root=root)  # default obs_keys: ("observation",)
    assert ds.observation_dim == 4 and ds.action_dim == 2
    np.testing.assert_array_equal(ds.episodes[1].observations,
                                  raw[1]["obs"]["observation"].astype(np.float32))
    np.testing.assert_array_equal(ds.episodes[0].actions, raw[0]["act"])
    assert ds.feature_names == ("observation[0]", "observation[1]", "observation[2]",
                                "observation[3]")
    assert ds.env_id is None and ds.subtask_names is None
    assert ds.episodes[0].subtasks is None

    ds = load_dataset("D4RL/kitchen/fake-v0", root=root,
                      obs_keys=("observation", "desired_goal", "achieved_goal/microwave"))
    assert ds.observation_dim == 4 + 3 + 1
    ep = ds.episodes[0]
    np.testing.assert_array_equal(ep.observations[:, :4],
                                  raw[0]["obs"]["observation"].astype(np.float32))
    # a nested dict is concatenated in key order: kettle (2) then microwave (1)
    np.testing.assert_array_equal(ep.observations[0, 4:7], [0.5, -0.25, -0.75])
    np.testing.assert_array_equal(
        ep.observations[:, 7], raw[0]["obs"]["achieved_goal"]["microwave"][:, 0].astype(
            np.float32))
    assert ds.feature_names[3:] == ("observation[3]", "desired_goal/kettle[0]",
                                    "desired_goal/kettle[1]", "desired_goal/microwave[0]",
                                    "achieved_goal/microwave[0]")

    flat = gym.spaces.Box(-10, 10, (5,), np.float64)  # a caller's flattened space is checked too
    with pytest.raises(DatasetError, match=r"episode 0: field 'observations': 4 features per "
                       r"step, expected 5"):
        load_dataset("D4RL/kitchen/fake-v0", root=root, observation_space=flat)
    with pytest.raises(DatasetError, match=r"episode 0: field 'observations/desired_goal/oven': "
                       r"missing \(obs_keys entry\)"):
        load_dataset("D4RL/kitchen/fake-v0", root=root, obs_keys=("desired_goal/oven",))


def test_dict_observation_component_with_wrong_shape_is_named(
    root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    write_dict_dataset(root, monkeypatch, bad_kettle=True)
    with pytest.raises(DatasetError) as e:
        load_dataset("D4RL/kitchen/fake-v0", root=root)
    assert str(e.value) == ("root/D4RL/kitchen/fake-v0/data/main_data.hdf5: episode 0: field "
                            "'observations/achieved_goal/kettle': step shape (3,), expected (2,) "
                            "from the space")

