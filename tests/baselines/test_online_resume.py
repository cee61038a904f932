"""`train_online` (the RL stage of spirl, vq-spirl and bc-sac): a run killed after a checkpoint
and resumed ends bitwise where an uninterrupted one does."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from skilltree.baselines.bc_sac import identity_decode
from skilltree.baselines.spirl import (
    ActionReplay,
    ContinuousLearner,
    GaussianMLP,
    ObsNormalizer,
    SquashedGaussianSAC,
)
from skilltree.baselines.vq_spirl import VQ_EVAL_MODES, MLPSkillPrior
from skilltree.checkpoint import CheckpointStore
from skilltree.envs.minikitchen import BatchedMiniKitchen
from skilltree.errors import ArtifactError
from skilltree.models.skill_model import SkillModel, SkillModelConfig
from skilltree.rl.loop import train_online
from skilltree.rl.replay import ReplayBuffer
from skilltree.rl.sac import SkillSAC, SkillSACLearner, TrainConfig
from skilltree.runs import RunDir, read_metrics
from skilltree.seeding import seed_everything


def _discrete(cfg: TrainConfig) -> SkillSACLearner:
    seed_everything(cfg.seed)
    model = SkillModel(SkillModelConfig(obs_dim=13, act_dim=3, num_skills=4, prior_depth=2,
                                        decoder_layers=1, decoder_hidden=16)).eval()
    prior = MLPSkillPrior(13, 4, hidden=16, layers=1)
    agent = SkillSAC(model, cfg, prior=prior)
    return SkillSACLearner(agent, model.decode, 10, ReplayBuffer(10_000, 13, seed=cfg.seed + 2),
                           VQ_EVAL_MODES)


def _continuous(cfg: TrainConfig) -> ContinuousLearner:
    seed_everything(cfg.seed)
    policy = GaussianMLP(13, 3, hidden=16, layers=1)
    agent = SquashedGaussianSAC(policy, ObsNormalizer(13), cfg, 1.0, seed=cfg.seed + 4)
    return ContinuousLearner(agent, identity_decode, 1, ActionReplay(10_000, 13, 3, seed=2))


CASES = {
    # vq-spirl: 2 envs x 10-step skills; killed at 840 env steps, after the checkpoint and
    # the evaluation (a best policy) at 560
    "discrete": (_discrete, dict(skill_horizon=10, total_env_steps=1120, checkpoint_every=560,
                                 eval_every=560), 420),
    # bc-sac: flat, one env step per transition; killed at 300, after both at 200
    "continuous": (_continuous, dict(skill_horizon=1, total_env_steps=400, checkpoint_every=200,
                                     eval_every=200), 150),
}


@pytest.mark.parametrize("case", CASES)
def test_train_online_resume_equals_uninterrupted(tmp_path, case, kill_after) -> None:
    make, kw, kill_calls = CASES[case]
    cfg = TrainConfig(num_envs=2, batch_size=16, warmup_transitions=16, critic_hidden=16,
                      critic_layers=1, critic_embed_dim=8, critic_code_hidden=8,
                      eval_episodes=2, log_every=100, seed=3, updates_per_step=0.5, **kw)

    def factory(n, s):
        return BatchedMiniKitchen(n, seed=s)

    full = make(cfg)
    out_full = train_online(full, cfg, factory, RunDir(tmp_path / "full"), progress=False)

    killed_dir = RunDir(tmp_path / "killed")
    calls = {"n": 0}

    def killing_factory(n, s):  # only the training env (the first one built) is killed
        calls["n"] += 1
        return kill_after(factory(n, s), kill_calls) if calls["n"] == 1 else factory(n, s)

    with pytest.raises(kill_after.Killed):
        train_online(make(cfg), cfg, killing_factory, killed_dir, progress=False)
    assert CheckpointStore(killed_dir.checkpoints / "train").steps()  # killed after one
    resumed = make(cfg)
    out_resumed = train_online(resumed, cfg, factory, killed_dir, progress=False, resume=True)

    for key in ("env_steps", "transitions", "updates", "selected_step", "eval", "eval_last"):
        assert out_resumed[key] == out_full[key], key
    a, b = full.policy_state(), resumed.policy_state()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

    def rows(run):
        return [(r["step"], r["name"], r["value"]) for r in read_metrics(run / "metrics.csv")
                if r["name"] != "charts/env_steps_per_s"]

    assert rows(tmp_path / "killed") == rows(tmp_path / "full")

    other = TrainConfig(**{**cfg.__dict__, "batch_size": 8})
    with pytest.raises(ArtifactError, match="another train configuration"):
        train_online(make(other), other, factory, killed_dir, progress=False, resume=True)
    assert np.isfinite(out_full["wall_time_s"])
