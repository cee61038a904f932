"""Parallel simulation (`skilltree.envs.parallel`): the same transitions as the serial batched env
with any number of workers, failures as one-line errors instead of hangs, no process left
behind."""

from __future__ import annotations

import importlib.util
import itertools
import multiprocessing
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from skilltree.config.presets import PRESETS
from skilltree.envs.factory import env_builder, make_env
from skilltree.envs.minikitchen import MKBL, BatchedMiniKitchen, sample_start_observations
from skilltree.envs.parallel import ParallelEnv, env_slices
from skilltree.errors import EnvWorkerError, SkillTreeError
from skilltree.rl.rollout import HierarchicalCollector, run_episodes

HORIZON = 25
"""Short episodes, so a few hundred steps hold many episode ends and resets."""


def mini_parallel(num_envs: int, seed: int, workers: int, **kwargs) -> ParallelEnv:
    """A MiniKitchen-MKBL `ParallelEnv`, also for one worker (`make_env` keeps 1 serial)."""
    preset = replace(PRESETS["minikitchen-mkbl"], max_episode_steps=HORIZON)
    make, seeding = env_builder(preset, seed)
    return ParallelEnv(make, num_envs, workers, seed, seeding, **kwargs)


def _running(pid: int) -> bool:
    """Whether process `pid` exists and is not a zombie (Linux /proc)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state not in ("Z", "X")


def _wait_gone(pids, timeout: float = 20.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(_running(p) for p in pids):
        time.sleep(0.05)
    return [p for p in pids if _running(p)]


def _script(env, steps: int = 300, seed: int = 0) -> list:
    """Everything the env returns over `steps` random steps: subtasks done at the start (some
    in order, some out of order), masked resets with and without a seed, a `get_state` /
    `set_state` round trip."""
    rng = np.random.default_rng(seed)
    n = env.num_envs
    out = [env.reset(seed=11)]
    start = sample_start_observations(rng, n)
    start[::2, 5] = 1.0  # microwave open: MKBL's first subtask, done at the first step
    start[1::3, 10] = 0.12  # light switch on: an MKBL subtask out of order
    out.append(env.reset_to_observations(start))
    saved = None
    for t in range(steps):
        if t == 100:
            saved = env.get_state()
        if t == 110:
            env.set_state(saved)  # rewind 10 steps: what follows repeats from step 100
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1.2, 1.2, (n, 3)))
        out += [obs, reward, terminated, truncated, sorted(info)]
        out += [info[key] for key in sorted(info)]
        ended = terminated | truncated
        if ended.any():
            seed_now = int(rng.integers(1000)) if t % 2 else None
            out.append(env.reset(seed=seed_now, mask=ended))
    out.append(env.get_state())
    return out


def _assert_same(a: list, b: list) -> None:
    assert len(a) == len(b)
    for i, (x, y) in enumerate(zip(a, b, strict=True)):
        if isinstance(x, dict):
            assert x.keys() == y.keys(), i
            _assert_same(list(x.values()), list(y.values()))
        elif isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, (i, x.dtype, y.dtype)
            assert np.array_equal(x, y), i
        else:
            assert x == y, i


@pytest.fixture(scope="module")
def serial_script() -> list:
    return _script(BatchedMiniKitchen(7, tasks=MKBL, max_episode_steps=HORIZON, seed=3))


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_same_transitions_as_the_serial_env(serial_script, workers) -> None:
    with mini_parallel(7, 3, workers) as env:
        assert env.workers == workers and env.num_envs == 7
        assert env.slices == env_slices(7, workers)
        got = _script(env)
    _assert_same(serial_script, got)
    rewards = np.concatenate([x for x in serial_script if isinstance(x, np.ndarray)
                              and x.dtype == np.float32 and x.shape == (7,)])
    truncations = [x for x in serial_script if isinstance(x, np.ndarray) and x.dtype == bool
                   and x.shape == (7,)]
    assert rewards.sum() > 0 and sum(int(x.sum()) for x in truncations) > 50  # a real test


def test_the_rollout_code_sees_the_same_transitions() -> None:
    """`HierarchicalCollector` (auto-reset) and `run_episodes`, unchanged, on 2 workers."""
    torch.manual_seed(0)
    decoder = torch.nn.Linear(13 + 2, 3)

    def decode(obs, z):
        return torch.tanh(decoder(torch.cat([obs, z], 1)))

    codebook = torch.randn(4, 2)

    def trace(env) -> list:
        rng = np.random.default_rng(5)

        def select(obs):
            return rng.integers(0, 4, len(obs))

        collector = HierarchicalCollector(env, decode, horizon=4, seed=9)
        out = []
        for _ in range(20):
            batch, episodes = collector.step(select, codebook)
            out += [batch.obs, batch.skill, batch.reward, batch.next_obs, batch.terminated,
                    batch.truncated, batch.n_steps]
            out += [(e.num_completed, e.length, e.terminated, tuple(e.subtask_done))
                    for e in episodes]
        evaluated = run_episodes(env, decode, codebook, select, 6, horizon=4, seed=2)
        return out + [(e.num_completed, e.length, e.episode_return) for e in evaluated]

    serial = trace(BatchedMiniKitchen(5, tasks=MKBL, max_episode_steps=HORIZON, seed=1))
    with mini_parallel(5, 1, 2) as env:
        _assert_same(serial, trace(env))


def test_make_env_workers() -> None:
    preset = PRESETS["minikitchen-mkbl"]
    assert isinstance(make_env(preset, 4, 0), BatchedMiniKitchen)
    with make_env(preset, 4, 0, workers=9) as env:  # at most one worker per env
        assert isinstance(env, ParallelEnv) and env.workers == 4
        assert env.subtasks == BatchedMiniKitchen(1).subtasks and env.obs_dim == 13
    with pytest.raises(ValueError, match="workers must be >= 1"):
        make_env(preset, 4, 0, workers=0)


def test_step_async_then_wait_is_step() -> None:
    actions = np.random.default_rng(0).uniform(-1, 1, (4, 3))
    serial = BatchedMiniKitchen(4, tasks=MKBL, max_episode_steps=HORIZON, seed=2)
    with mini_parallel(4, 2, 2) as env:
        env.step_async(actions)
        with pytest.raises(RuntimeError, match="pending"):
            env.reset()
        _assert_same(list(serial.step(actions)), list(env.step_wait()))
        with pytest.raises(RuntimeError, match="without a pending"):
            env.step_wait()
        with pytest.raises(ValueError, match="actions must have shape"):
            env.step(actions[:3])
        with pytest.raises(ValueError, match="mask must have shape"):
            env.reset(mask=np.ones(3, bool))


def test_a_killed_worker_is_a_one_line_error_not_a_hang() -> None:
    env = mini_parallel(7, 0, 2, timeout_s=60)
    env.step(np.zeros((7, 3)))
    pids = env.pids
    os.kill(pids[1], signal.SIGKILL)
    started = time.monotonic()
    with pytest.raises(EnvWorkerError) as caught:
        env.step(np.zeros((7, 3)))
    message = str(caught.value)
    assert message == "env worker 1 of 2 (envs 4-6) died: killed by SIGKILL (exit code -9)"
    assert time.monotonic() - started < 30  # noticed by its sentinel, not by the timeout
    assert _wait_gone(pids) == []  # the surviving worker was stopped too
    with pytest.raises(RuntimeError, match="closed"):
        env.step(np.zeros((7, 3)))


def test_a_raising_worker_names_the_exception() -> None:
    env = mini_parallel(7, 0, 2)
    actions = np.zeros((7, 3))
    actions[5, 0] = np.nan  # BatchedMiniKitchen refuses non-finite actions
    with pytest.raises(EnvWorkerError, match=r"^env worker 1 of 2 \(envs 4-6\) raised "
                                             r"ValueError: actions must be finite$") as caught:
        env.step(actions)
    assert "Traceback" in caught.value.worker_traceback
    assert _wait_gone(env.pids) == []


def test_a_worker_that_stops_answering_times_out() -> None:
    env = mini_parallel(4, 0, 2, timeout_s=1.0)
    os.kill(env.pids[0], signal.SIGSTOP)  # alive, but it never answers
    with pytest.raises(EnvWorkerError, match=r"^env worker 0 of 2 \(envs 0-1\) sent no reply "
                                             r"to 'step' within 1 s$"):
        env.step(np.zeros((4, 3)))
    assert _wait_gone(env.pids) == []


def test_a_paused_job_resumes_instead_of_timing_out(monkeypatch) -> None:
    """The clock jumps 10 minutes during one wait, as when the job (parent and workers) is
    stopped with Ctrl-Z and resumed with fg: the replies still count, nothing times out."""
    import time

    from skilltree.envs import parallel

    env = mini_parallel(4, 0, 2, timeout_s=5.0)
    expected = mini_parallel(4, 0, 2, timeout_s=60.0)
    readings = iter(range(10**6))
    monkeypatch.setattr(parallel, "_clock",
                        lambda: time.monotonic() + (600.0 if next(readings) >= 1 else 0.0))
    try:
        for _ in range(3):
            np.testing.assert_array_equal(env.step(np.zeros((4, 3)))[0],
                                          expected.step(np.zeros((4, 3)))[0])
    finally:
        env.close()
        expected.close()


def test_close_leaves_no_process() -> None:
    env = mini_parallel(6, 0, 3)
    pids = env.pids
    assert all(_running(p) for p in pids)
    env.close()
    env.close()  # idempotent
    assert _wait_gone(pids, timeout=1.0) == []
    assert not {p.pid for p in multiprocessing.active_children()} & set(pids)


@pytest.mark.parametrize("how", ["exit", "killed"])
def test_workers_end_with_their_parent(tmp_path, how) -> None:
    """At interpreter exit without `close()`, and when the parent is killed (the workers see
    their pipe close)."""
    script = tmp_path / "parent.py"
    script.write_text(textwrap.dedent(f"""
        import time
        from skilltree.config.presets import PRESETS
        from skilltree.envs.factory import make_env

        if __name__ == "__main__":
            env = make_env(PRESETS["minikitchen-mkbl"], 4, 0, workers=2)
            print(*env.pids, flush=True)
            if {how!r} == "killed":
                time.sleep(600)
    """))
    src = str(Path(__file__).resolve().parents[2])
    environ = {**os.environ, "PYTHONPATH": os.pathsep.join([src, os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                            env=environ)
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert len(pids) == 2
    if how == "killed":
        proc.kill()
    assert proc.wait(timeout=60) == (0 if how == "exit" else -signal.SIGKILL)
    assert _wait_gone(pids) == []


@pytest.mark.skipif(importlib.util.find_spec("gymnasium_robotics") is None,
                    reason="needs the `kitchen` extra")
def test_kitchen_same_transitions_with_two_workers() -> None:
    preset = replace(PRESETS["kitchen-mkbl"], max_episode_steps=12)

    def script(env) -> list:
        rng = np.random.default_rng(0)
        out = [env.reset(seed=4)]
        for t in range(30):
            obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, (2, 9)))
            out += [obs, reward, terminated, truncated, info]
            if t == 14:
                state = env.get_state()
                env.set_state(state)
                out += [state, env.reset_to_observations(obs)]
            if t == 20:
                out.append(env.reset_to_seeds(np.array([7, 9]), mask=np.array([False, True])))
            ended = terminated | truncated
            if ended.any():
                out.append(env.reset(seed=int(rng.integers(100)), mask=ended))
        return out

    serial = script(make_env(preset, 2, 1))
    with make_env(preset, 2, 1, workers=2) as env:
        _assert_same(serial, script(env))


def test_seeded_resets_need_a_family_seeded_per_env() -> None:
    with mini_parallel(2, 0, 2) as env, pytest.raises(SkillTreeError, match="reset_to_seeds"):
        env.reset_to_seeds(np.array([1, 2]))


def test_training_on_workers_equals_serial_and_resumes_after_a_dead_worker(tmp_path) -> None:
    """Stage 2's loop (`train`, unchanged) on 2 workers ends bitwise where the serial run ends;
    a worker killed mid-run ends it with `EnvWorkerError`, and resuming from the checkpoint
    ends there too."""
    from skilltree.checkpoint import CheckpointStore
    from skilltree.envs.minikitchen import FEATURE_NAMES
    from skilltree.models.skill_model import SkillModel, SkillModelConfig
    from skilltree.rl.sac import TrainConfig, train

    def model():
        torch.manual_seed(3)
        return SkillModel(SkillModelConfig(obs_dim=len(FEATURE_NAMES), act_dim=3, num_skills=4,
                                           prior_depth=3, feature_names=FEATURE_NAMES)).eval()

    cfg = TrainConfig(num_envs=3, total_env_steps=360, warmup_transitions=6,
                      checkpoint_every=180, eval_every=10**9, eval_episodes=3, log_every=90,
                      batch_size=16, critic_hidden=32, critic_layers=2, critic_embed_dim=8,
                      critic_code_hidden=8, num_threads=1)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        a = train(cfg, model(), lambda n, s: BatchedMiniKitchen(n, tasks=MKBL, seed=s,
                                                                  max_episode_steps=HORIZON),
                  tmp_path / "a", progress=False)
        made = []

        def killing(n, s):
            env = mini_parallel(n, s, 2)
            made.append(env)
            if len(made) == 1:  # the training env: worker 1 dies at env step 270 of 360
                step, calls = env.step, itertools.count()

                def step_then_kill(actions):
                    if next(calls) == 90:
                        os.kill(env.pids[1], signal.SIGKILL)
                    return step(actions)

                env.step = step_then_kill
            return env

        with pytest.raises(EnvWorkerError, match=r"env worker 1 of 2 \(env 2\) died"):
            train(cfg, model(), killing, tmp_path / "b", progress=False)
        assert _wait_gone([p for env in made for p in env.pids]) == []
        steps = CheckpointStore(tmp_path / "b" / "checkpoints" / "train").load().meta["loop"]
        assert steps["steps"] == 180
        b = train(cfg, model(), lambda n, s: mini_parallel(n, s, 2), tmp_path / "b",
                  resume=True, progress=False)
    finally:
        torch.set_num_threads(threads)
    assert a["eval"] == b["eval"] and a["updates"] == b["updates"]
    sa = CheckpointStore(tmp_path / "a" / "checkpoints" / "train").load().tensors
    sb = CheckpointStore(tmp_path / "b" / "checkpoints" / "train").load().tensors
    assert sa.keys() == sb.keys()
    for key in sa:
        assert torch.equal(sa[key], sb[key]), key
