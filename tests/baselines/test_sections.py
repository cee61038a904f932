"""Every baseline learns from its own config section: SkillTree's tuned settings never reach it,
while the budget and protocol every method shares do."""

from __future__ import annotations

import pytest

from skilltree.baselines import BASELINES, baseline_fingerprint
from skilltree.baselines.bc_sac import bc_sac_train_config
from skilltree.baselines.spirl import spirl_train_config
from skilltree.config import build_config
from skilltree.config.sac import SACSettings
from skilltree.config.train import SHARED_TRAIN_FIELDS, TrainConfig, method_train_config

RL = ("spirl", "vq-spirl", "bc-sac")


def _fingerprints(overrides: dict) -> dict[str, str]:
    cfg = build_config("minikitchen-mkbl", "default", overrides)
    return {name: baseline_fingerprint(cfg, name, stage)
            for name in BASELINES for stage in ("train", "evaluate")
            if not (name == "cart" and stage == "train")}


@pytest.mark.parametrize("key, value", [("policy_lr", 1e-4), ("alpha_init", 0.5),
                                        ("critic_lr", 1e-3), ("updates_per_step", 2.0),
                                        ("critic_layer_norm", False), ("router_lr", 1e-2),
                                        ("delta", 3.0), ("codebook_radius", 0.1)])
def test_changing_skilltree_learning_settings_changes_no_baseline_fingerprint(key, value) -> None:
    assert _fingerprints({"train": {key: value}}) == _fingerprints({})


def test_a_shared_budget_changes_every_baseline_and_a_section_only_its_own() -> None:
    base = _fingerprints({})
    budget = _fingerprints({"train": {"total_env_steps": 10_000}})
    assert all(budget[k] != base[k] for k in base)
    own = _fingerprints({"baselines": {"spirl": {"sac": {"policy_lr": 1e-3}}}})
    changed = {k for k in base if own[k] != base[k]}
    # CART imitates the SPiRL agent, so its fingerprint follows the teacher's
    assert changed == {"spirl", "cart"}


def test_baseline_sections_start_from_the_authors_values() -> None:
    cfg = build_config("minikitchen-mkbl", "default", {})
    for name in ("spirl", "vq_spirl", "bc_sac"):
        sac = getattr(cfg.baselines, name).sac
        # the preset's choice for every method's critic size is applied; nothing else
        assert sac == SACSettings(critic_layers=2), name
    assert cfg.baselines.spirl.kl_weight == 5e-3  # measured: docs/results/spirl-prior-fit.md
    # SkillTree's own tuned preset values stay SkillTree's
    assert (cfg.train.policy_lr, cfg.train.alpha_init) == (3e-3, 0.1)
    spirl = spirl_train_config(cfg.train, cfg.baselines.spirl, cfg.seed)
    assert (spirl.policy_lr, spirl.alpha_init, spirl.delta, spirl.updates_per_step) == (
        3e-4, 1.0, 5.0, 1.0)
    assert spirl.critic_layer_norm and spirl.critic_layers == 2
    flat = bc_sac_train_config(cfg.train, cfg.baselines.bc_sac, 9, cfg.seed)
    assert (flat.policy_lr, flat.skill_horizon, flat.delta) == (3e-4, 1, 9.0)


def test_method_train_config_takes_exactly_the_shared_fields_from_the_run() -> None:
    run = TrainConfig(total_env_steps=7, num_envs=3, eval_every=5, eval_episodes=2, seed=11,
                      policy_lr=9e-3, alpha_init=0.3, codebook_lr=5e-2, router_lr=1e-5)
    out = method_train_config(run, SACSettings(policy_lr=2e-4), delta=4.0)
    for name in SHARED_TRAIN_FIELDS:
        assert getattr(out, name) == getattr(run, name), name
    assert (out.policy_lr, out.alpha_init, out.delta) == (2e-4, 1.0, 4.0)
    defaults = TrainConfig()
    assert (out.codebook_lr, out.router_lr) == (defaults.codebook_lr, defaults.router_lr)
