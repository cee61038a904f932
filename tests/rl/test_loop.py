"""The online loop shared by Stage 2 and the RL baselines (`skilltree.rl.loop`): update cadence
and `keep_best` model selection, with a scripted learner and scripted evaluations. Exact resume
is tested with real learners in tests/rl/test_sac.py and tests/baselines/test_online_resume.py."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from skilltree.checkpoint import CheckpointStore, CheckpointWarning
from skilltree.envs.minikitchen import BatchedMiniKitchen
from skilltree.rl import loop
from skilltree.rl.sac import TrainConfig
from skilltree.runs import RunDir


class _CountingLearner:
    """A learner whose 'policy' is the number of updates it has made (scripted evaluations)."""

    horizon, warmup_mode, train_mode, eval_modes = 10, "w", "t", {"": "s", "greedy": "g"}

    def __init__(self) -> None:
        self.updates = 0

    def decode(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return torch.zeros(len(obs), 3)

    def selector(self, mode, num_envs, rng):
        return (lambda obs: np.zeros(len(obs), dtype=np.int64)), torch.zeros(1, 2)

    def store(self, batch, codebook) -> None:
        pass

    def learn(self, batch_size: int) -> dict[str, float]:
        self.updates += 1
        return {}

    def policy_state(self) -> dict[str, torch.Tensor]:
        return {"updates": torch.tensor(self.updates)}

    def load_policy_state(self, state) -> None:
        self.updates = int(state["updates"])

    def save(self, ckpt) -> None:
        ckpt.meta["counter"] = self.updates

    def load(self, ckpt) -> None:
        self.updates = ckpt.meta["counter"]


@pytest.mark.parametrize("keep_best", [True, False])
def test_train_online_keeps_the_best_evaluated_policy(tmp_path, monkeypatch, keep_best) -> None:
    scores = iter([9.0, 1.0, 3.0, 2.0])  # evaluations at env steps 0 (not a candidate), 560, ...
    seen = []

    def scripted(learner, env, episodes, seed):
        seen.append(learner.updates)
        acs = next(scores)
        return {"": {"acs_mean": acs}, "greedy": {"acs_mean": acs - 1.0}}

    monkeypatch.setattr(loop, "evaluate_modes", scripted)
    cfg = TrainConfig(num_envs=2, total_env_steps=1680, eval_every=560, warmup_transitions=0,
                      log_every=560, keep_best=keep_best)
    learner = _CountingLearner()
    out = loop.train_online(learner, cfg, lambda n, s: BatchedMiniKitchen(n, seed=s),
                            RunDir(tmp_path / "run"), progress=False)
    assert seen == [0, 56, 112, 168]  # one update per transition, 2 envs x 28 per 560 steps
    assert out["eval_last"][""]["acs_mean"] == 2.0
    if keep_best:
        assert out["selected_step"] == 1120 and out["eval"][""]["acs_mean"] == 3.0
        assert learner.updates == 112  # the learner holds the selected policy
    else:
        assert out["selected_step"] == 1680 and learner.updates == 168


def test_resume_skips_a_truncated_newest_checkpoint(tmp_path, monkeypatch) -> None:
    """The newest checkpoint cut short on disk: resume warns naming the file, continues from
    the one before, and ends as the uninterrupted run did."""

    def scripted(learner, env, episodes, seed):  # a score that depends on the training so far
        return {"": {"acs_mean": float(learner.updates % 7)}}

    monkeypatch.setattr(loop, "evaluate_modes", scripted)
    cfg = TrainConfig(num_envs=2, total_env_steps=1680, eval_every=560, checkpoint_every=560,
                      warmup_transitions=0, log_every=560)

    def factory(n, s):
        return BatchedMiniKitchen(n, seed=s)

    run = RunDir(tmp_path / "run")
    full = loop.train_online(_CountingLearner(), cfg, factory, run, progress=False)
    store = CheckpointStore(run.checkpoints / "train")
    assert store.steps() == [1120, 1680]
    newest = store.path(1680) / "tensors.safetensors"
    newest.write_bytes(newest.read_bytes()[:100])
    learner = _CountingLearner()
    with pytest.warns(CheckpointWarning, match=str(newest)):
        again = loop.train_online(learner, cfg, factory, run, progress=False, resume=True)
    for key in ("env_steps", "transitions", "updates", "eval", "eval_last", "selected_step"):
        assert again[key] == full[key], key
    assert store.steps() == [1120, 1680] and store.load().step == 1680  # rewritten whole
