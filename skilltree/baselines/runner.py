"""Run a baseline side by side with SkillTree: `run_baseline(cfg, name)`.

Every baseline uses the run's environment preset, dataset, seed, Stage-1 settings (`cfg.pretrain`:
windows, optimiser, steps), Stage-2 SAC settings and env-step budget (`cfg.train`, in particular
`total_env_steps`), and the same final evaluation (`evaluate_policy` on the start states of
`cfg.evaluate`, exactly as `skilltree evaluate`). What differs lives in `BaselineConfig`.

Run directory: ``<runs_root>/<SkillTree run name>-<baseline>`` (for example
``runs/minikitchen-mkbl-seed0-spirl``), with the pipeline's layout: ``config.json``,
``baseline.json`` (method and `BaselineConfig`), ``checkpoints/``, ``metrics.csv`` + ``tb/``
(every RL baseline logs ``eval/acs_mean`` over env steps of its RL stage, stage ``train``, from
step 0 = the initial policy), ``results.json`` (``rows`` of `PolicyResult.to_dict()`) and
``results.md``. Each stage writes ``<stage>.done.json`` with a fingerprint of what determines it;
a stage already done under the same fingerprint is skipped, so rerunning a finished baseline
only re-reads its results. An interrupted RL stage continues from its last checkpoint with
`--resume`: the RL stages run `skilltree.rl.loop.train_online`, Stage 2's own loop.

- ``spirl``: Gaussian skills + Gaussian prior (`pretrain_spirl`), then `SquashedGaussianSAC`
  over z with KL to the prior (delta 5, z = 2 tanh(u)).
- ``vq-spirl``: SkillTree's VQ skill model (REUSED from the SkillTree run directory
  ``cfg.run_dir_path`` when its pretrain stage finished under the same configuration, otherwise
  trained here by the pipeline's own `run_pretrain`), an MLP prior,
  `SkillSAC` with an MLP policy (delta 1.5).
- ``bc-sac``: `fit_bc`, then flat `SquashedGaussianSAC` without prior on raw actions.
- ``cart``: imitates the SPiRL agent of the SAME configuration and seed, REUSING the ``spirl``
  run directory (``<run name>-spirl``) when its RL stage is done there, otherwise running the
  whole ``spirl`` baseline first; it is RL-free itself. Its one ``eval/acs_mean`` point is logged
  at the env steps behind it (the teacher's RL budget plus the imitation roll-outs).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from skilltree import protocol
from skilltree.baselines.bc_sac import bc_sac_train_config, fit_bc, identity_decode
from skilltree.baselines.cart import CartPolicy, fit_cart, record_teacher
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
from skilltree.config import Config, config_from_dict
from skilltree.config.baselines import BASELINES, TITLES, BaselineConfig
from skilltree.config.run import validate_config
from skilltree.config.train import method_train_config, shared_train_fingerprint
from skilltree.envs.factory import load_play_data, make_env
from skilltree.errors import ArtifactError, SkillTreeError
from skilltree.evaluate import PolicyResult, evaluate_policy, results_table
from skilltree.fingerprint import fingerprint, fingerprint_fields
from skilltree.io import load_tensors, read_json, save_tensors, write_json, write_text
from skilltree.models.skill_model import SkillModel
from skilltree.pipeline import run_collect, run_pretrain
from skilltree.pretrain import FINAL_MODEL_NAME
from skilltree.rl.loop import evaluate_modes, log_eval, train_online
from skilltree.rl.replay import ReplayBuffer
from skilltree.rl.rollout import Selector, tree_selector
from skilltree.rl.sac import SkillSAC, SkillSACLearner, TrainConfig
from skilltree.runs import MetricsLogger, RunDir
from skilltree.seeding import seed_everything
from skilltree.threads import torch_threads


def baseline_config(cfg: Config) -> BaselineConfig:
    """The run's `baselines` section (presets and budgets fill it like every other section)."""
    return cfg.baselines


def baseline_run_name(cfg: Config, name: str) -> str:
    """The baseline's run directory name: the SkillTree run's name plus ``-<name>``."""
    return f"{cfg.run_dir_path.name}-{name}"


# -- one baseline run ----------------------------------------------------------------------------
@dataclass
class _Run:
    """A baseline's configuration, run directory and stage fingerprints."""

    cfg: Config
    """The run's Config with `run_name` pointing at the baseline's own directory."""
    base: Config
    """The Config as given (its run directory is the SkillTree run's)."""
    bcfg: BaselineConfig
    name: str
    run_dir: RunDir

    def fingerprint(self, stage: str) -> str:
        """Hash of what determines `stage` of this baseline (upstream stages included)."""
        cfg = self.cfg
        parts: dict[str, Any] = {
            "method": self.name, "stage": stage, "dataset": cfg.dataset_ref(), "seed": cfg.seed,
            "env": cfg.preset.name, "pretrain": fingerprint_fields(cfg.pretrain),
            "collect": None if cfg.dataset is not None else fingerprint_fields(cfg.collect),
            "section": _section(self.bcfg, self.name, stage),
        }
        if stage in ("train", "evaluate"):
            # only the budget and protocol: a baseline's learning settings are its own section's
            parts["train"] = shared_train_fingerprint(cfg.train)
        if stage == "evaluate":
            parts["evaluate"] = fingerprint_fields(cfg.evaluate)
        if self.name == "cart":
            parts["teacher"] = _make_run(self.base, self.bcfg, "spirl").fingerprint("train")
            parts["evaluate"] = fingerprint_fields(cfg.evaluate)
        return fingerprint(parts)

    def done(self, stage: str) -> bool:
        return self.run_dir.is_done(stage, self.fingerprint(stage))

    def mark(self, stage: str, started: float) -> None:
        self.run_dir.mark_done(stage, self.fingerprint(stage),
                               seconds=time.perf_counter() - started)

    def env(self, num_envs: int, seed: int) -> Any:
        return make_env(self.cfg.preset, num_envs, seed)

    def train_config(self, train: TrainConfig) -> TrainConfig:
        return replace(train, seed=self.cfg.seed)


_STAGE_FIELDS: dict[tuple[str, str], tuple[str, ...]] = {
    ("spirl", "spirl_pretrain"): ("kl_weight", "prior_hidden", "prior_layers",
                                  "prior_refit_steps", "prior_refit_lr"),
    ("vq-spirl", "prior"): ("prior_hidden", "prior_layers", "prior_steps", "prior_batch_size",
                            "prior_lr"),
    ("bc-sac", "bc"): ("hidden", "layers", "steps", "batch_size", "lr", "action_clip"),
}
"""The fields of a baseline's section that an early stage depends on (the rest only matter
later), so that changing, e.g., SPiRL's delta does not retrain its skills."""


def _section(bcfg: BaselineConfig, name: str, stage: str) -> dict[str, Any]:
    if name == "cart":
        # the teacher enters through its own fingerprint
        return {"cart": fingerprint_fields(bcfg.cart)}
    section = fingerprint_fields(getattr(bcfg, name.replace("-", "_")))
    keep = _STAGE_FIELDS.get((name, stage))
    return section if keep is None else {k: section[k] for k in keep}


def _make_run(cfg: Config, bcfg: BaselineConfig, name: str) -> _Run:
    bl_cfg = replace(cfg, run_name=baseline_run_name(cfg, name))
    return _Run(bl_cfg, cfg, bcfg, name, RunDir(bl_cfg.run_dir_path))


def baseline_fingerprint(cfg: Config, name: str, stage: str = "train") -> str:
    """The fingerprint under which baseline `name` of `cfg` marks `stage` done: what decides
    whether a finished stage is reused."""
    return _make_run(cfg, baseline_config(cfg), name).fingerprint(stage)


def run_baseline(cfg: Config, name: str, baselines: BaselineConfig | None = None
                 ) -> dict[str, Any]:
    """Train and evaluate baseline `name` (spirl, vq-spirl, bc-sac, cart) for `cfg`.

    `baselines` overrides `baseline_config(cfg)`. Returns the results (as written to
    ``results.json``) plus ``run_dir`` and the per-stage reports of this call.
    """
    key = name.lower().replace("_", "-")
    if key not in BASELINES:
        raise SkillTreeError(f"unknown baseline '{name}'; valid: {', '.join(BASELINES)}")
    bcfg = baselines if baselines is not None else baseline_config(cfg)
    validate_config(cfg)
    run = _make_run(cfg, bcfg, key)
    with run.run_dir.lock(), torch_threads(bcfg.num_threads):
        run.run_dir.create()
        write_json(run.run_dir.file("config.json"), run.cfg.to_dict())
        write_json(run.run_dir.file("baseline.json"),
                   {"method": key, "title": TITLES[key], "baselines": asdict(bcfg),
                    "skilltree_run_dir": str(cfg.run_dir_path)})
        if run.done("evaluate"):
            results = read_json(run.run_dir.file("results.json"))
            return {**results, "run_dir": str(run.run_dir.path), "skipped": True}
        reports = {"spirl": _run_spirl, "vq-spirl": _run_vq_spirl, "bc-sac": _run_bc_sac,
                   "cart": _run_cart}[key](run)
        return {**read_json(run.run_dir.file("results.json")), "run_dir": str(run.run_dir.path),
                "skipped": False, "reports": reports}


def evaluate_baseline_run(path: str | Path) -> list[PolicyResult]:
    """Re-run the final evaluation of the finished baseline run directory `path`, writing
    nothing: its rows as `run_baseline` computed them (on the same machine, equal), plus what
    later code adds to a `PolicyResult` (e.g. `out_of_order` for runs written before it).

    The run's own config.json and baseline.json say what to rebuild; the SkillTree run (VQ-SPiRL's
    skills) and the SPiRL teacher (CART) are found where that config puts them.
    """
    run_dir = RunDir(Path(path))
    for needed in ("config.json", "baseline.json"):
        if not run_dir.file(needed).exists():
            raise ArtifactError(f"{run_dir.file(needed)}: not found; is {path} a baseline run "
                                "directory?")
    meta = read_json(run_dir.file("baseline.json"))
    name = str(meta.get("method"))
    if name not in BASELINES:
        raise ArtifactError(f"{run_dir.file('baseline.json')}: field 'method' is {name!r}; "
                            f"valid: {', '.join(BASELINES)}")
    cfg = config_from_dict(read_json(run_dir.file("config.json")))
    base = replace(cfg, run_name=Path(meta["skilltree_run_dir"]).name)
    run = _Run(cfg, base, cfg.baselines, name, run_dir)
    last = "cart" if name == "cart" else "train"
    if not run_dir.done_marker(last).exists():
        raise ArtifactError(f"{run_dir.path}: the {name} baseline has not finished its '{last}' "
                            "stage; nothing to evaluate")
    policies = _POLICIES_OF_FINISHED_RUN[name](run)
    return _evaluation_rows(run, policies)


# -- shared steps ----------------------------------------------------------------------------------
def _dataset(run: _Run):
    """Make sure the play data exists (the pipeline's collect stage), then read it in the
    observation layout SkillTree's stages see (e.g. D4RL Kitchen data)."""
    if run.cfg.dataset is not None or not run.run_dir.is_done(
            "collect", run.cfg.stage_fingerprint("collect")):
        run_collect(run.cfg)
    return load_play_data(run.cfg.preset, run.cfg.dataset_ref())


EvalPolicy = tuple[str, Callable[[int], tuple[Selector, torch.Tensor]], Callable, int, int | None]
"""(name, make_selector(num_envs) -> (select, codebook), decode, horizon, leaves): one row of a
baseline's final table."""


def _evaluation_rows(run: _Run, policies: list[EvalPolicy]) -> list[PolicyResult]:
    """The final table's rows, as `skilltree evaluate` computes them: same env, start states,
    episodes."""
    cfg, ecfg = run.cfg, run.cfg.evaluate
    seed = ecfg.start_seed(cfg.seed)
    env = run.env(ecfg.num_envs, seed)
    rows: list[PolicyResult] = []
    for name, make_selector, decode, horizon, leaves in policies:
        select, codebook = make_selector(env.num_envs)
        rows.append(evaluate_policy(name, select, env, decode, codebook, cfg.preset.tasks,
                                    ecfg.episodes, seed, horizon, leaves))
    return rows


def _evaluate(run: _Run, policies: list[EvalPolicy]) -> dict[str, Any]:
    """Evaluate `policies`, write results.json and results.md and mark the stage."""
    started = time.perf_counter()
    cfg, ecfg = run.cfg, run.cfg.evaluate
    tasks = cfg.preset.tasks
    rows = _evaluation_rows(run, policies)
    title = f"{TITLES[run.name]}: {cfg.preset.env_id}: {' -> '.join(tasks)} (seed {cfg.seed})"
    results = {"method": run.name, "env": cfg.preset.env_id, "tasks": list(tasks),
               "seed": cfg.seed, "dataset_id": cfg.dataset_ref(), "episodes": ecfg.episodes,
               "rows": [r.to_dict() for r in rows]}
    write_json(run.run_dir.file("results.json"), results)
    write_text(run.run_dir.file("results.md"), results_table(rows, tasks, title))
    run.mark("evaluate", started)
    return results


def _gaussian_selector(policy: Any, normalize: Callable, scale: float, mode: str, seed: int
                       ) -> Callable[[int], tuple[Selector, torch.Tensor]]:
    def make(num_envs: int) -> tuple[Selector, torch.Tensor]:
        rng = np.random.default_rng(seed)
        select = ContinuousSelector(
            lambda obs: gaussian_act(policy, normalize, scale, obs, mode, rng), num_envs,
            policy.out_dim)
        return select, select.table
    return make


# -- spirl ---------------------------------------------------------------------------------------
def _spirl_paths(run_dir: RunDir) -> tuple[Any, Any]:
    return run_dir.checkpoints / "spirl_skill_model", run_dir.checkpoints / "spirl_policy"


def _spirl_pretrained(run: _Run, data: Any) -> SpirlSkillModel:
    model_path, _ = _spirl_paths(run.run_dir)
    if run.done("spirl_pretrain"):
        return SpirlSkillModel.load(model_path)
    started = time.perf_counter()
    pcfg = replace(run.cfg.pretrain, seed=run.cfg.seed)
    model, summary = pretrain_spirl(pcfg, run.bcfg.spirl, data.episodes, data.feature_names,
                                    run.run_dir, progress=run.cfg.progress)
    model.save(model_path)
    write_json(run.run_dir.file("spirl_pretrain.json"), summary)
    run.mark("spirl_pretrain", started)
    return model


def _run_spirl(run: _Run) -> dict[str, Any]:
    reports: dict[str, Any] = {}
    data = _dataset(run)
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
    reports["evaluate"] = _evaluate(run, _spirl_policies(run, model))
    return reports


def _spirl_policies(run: _Run, model: SpirlSkillModel) -> list[EvalPolicy]:
    policy, scale, _ = load_policy(_spirl_paths(run.run_dir)[1])
    seed = run.cfg.evaluate.start_seed(run.cfg.seed)
    h = model.config.horizon
    return [
        ("SPiRL", _gaussian_selector(policy, model.normalize_obs, scale, "sample", seed),
         model.decode, h, None),
        ("SPiRL (deterministic)",
         _gaussian_selector(policy, model.normalize_obs, scale, "deterministic", seed),
         model.decode, h, None),
    ]


# -- vq-spirl ------------------------------------------------------------------------------------
def _vq_skill_model(run: _Run) -> tuple[Any, str]:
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


def _run_vq_spirl(run: _Run) -> dict[str, Any]:
    reports: dict[str, Any] = {}
    data = _dataset(run)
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
    reports["evaluate"] = _evaluate(run, _vq_spirl_policies(run, model))
    return reports


def _vq_spirl_policies(run: _Run, model: Any) -> list[EvalPolicy]:
    prior_path, policy_path, codebook_path = _vq_spirl_paths(run.run_dir)
    prior, policy = MLPSkillPrior.load(prior_path), MLPSkillPrior.load(policy_path)
    codebook = load_tensors(codebook_path)["codebook"]
    seed = run.cfg.evaluate.start_seed(run.cfg.seed)
    h = model.config.horizon

    def discrete(net: MLPSkillPrior, routing: str, cb: torch.Tensor):
        return lambda n: (tree_selector(net, model.normalize_obs, routing,
                                        np.random.default_rng(seed)), cb)

    return [
        ("VQ-SPiRL prior (reference)", discrete(prior, "sample", model.codebook.detach()),
         model.decode, h, None),
        ("VQ-SPiRL", discrete(policy, "sample", codebook), model.decode, h, None),
        ("VQ-SPiRL (greedy)", discrete(policy, "argmax", codebook), model.decode, h, None),
    ]


# -- bc-sac --------------------------------------------------------------------------------------
def _bc_sac_paths(run_dir: RunDir) -> tuple[Any, Any]:
    return run_dir.checkpoints / "bc_policy", run_dir.checkpoints / "bc_sac_policy"


def _run_bc_sac(run: _Run) -> dict[str, Any]:
    reports: dict[str, Any] = {}
    data = _dataset(run)
    bc_path, policy_path = _bc_sac_paths(run.run_dir)
    bcfg = run.bcfg.bc_sac
    if not run.done("bc"):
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
    reports["evaluate"] = _evaluate(run, _bc_sac_policies(run))
    return reports


def _bc_sac_policies(run: _Run) -> list[EvalPolicy]:
    bc_path, policy_path = _bc_sac_paths(run.run_dir)
    bc_policy, _, bc_normalizer = load_policy(bc_path)
    policy, _, normalizer = load_policy(policy_path)
    seed = run.cfg.evaluate.start_seed(run.cfg.seed)
    return [
        ("BC (before SAC)",
         _gaussian_selector(bc_policy, bc_normalizer, 1.0, "deterministic", seed),
         identity_decode, 1, None),
        ("BC+SAC", _gaussian_selector(policy, normalizer, 1.0, "sample", seed),
         identity_decode, 1, None),
        ("BC+SAC (deterministic)",
         _gaussian_selector(policy, normalizer, 1.0, "deterministic", seed), identity_decode, 1,
         None),
    ]


# -- cart ----------------------------------------------------------------------------------------
def _run_cart(run: _Run) -> dict[str, Any]:
    reports: dict[str, Any] = {}
    teacher_run = _make_run(run.base, run.bcfg, "spirl")
    if not teacher_run.done("train"):
        run_baseline(run.base, "spirl", run.bcfg)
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
    reports["evaluate"] = _evaluate(run, _cart_policies(run))
    return reports


def _cart_policies(run: _Run) -> list[EvalPolicy]:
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
def _finished_spirl_policies(run: _Run) -> list[EvalPolicy]:
    return _spirl_policies(run, SpirlSkillModel.load(_spirl_paths(run.run_dir)[0]))


def _finished_vq_spirl_policies(run: _Run) -> list[EvalPolicy]:
    source = RunDir(read_json(run.run_dir.file("prior.json"))["skills_from"])
    return _vq_spirl_policies(run, SkillModel.load(source.checkpoints / FINAL_MODEL_NAME).eval())


# What `evaluate_baseline_run` rebuilds for each method: the runner's own row builders, fed the
# models a finished run left on disk (SPiRL's and VQ-SPiRL's skill models are not in the builder).
_POLICIES_OF_FINISHED_RUN: dict[str, Callable[[_Run], list[EvalPolicy]]] = {
    "spirl": _finished_spirl_policies,
    "vq-spirl": _finished_vq_spirl_policies,
    "bc-sac": _bc_sac_policies,
    "cart": _cart_policies,
}
