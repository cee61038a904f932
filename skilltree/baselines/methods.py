"""Each baseline's stages: SPiRL, VQ-SPiRL, BC+SAC and CART, and `execute`, which runs one.

Every method makes sure the play data exists, trains its own models in its run directory (each
stage marked done under its fingerprint and skipped when done), evaluates its policies with
`evaluate_and_write` and knows how to rebuild those policies from a finished directory
(`FINISHED_POLICIES`, for `evaluate_baseline_run`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, replace
from typing import Any

import numpy as np
import torch

from skilltree import protocol
from skilltree.baselines.bc_sac import bc_sac_train_config, fit_bc, identity_decode
from skilltree.baselines.cart import CartPolicy, fit_cart, record_teacher
from skilltree.baselines.context import (
    BaselineRun,
    EvalPolicy,
    evaluate_and_write,
    gaussian_selector,
    make_run,
    play_data,
)
from skilltree.baselines.spirl import (
    ActionReplay,
    ContinuousLearner,
    ContinuousSelector,
    SpirlSkillModel,
    SquashedGaussianSAC,
    gaussian_act,
    load_policy,
    pretrain_spirl,
    save_policy,
    spirl_train_config,
)
from skilltree.baselines.vq_spirl import VQ_EVAL_MODES, MLPSkillPrior, fit_mlp_prior
from skilltree.config.baselines import TITLES
from skilltree.config.train import method_train_config
from skilltree.distill import DistilledTree
from skilltree.distill.variants import fit_paper_trees
from skilltree.io import read_json, write_json
from skilltree.models.skill_model import SkillModel
from skilltree.pipeline import run_pretrain
from skilltree.pipeline.rollouts import rollout_high_level
from skilltree.pretrain import FINAL_MODEL_NAME
from skilltree.rl.loop import evaluate_modes, log_eval, train_online
from skilltree.rl.replay import ReplayBuffer
from skilltree.rl.rollout import Selector, tree_selector
from skilltree.rl.sac import SkillSAC, SkillSACLearner
from skilltree.runs import MetricsLogger, RunDir
from skilltree.seeding import seed_everything
from skilltree.tensorfiles import load_tensors, save_tensors
from skilltree.threads import torch_threads


def execute(run: BaselineRun) -> dict[str, Any]:
    """Train and evaluate `run` under its directory's lock; a run already evaluated under the
    same fingerprint only re-reads its results. Returns them plus ``run_dir``, ``skipped``
    and the per-stage reports of this call."""
    with run.run_dir.lock(), torch_threads(run.bcfg.num_threads):
        run.run_dir.create()
        write_json(run.run_dir.file("config.json"), run.cfg.to_dict())
        write_json(run.run_dir.file("baseline.json"),
                   {"method": run.name, "title": TITLES[run.name], "baselines": asdict(run.bcfg),
                    "skilltree_run_dir": str(run.base.run_dir_path)})
        if run.done("evaluate"):
            results = read_json(run.run_dir.file("results.json"))
            return {**results, "run_dir": str(run.run_dir.path), "skipped": True}
        reports = TRAINERS[run.name](run)
        return {**read_json(run.run_dir.file("results.json")), "run_dir": str(run.run_dir.path),
                "skipped": False, "reports": reports}


# -- spirl ---------------------------------------------------------------------------------------
def _spirl_paths(run_dir: RunDir) -> tuple[Any, Any]:
    return run_dir.checkpoints / "spirl_skill_model", run_dir.checkpoints / "spirl_policy"


def _spirl_pretrained(run: BaselineRun, data: Any) -> SpirlSkillModel:
    model_path, _ = _spirl_paths(run.run_dir)
    if run.done("spirl_pretrain") or run.reuse("spirl_pretrain"):
        return SpirlSkillModel.load(model_path)
    started = time.perf_counter()
    pcfg = replace(run.cfg.pretrain, seed=run.cfg.seed)
    model, summary = pretrain_spirl(pcfg, run.bcfg.spirl, data.episodes, data.feature_names,
                                    run.run_dir, progress=run.cfg.progress)
    model.save(model_path)
    write_json(run.run_dir.file("spirl_pretrain.json"), summary)
    run.mark("spirl_pretrain", started)
    return model


def _run_spirl(run: BaselineRun) -> dict[str, Any]:
    reports: dict[str, Any] = {}
    data = play_data(run)
    model = _spirl_pretrained(run, data)
    _, policy_path = _spirl_paths(run.run_dir)
    scfg = run.bcfg.spirl
    if not run.done("train"):
        started = time.perf_counter()
        tcfg = spirl_train_config(run.cfg.train, scfg, run.cfg.seed)
        seed_everything(tcfg.seed)
        agent = SquashedGaussianSAC(model.prior, model.normalize_obs, tcfg, scfg.action_range,
                                    prior=model.prior, seed=tcfg.seed + 4)
        replay = ActionReplay(tcfg.replay_capacity, model.config.obs_dim,
                              model.config.latent_dim, seed=tcfg.seed + 2)
        learner = ContinuousLearner(agent, model.decode, model.config.horizon, replay)
        reports["train"] = train_online(learner, tcfg, run.env, run.run_dir,
                                        progress=run.cfg.progress, resume=run.cfg.resume)
        save_policy(policy_path, agent.policy, scfg.action_range)
        write_json(run.run_dir.file("train.json"), reports["train"])
        run.mark("train", started)
    reports["evaluate"] = evaluate_and_write(run, _spirl_policies(run, model))
    return reports


def _spirl_policies(run: BaselineRun, model: SpirlSkillModel) -> list[EvalPolicy]:
    policy, scale, _ = load_policy(_spirl_paths(run.run_dir)[1])
    seed = run.cfg.evaluate.start_seed(run.cfg.seed)
    h = model.config.horizon
    return [
        ("SPiRL", gaussian_selector(policy, model.normalize_obs, scale, "sample", seed),
         model.decode, h, None),
        ("SPiRL (deterministic)",
         gaussian_selector(policy, model.normalize_obs, scale, "deterministic", seed),
         model.decode, h, None),
    ]


# -- vq-spirl ------------------------------------------------------------------------------------
def _vq_skill_model(run: BaselineRun) -> tuple[Any, str]:
    """SkillTree's Stage-1 model: from the SkillTree run directory if it finished there under
    this configuration, else trained in the baseline's directory by the pipeline's stage."""
    fp = run.cfg.stage_fingerprint("pretrain")  # independent of the run directory's name
    source = RunDir(run.base.run_dir_path)
    if not source.is_done("pretrain", fp):
        source = run.run_dir
        if not source.is_done("pretrain", fp):
            run_pretrain(run.cfg)
    return SkillModel.load(source.checkpoints / FINAL_MODEL_NAME).eval(), str(source.path)


def _vq_spirl_paths(run_dir: RunDir) -> tuple[Any, Any, Any]:
    ck = run_dir.checkpoints
    return ck / "vq_spirl_prior", ck / "vq_spirl_policy", ck / "vq_spirl_codebook.safetensors"


def vq_spirl_nets(run_dir: RunDir) -> tuple[MLPSkillPrior, MLPSkillPrior, torch.Tensor]:
    """A trained VQ-SPiRL run's prior, policy and the codebook its policy acts with."""
    prior_path, policy_path, codebook_path = _vq_spirl_paths(run_dir)
    return (MLPSkillPrior.load(prior_path), MLPSkillPrior.load(policy_path),
            load_tensors(codebook_path)["codebook"])


def vq_spirl_skill_model(run_dir: RunDir) -> SkillModel:
    """The skill model a finished VQ-SPiRL run reused (the SkillTree run's Stage 1), in eval
    mode."""
    source = RunDir(read_json(run_dir.file("prior.json"))["skills_from"])
    return SkillModel.load(source.checkpoints / FINAL_MODEL_NAME).eval()


def _run_vq_spirl(run: BaselineRun) -> dict[str, Any]:
    reports: dict[str, Any] = {}
    data = play_data(run)
    model, source = _vq_skill_model(run)
    reports["skills_from"] = source
    prior_path, policy_path, codebook_path = _vq_spirl_paths(run.run_dir)
    vcfg = run.bcfg.vq_spirl
    if not run.done("prior"):
        started = time.perf_counter()
        prior, report = fit_mlp_prior(model, data.episodes, vcfg,
                                      replace(run.cfg.pretrain, seed=run.cfg.seed), run.run_dir,
                                      seed=run.cfg.seed)
        prior.save(prior_path)
        write_json(run.run_dir.file("prior.json"), {**report, "skills_from": source})
        reports["prior"] = report
        run.mark("prior", started)
    prior = MLPSkillPrior.load(prior_path)
    if not run.done("train"):
        started = time.perf_counter()
        tcfg = method_train_config(run.cfg.train, vcfg.sac, delta=vcfg.delta, seed=run.cfg.seed)
        seed_everything(tcfg.seed)
        agent = SkillSAC(model, tcfg, prior=prior)
        replay = ReplayBuffer(tcfg.replay_capacity, model.config.obs_dim, seed=tcfg.seed + 2)
        learner = SkillSACLearner(agent, model.decode, model.config.horizon, replay,
                                  VQ_EVAL_MODES)
        reports["train"] = train_online(learner, tcfg, run.env, run.run_dir,
                                        progress=run.cfg.progress, resume=run.cfg.resume)
        agent.policy.save(policy_path)
        save_tensors(codebook_path, {"codebook": agent.codebook.detach()})
        write_json(run.run_dir.file("train.json"), {**reports["train"], "skills_from": source})
        run.mark("train", started)
    if vcfg.distill and not run.done("distill"):
        reports["distill"] = _distill_vq_spirl(run, model)
    policies, missing = _vq_spirl_policies(run, model), _vq_spirl_unavailable(run)
    reports["evaluate"] = evaluate_and_write(run, policies, missing)
    return reports


VQ_TREE_ROWS = {"D": "VQ-SPiRL D (ours: distilled)", "DC+D": "VQ-SPiRL DC+D (ours: distilled)"}
"""Row name of each of the paper's trees fitted to VQ-SPiRL's policy."""


def _vq_tree_path(run_dir: RunDir, tree: str) -> Any:
    return run_dir.checkpoints / f"vq_spirl_{tree.lower().replace('+', '')}.json"


def _distill_vq_spirl(run: BaselineRun, model: Any) -> dict[str, Any]:
    """SkillTree's Stage 3 on the VQ-SPiRL policy: the same roll-out seed, the paper's D and
    DC+D settings; distill.json lists each tree or why it is unavailable."""
    started = time.perf_counter()
    _, net, codebook = vq_spirl_nets(run.run_dir)
    dcfg = replace(run.cfg.distill, seed=run.cfg.seed)
    data = rollout_high_level(run.cfg, model, net, codebook, dcfg.episodes,
                              run.cfg.seed + protocol.DISTILL_OFFSET)
    names = list(model.config.feature_names
                 or [f"x{i}" for i in range(model.config.obs_dim)])
    out: dict[str, Any] = {"rollout_acs_mean": float(np.mean(data.completed)), "trees": {}}
    for fitted in fit_paper_trees(data, names, [f"skill {k}" for k in range(len(codebook))],
                                  dcfg):
        path = _vq_tree_path(run.run_dir, fitted.spec.name)
        if fitted.tree is None:
            path.unlink(missing_ok=True)
        else:
            fitted.tree.save(path)
        out["trees"][fitted.spec.name] = fitted.report
    write_json(run.run_dir.file("distill.json"), out)
    run.mark("distill", started)
    return out


def _vq_tree_reports(run: BaselineRun) -> dict[str, dict[str, Any]]:
    """distill.json's report of each distilled tree by paper name (an unavailable one says
    why); empty when `baselines.vq_spirl.distill` is off or the run predates it."""
    path = run.run_dir.file("distill.json")
    if not run.bcfg.vq_spirl.distill or not path.exists():
        return {}
    return read_json(path)["trees"]


def _vq_spirl_unavailable(run: BaselineRun) -> list[tuple[str, str]]:
    return [(VQ_TREE_ROWS[name], str(report["unavailable"]))
            for name, report in _vq_tree_reports(run).items() if report.get("unavailable")]


def _vq_spirl_policies(run: BaselineRun, model: Any) -> list[EvalPolicy]:
    prior, policy, codebook = vq_spirl_nets(run.run_dir)
    seed = run.cfg.evaluate.start_seed(run.cfg.seed)
    h = model.config.horizon

    def discrete(net: MLPSkillPrior, routing: str, cb: torch.Tensor):
        return lambda n: (tree_selector(net, model.normalize_obs, routing,
                                        np.random.default_rng(seed)), cb)

    rows: list[EvalPolicy] = [
        ("VQ-SPiRL prior (reference)", discrete(prior, "sample", model.codebook.detach()),
         model.decode, h, None),
        ("VQ-SPiRL", discrete(policy, "sample", codebook), model.decode, h, None),
        ("VQ-SPiRL (greedy)", discrete(policy, "argmax", codebook), model.decode, h, None),
    ]
    for name, report in _vq_tree_reports(run).items():
        if not report.get("unavailable"):
            tree = DistilledTree.load(_vq_tree_path(run.run_dir, name))
            rows.append((VQ_TREE_ROWS[name], lambda n, t=tree: (t.predict, codebook),
                         model.decode, h, tree.n_leaves))
    return rows


# -- bc-sac --------------------------------------------------------------------------------------
def _bc_sac_paths(run_dir: RunDir) -> tuple[Any, Any]:
    return run_dir.checkpoints / "bc_policy", run_dir.checkpoints / "bc_sac_policy"


def _run_bc_sac(run: BaselineRun) -> dict[str, Any]:
    reports: dict[str, Any] = {}
    data = play_data(run)
    bc_path, policy_path = _bc_sac_paths(run.run_dir)
    bcfg = run.bcfg.bc_sac
    if not run.done("bc") and not run.reuse("bc"):
        started = time.perf_counter()
        policy, normalizer, report = fit_bc(data.episodes, bcfg, run.cfg.pretrain.val_fraction,
                                            run.cfg.seed, run.run_dir)
        save_policy(bc_path, policy, 1.0, normalizer)
        write_json(run.run_dir.file("bc.json"), report)
        reports["bc"] = report
        run.mark("bc", started)
    bc_policy, _, normalizer = load_policy(bc_path)
    if not run.done("train"):
        started = time.perf_counter()
        tcfg = bc_sac_train_config(run.cfg.train, bcfg, bc_policy.out_dim, run.cfg.seed)
        seed_everything(tcfg.seed)
        agent = SquashedGaussianSAC(bc_policy, normalizer, tcfg, 1.0, prior=None,
                                    seed=tcfg.seed + 4)
        replay = ActionReplay(tcfg.replay_capacity, bc_policy.in_dim, bc_policy.out_dim,
                              seed=tcfg.seed + 2)
        learner = ContinuousLearner(agent, identity_decode, 1, replay)
        reports["train"] = train_online(learner, tcfg, run.env, run.run_dir,
                                        progress=run.cfg.progress, resume=run.cfg.resume)
        save_policy(policy_path, agent.policy, 1.0, normalizer)
        write_json(run.run_dir.file("train.json"), reports["train"])
        run.mark("train", started)
    reports["evaluate"] = evaluate_and_write(run, _bc_sac_policies(run))
    return reports


def _bc_sac_policies(run: BaselineRun) -> list[EvalPolicy]:
    bc_path, policy_path = _bc_sac_paths(run.run_dir)
    bc_policy, _, bc_normalizer = load_policy(bc_path)
    policy, _, normalizer = load_policy(policy_path)
    seed = run.cfg.evaluate.start_seed(run.cfg.seed)
    return [
        ("BC (before SAC)",
         gaussian_selector(bc_policy, bc_normalizer, 1.0, "deterministic", seed),
         identity_decode, 1, None),
        ("BC+SAC", gaussian_selector(policy, normalizer, 1.0, "sample", seed),
         identity_decode, 1, None),
        ("BC+SAC (deterministic)",
         gaussian_selector(policy, normalizer, 1.0, "deterministic", seed), identity_decode, 1,
         None),
    ]


# -- cart ----------------------------------------------------------------------------------------
def _run_cart(run: BaselineRun) -> dict[str, Any]:
    reports: dict[str, Any] = {}
    teacher_run = make_run(run.base, run.bcfg, "spirl")
    if not teacher_run.done("train"):
        execute(teacher_run)
    teacher_model = SpirlSkillModel.load(_spirl_paths(teacher_run.run_dir)[0])
    teacher, scale, _ = load_policy(_spirl_paths(teacher_run.run_dir)[1])
    teacher_steps = int(read_json(teacher_run.run_dir.file("train.json"))["env_steps"])
    cart_path = run.run_dir.checkpoints / "cart.json"
    ccfg, cfg = run.bcfg.cart, run.cfg
    if not run.done("cart"):
        started = time.perf_counter()
        seed = cfg.seed + protocol.DISTILL_OFFSET
        rng = np.random.default_rng(seed + 1)
        data = record_teacher(
            run.env(cfg.evaluate.num_envs, seed),
            lambda obs: gaussian_act(teacher, teacher_model.normalize_obs, scale, obs, "sample",
                                     rng),
            teacher_model.decode, teacher_model.config.horizon, ccfg.episodes, seed)
        save_tensors(run.run_dir.checkpoints / "cart_teacher_data.safetensors", {
            "states": data.states, "actions": data.actions,
            "trajectory_ids": data.trajectory_ids, "completed": data.completed})
        cart, report = fit_cart(data, ccfg, cfg.seed)
        cart.save(cart_path)
        report |= {"teacher_run_dir": str(teacher_run.run_dir.path),
                   "teacher_env_steps": teacher_steps, "imitation_env_steps": len(data.states)}
        # The curve point: Stage 2's in-training evaluation protocol, at the env steps behind it.
        tcfg = run.train_config(cfg.train)
        learner = _CartLearner(cart)
        eval_env = run.env(tcfg.num_envs, tcfg.seed + protocol.VALIDATION_ENV_OFFSET)
        result = evaluate_modes(learner, eval_env,
                                tcfg.eval_episodes, tcfg.seed + protocol.VALIDATION_OFFSET)
        with MetricsLogger(run.run_dir, "train") as logger:
            logger.truncate_after(-1)
            log_eval(logger, teacher_steps + len(data.states), result)
        report["eval"] = result
        write_json(run.run_dir.file("cart.json"), report)
        reports["cart"] = report
        run.mark("cart", started)
    reports["evaluate"] = evaluate_and_write(run, _cart_policies(run))
    return reports


def _cart_policies(run: BaselineRun) -> list[EvalPolicy]:
    cart = CartPolicy.load(run.run_dir.checkpoints / "cart.json")
    return [("CART", _CartLearner(cart).make_selector, identity_decode, 1, cart.n_leaves)]


class _CartLearner:
    """The CART acting on raw actions every env step, in the `OnlineLearner` evaluation shape."""

    decode = staticmethod(identity_decode)
    horizon = 1
    eval_modes = {"": "tree"}

    def __init__(self, cart: CartPolicy):
        self.cart = cart

    def make_selector(self, num_envs: int) -> tuple[Selector, torch.Tensor]:
        select = ContinuousSelector(self.cart.predict, num_envs, self.cart.n_outputs_)
        return select, select.table

    def selector(self, mode: str, num_envs: int, rng: np.random.Generator
                 ) -> tuple[Selector, torch.Tensor]:
        return self.make_selector(num_envs)


# -- re-evaluating a finished run -----------------------------------------------------------------
def _finished_spirl_policies(run: BaselineRun) -> list[EvalPolicy]:
    return _spirl_policies(run, SpirlSkillModel.load(_spirl_paths(run.run_dir)[0]))


def _finished_vq_spirl_policies(run: BaselineRun) -> list[EvalPolicy]:
    return _vq_spirl_policies(run, vq_spirl_skill_model(run.run_dir))


# What `evaluate_baseline_run` rebuilds for each method: the runner's own row builders, fed the
# models a finished run left on disk (SPiRL's and VQ-SPiRL's skill models are not in the builder).
FINISHED_POLICIES: dict[str, Callable[[BaselineRun], list[EvalPolicy]]] = {
    "spirl": _finished_spirl_policies,
    "vq-spirl": _finished_vq_spirl_policies,
    "bc-sac": _bc_sac_policies,
    "cart": _cart_policies,
}


UNAVAILABLE_ROWS: dict[str, Callable[[BaselineRun], list[tuple[str, str]]]] = {
    "vq-spirl": _vq_spirl_unavailable,
}
"""The rows of a finished run that could not be made, as (name, why), for methods that have
such rows (`evaluate_baseline_run` shows them n/a as the run did)."""


TRAINERS: dict[str, Callable[[BaselineRun], dict[str, Any]]] = {
    "spirl": _run_spirl, "vq-spirl": _run_vq_spirl, "bc-sac": _run_bc_sac, "cart": _run_cart,
}
"""Each baseline's stages, in order, for `execute`."""
