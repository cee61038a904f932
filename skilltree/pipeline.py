"""The pipeline's stages as functions of one `Config`, shared by the CLI and `skilltree run`.

Each stage reads its inputs from the run directory (refusing ones that are missing or were made
under another configuration), writes its artifacts atomically, and marks itself done with the
fingerprint of the configuration it ran under. `run_run` chains the stages and skips each one
whose finished artifact already exists for the same configuration.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.console import Console

from skilltree.config import Config
from skilltree.errors import SkillTreeError
from skilltree.io import save_tensors, write_json, write_text
from skilltree.runs import RunDir

console = Console()
STAGES = ("collect", "pretrain", "train", "distill", "evaluate", "explain")
VARIANTS = (("D", "distilled_D"), ("DC+D", "distilled_DCD"))
"""The paper's two distilled trees: all roll-outs (D), and only the successful ones (DC+D)."""
DAGGER_VARIANT = ("DC+D+DAgger", "distilled_DCD_dagger")
"""Beyond the paper: DC+D refitted on the states its own roll-outs visit (`distill.dagger_rounds`
> 0), labelled by the policy."""


def variants(cfg: Config) -> tuple[tuple[str, str], ...]:
    """The distilled trees this configuration fits: (name, checkpoint slug), explained last."""
    return VARIANTS + ((DAGGER_VARIANT,) if cfg.distill.dagger_rounds > 0 else ())


# -- shared helpers -----------------------------------------------------------------------------
def _prepare(cfg: Config) -> RunDir:
    # Roll-outs run small batches where a second torch thread only adds contention (and thrashes
    # when the other core is busy); pretrain and train set their own configured thread count.
    torch.set_num_threads(1)
    run_dir = RunDir(cfg.run_dir_path).create()
    write_json(run_dir.file("config.json"), cfg.to_dict())
    return run_dir


def make_env(cfg: Config, num_envs: int, seed: int, play: bool = False,
             max_episode_steps: int | None = None) -> Any:
    """The batched environment of the preset's task (or its task-free play variant).

    `max_episode_steps` overrides the preset's horizon (the closed-loop check replays
    demonstrations longer than an evaluation episode on the play env)."""
    preset = cfg.preset
    tasks = () if play else preset.tasks
    steps = preset.max_episode_steps if max_episode_steps is None else int(max_episode_steps)
    if preset.family == "minikitchen":
        from skilltree.envs.minikitchen import BatchedMiniKitchen

        return BatchedMiniKitchen(num_envs, tasks=tasks, max_episode_steps=steps, seed=seed)
    if preset.family == "kitchen":
        try:
            from skilltree.envs.kitchen import BatchedKitchenEnv
        except ImportError as exc:
            raise SkillTreeError(
                f"--env {cfg.env} needs the `kitchen` extra (pip install -e '.[kitchen]'): {exc}"
            ) from None
        return BatchedKitchenEnv(num_envs, tasks=tasks, max_episode_steps=steps, seed=seed)
    raise SkillTreeError(f"no batched environment for family '{preset.family}'")


def adapt_dataset(cfg: Config, data: Any) -> Any:
    """The dataset with observations in the layout of the preset's environment.

    Franka Kitchen: a Minari dataset recorded on gymnasium-robotics' `FrankaKitchen-v1` (e.g.
    `D4RL/kitchen/mixed-v2`) has dict observations whose `observation` entry (59 values, which
    `load_dataset` takes by default) is converted to the env's named 39-feature layout (robot
    qpos, robot qvel, object qpos: its first 39 values) with those feature names, so such data
    trains with no conversion step. Data already in the named layout (`skilltree collect`) is
    returned as is; any other width is refused with the expected layouts.
    """
    if cfg.preset.family != "kitchen":
        return data
    from skilltree.envs.kitchen import NAMED_FEATURES, observation_from_raw

    dim = int(data.observation_dim)
    if dim == len(NAMED_FEATURES):
        return data
    if dim == 59:
        episodes = [replace(ep, observations=observation_from_raw(ep.observations, "named"))
                    for ep in data.episodes]
        return replace(data, episodes=episodes, observation_dim=len(NAMED_FEATURES),
                       feature_names=NAMED_FEATURES)
    raise SkillTreeError(
        f"dataset '{data.dataset_id}' has {dim}-dim observations; --env {cfg.env} needs the "
        f"named Kitchen layout ({len(NAMED_FEATURES)} features, as `skilltree collect` writes) "
        "or FrankaKitchen-v1's 59-dim `observation` (as in D4RL/kitchen/mixed-v2)"
    )


def _load_data(cfg: Config):
    from skilltree.data.minari_io import load_dataset

    try:
        data = load_dataset(cfg.dataset_ref())
    except FileNotFoundError:
        raise SkillTreeError(
            f"dataset '{cfg.dataset_ref()}' not found under the dataset root; run "
            f"`skilltree collect --env {cfg.env}` first (or pass --dataset ID_OR_PATH)"
        ) from None
    return adapt_dataset(cfg, data)


def _skill_model(run_dir: RunDir):
    from skilltree.models.skill_model import SkillModel
    from skilltree.pretrain import FINAL_MODEL_NAME

    model = SkillModel.load(run_dir.checkpoints / FINAL_MODEL_NAME)
    model.eval()
    return model


def _policy(run_dir: RunDir):
    from skilltree.rl.sac import load_trained_policy

    tree, codebook = load_trained_policy(run_dir)
    tree.eval()
    return tree, codebook


def _distilled(cfg: Config, run_dir: RunDir):
    from skilltree.distill import DistilledTree

    return {name: DistilledTree.load(run_dir.checkpoints / f"{slug}.json")
            for name, slug in variants(cfg)}


def _require(cfg: Config, run_dir: RunDir, stage: str, needed_by: str) -> None:
    if stage == "collect" and cfg.dataset is not None:
        return  # an external dataset: nothing to have been collected here
    run_dir.require_done(stage, cfg.stage_fingerprint(stage), needed_by)


def _finish(cfg: Config, run_dir: RunDir, stage: str, started: float, **extra: Any) -> None:
    run_dir.mark_done(stage, cfg.stage_fingerprint(stage),
                      seconds=time.perf_counter() - started, **extra)


# -- stages -------------------------------------------------------------------------------------
def run_collect(cfg: Config) -> dict[str, Any]:
    """Generate the play dataset (skipped when a complete one with the same id exists)."""
    from skilltree.collect import collect

    started = time.perf_counter()
    run_dir = _prepare(cfg)
    if cfg.dataset is not None:
        _load_data(cfg)  # validates it
        info = {"dataset_id": cfg.dataset, "external": True}
    else:
        info = collect(cfg.collect, cfg.preset.family, progress=cfg.progress)
        verb = "found" if info["skipped"] else "wrote"
        made = (f", generated in {info['generation_seconds']:.1f} s"
                if "generation_seconds" in info else "")
        console.print(f"collect: {verb} {info['dataset_id']} ({info['episodes']} episodes, "
                      f"{info['steps']} steps{made}) at {info['path']}")
    write_json(run_dir.file("dataset.json"), info)
    _finish(cfg, run_dir, "collect", started, dataset_id=info["dataset_id"])
    return info


def run_pretrain(cfg: Config) -> dict[str, Any]:
    """Stage 1, then the closed-loop check on held-out demonstrations."""
    from skilltree.data.windows import split_by_trajectory
    from skilltree.envs.tasks import KITCHEN_SUBTASKS
    from skilltree.pretrain import closed_loop_check, pretrain

    started = time.perf_counter()
    run_dir = _prepare(cfg)
    _require(cfg, run_dir, "collect", "pretrain")
    data = _load_data(cfg)
    pcfg = replace(cfg.pretrain, seed=cfg.seed)
    summary = pretrain(pcfg, data.episodes, data.feature_names, run_dir, resume=cfg.resume,
                       progress=cfg.progress)
    model = _skill_model(run_dir)
    _, held_out = split_by_trajectory(data.episodes, pcfg.val_fraction, pcfg.seed)
    closed = closed_loop_check(
        model, held_out,
        env_factory=lambda n, steps: make_env(cfg, n, cfg.seed, play=True,
                                              max_episode_steps=steps),
        # Data without expert labels (e.g. D4RL/kitchen/mixed-v2): name the env's subtasks,
        # the seven Kitchen names in both families.
        subtask_names=data.subtask_names or KITCHEN_SUBTASKS,
    )
    console.print(f"pretrain: codes used {summary.get('codes_used', '?')}/{pcfg.num_skills}, "
                  f"closed-loop reproduction {closed['reproduction_rate']}")
    report = {"dataset_id": data.dataset_id, "summary": summary, "closed_loop": closed}
    write_json(run_dir.file("pretrain.json"), report)
    _finish(cfg, run_dir, "pretrain", started)
    return report


def run_train(cfg: Config) -> dict[str, Any]:
    """Stage 2: discrete SAC on the tree policy."""
    from skilltree.rl.sac import train

    started = time.perf_counter()
    run_dir = _prepare(cfg)
    _require(cfg, run_dir, "pretrain", "train")
    model = _skill_model(run_dir)
    result = train(replace(cfg.train, seed=cfg.seed), model,
                   lambda n, seed: make_env(cfg, n, seed), run_dir, resume=cfg.resume,
                   progress=cfg.progress)
    write_json(run_dir.file("train.json"), result)
    _finish(cfg, run_dir, "train", started)
    return result


@torch.no_grad()
def rollout_high_level(cfg: Config, model: Any, tree: Any, codebook: torch.Tensor,
                       episodes: int, seed: int, actor: Callable[[np.ndarray], np.ndarray] | None
                       = None):
    """Roll out the tree policy (skills sampled, as in training); record every decision.

    Returns a `HighLevelDataset`: state, a skill sampled from the policy and pi_h(.|s) at each
    high-level step, and the subtasks each trajectory completed (in order). The policy's sample
    is what runs, unless `actor` (raw states -> skills, e.g. a distilled CART's `predict`) is
    given: then `actor` acts and the policy only labels the states it visits (DAgger).
    """
    from skilltree.distill import HighLevelDataset
    from skilltree.rl.rollout import HierarchicalCollector, sample_categorical

    env = make_env(cfg, cfg.evaluate.num_envs, seed)
    rng = np.random.default_rng(seed + 1)
    last: dict[str, np.ndarray] = {}

    def select(obs: np.ndarray) -> np.ndarray:
        probs = tree.probs(model.normalize_obs(torch.as_tensor(obs, dtype=torch.float32)))
        probs = probs.numpy().astype(np.float64)
        last["probs"], last["skill"] = probs, sample_categorical(probs, rng)
        return last["skill"] if actor is None else actor(obs)

    collector = HierarchicalCollector(env, model.decode, model.config.horizon, seed=seed,
                                      auto_reset=False)
    states, labels, probs, completed = [], [], [], []
    while len(completed) < episodes:
        collector.reset()
        cur = [([], [], []) for _ in range(env.num_envs)]
        while collector.alive.any():
            live = np.flatnonzero(collector.alive)
            obs0 = collector.obs.copy()
            _, ended = collector.step(select, codebook)
            for i in live:
                cur[i][0].append(obs0[i])
                cur[i][1].append(last["skill"][i])
                cur[i][2].append(last["probs"][i])
            ended_idx = [i for i in live if not collector.alive[i]]
            for i, ep in zip(ended_idx, ended, strict=True):
                if len(completed) < episodes:
                    states.append(np.stack(cur[i][0]))
                    labels.append(np.array(cur[i][1], dtype=np.int64))
                    probs.append(np.stack(cur[i][2]))
                    completed.append(ep.num_completed)
    return HighLevelDataset.from_trajectories(states, labels, completed, probs)


def run_distill(cfg: Config) -> dict[str, Any]:
    """Stage 3: roll out the policy, fit the D and DC+D CARTs (and DC+D+DAgger), measure
    fidelity."""
    from skilltree.distill import (
        distill_with_dagger,
        effective_dc_threshold,
        fit_distilled_tree,
    )

    started = time.perf_counter()
    run_dir = _prepare(cfg)
    _require(cfg, run_dir, "train", "distill")
    model = _skill_model(run_dir)
    tree, codebook = _policy(run_dir)
    dcfg = replace(cfg.distill, seed=cfg.seed)
    data = rollout_high_level(cfg, model, tree, codebook, dcfg.episodes, cfg.seed + 20_000)
    save_tensors(run_dir.checkpoints / "distill_rollouts.safetensors", {
        "states": data.states, "labels": data.labels, "trajectory_ids": data.trajectory_ids,
        "completed": data.completed, "policy_probs": data.policy_probs,
    })
    obs_dim = model.config.obs_dim
    feature_names = list(model.config.feature_names or [f"x{i}" for i in range(obs_dim)])
    skill_names = [f"skill {k}" for k in range(len(codebook))]
    reports = {}
    best = int(data.completed.max()) if data.n_trajectories else 0

    def tree_rollout(distilled: Any, r: int) -> Any:
        return rollout_high_level(cfg, model, tree, codebook, dcfg.dagger_episodes,
                                  cfg.seed + 30_000 + 1_000 * r, actor=distilled.predict)

    # One cleaning threshold for DC+D and DC+D+DAgger. Too few roll-outs passing the paper's
    # (an undertrained policy): lower it until enough do, and say so on the console and in the
    # report (`dc_threshold_used`).
    dc = dcfg.dc_threshold
    if dc is not None:
        dc = effective_dc_threshold(data.completed, dc, dcfg.dc_min_fraction)
        if dc != dcfg.dc_threshold:
            passing = int(np.sum(data.completed > dcfg.dc_threshold))
            console.print(f"[yellow]distill DC+D: {passing} of {data.n_trajectories} roll-outs "
                          f"completed more than {dcfg.dc_threshold} subtasks (best {best}, "
                          f"dc_min_fraction {dcfg.dc_min_fraction}); keeping those that "
                          f"completed more than {dc}[/yellow]")
    fitted: dict[str, Any] = {}
    for name, slug in variants(cfg):
        threshold = None if name == "D" else dc
        vcfg = replace(dcfg, dc_threshold=threshold)
        if (name, slug) == DAGGER_VARIANT:  # DAgger starts from the DC+D tree just fitted
            distilled, report = distill_with_dagger(data, feature_names, skill_names, vcfg,
                                                    tree_rollout, start=fitted["DC+D"])
        else:
            distilled, report = fit_distilled_tree(data, feature_names, skill_names, vcfg)
        fitted[name] = (distilled, report)
        distilled.save(run_dir.checkpoints / f"{slug}.json")
        report["dc_threshold_used"] = threshold
        reports[name] = report
        kept = (f", kept round {report['dagger_selected_round']} of {dcfg.dagger_rounds}"
                if "dagger_selected_round" in report else "")
        console.print(f"distill {name}: {report['n_leaves']} leaves, depth {report['depth']}, "
                      f"held-out fidelity {report['fidelity']}{kept}")
    out = {"rollout_acs_mean": float(np.mean(data.completed)), "trajectories": data.n_trajectories,
           "variants": reports}
    write_json(run_dir.file("distill.json"), out)
    _finish(cfg, run_dir, "distill", started)
    return out


def run_evaluate(cfg: Config) -> dict[str, Any]:
    """Evaluate every policy on the same start states; write results.json and results.md."""
    from skilltree.evaluate import results_table

    started = time.perf_counter()
    run_dir = _prepare(cfg)
    _require(cfg, run_dir, "distill", "evaluate")
    rows = evaluate_run(cfg, run_dir)
    tasks = cfg.preset.tasks
    title = f"{cfg.preset.env_id}: {' -> '.join(tasks)} (seed {cfg.seed})"
    table = results_table(rows, tasks, title)
    results = {"env": cfg.preset.env_id, "tasks": list(tasks), "seed": cfg.seed,
               "dataset_id": cfg.dataset_ref(), "episodes": cfg.evaluate.episodes,
               "rows": [r.to_dict() for r in rows]}
    write_json(run_dir.file("results.json"), results)
    write_text(run_dir.file("results.md"), table)
    console.print(table)
    _finish(cfg, run_dir, "evaluate", started)
    return results


def evaluate_run(cfg: Config, run_dir: RunDir) -> list[Any]:
    """Every policy of a trained run on the same start states (`PolicyResult` rows); writes
    nothing, so a finished run can be re-examined without touching it."""
    from skilltree.evaluate import evaluate_policy
    from skilltree.rl.rollout import tree_selector

    model = _skill_model(run_dir)
    tree, codebook = _policy(run_dir)
    distilled = _distilled(cfg, run_dir)
    ecfg, tasks, h = cfg.evaluate, cfg.preset.tasks, model.config.horizon
    seed = cfg.seed + ecfg.seed_offset
    env = make_env(cfg, ecfg.num_envs, seed)
    prior_codebook = model.codebook.detach()
    policies = [
        ("Prior (reference)", tree_selector(model.prior, model.normalize_obs, "sample",
                                            np.random.default_rng(seed)),
         prior_codebook, model.prior.num_leaves),
        ("SkillTree", tree_selector(tree, model.normalize_obs, "sample",
                                    np.random.default_rng(seed)), codebook, tree.num_leaves),
        ("SkillTree (greedy)", tree_selector(tree, model.normalize_obs, "argmax"), codebook,
         tree.num_leaves),
        ("SkillTree (hard)", tree_selector(tree, model.normalize_obs, "hard"), codebook,
         tree.num_leaves),
    ]
    for name, dt in distilled.items():
        policies.append((f"SkillTree {name}", dt.predict, codebook, dt.n_leaves))
    return [evaluate_policy(name, select, env, model.decode, cb, tasks, ecfg.episodes, seed, h,
                            leaves) for name, select, cb, leaves in policies]


def run_explain(cfg: Config) -> dict[str, Any]:
    """Figures and text: the tree, the skill x subtask matrix, a timeline, decision paths."""
    from skilltree.explain.paths import decision_path_text
    from skilltree.explain.report import (
        demonstrator_label_counts,
        load_states_file,
        record_episode,
        skill_subtask_matrix,
    )
    from skilltree.explain.skills import (
        describe_skills,
        plot_skill_subtask_matrix,
        plot_skill_timeline,
    )
    from skilltree.explain.tree_plot import plot_distilled_tree, tree_rules_text
    from skilltree.report import write_report

    started = time.perf_counter()
    run_dir = _prepare(cfg)
    _require(cfg, run_dir, "distill", "explain")
    model = _skill_model(run_dir)
    tree, codebook = _policy(run_dir)
    distilled = _distilled(cfg, run_dir)
    xcfg, h, fig = cfg.explain, model.config.horizon, run_dir.figures
    play_env = make_env(cfg, cfg.evaluate.num_envs, cfg.seed + 30_000, play=True)
    subtasks = list(play_env.subtasks)
    k = len(codebook)

    matrix = skill_subtask_matrix(play_env, model.decode, codebook, xcfg.episodes_per_skill, h,
                                  cfg.seed + 30_000)
    data = _load_data(cfg)
    counts = demonstrator_label_counts(model, data.episodes, len(subtasks), xcfg.label_windows)
    descriptions = describe_skills(matrix, subtasks, counts)
    plot_skill_subtask_matrix(matrix, [f"skill {i}" for i in range(k)], subtasks,
                              fig / "skill_subtask_matrix")

    for name, slug in variants(cfg):
        plot_distilled_tree(distilled[name], fig / f"tree_{slug}", descriptions)
        write_text(fig / f"tree_{slug}.txt", tree_rules_text(distilled[name]))

    # The timeline and decision paths explain the last (most refined) tree that was fitted.
    explained = variants(cfg)[-1][0]
    explained_tree = distilled[explained]
    episode = record_episode(make_env(cfg, 1, cfg.seed + 40_000), model.decode, codebook,
                             explained_tree.predict, h, cfg.seed + 40_000)
    plot_skill_timeline(episode.skills, episode.completions, k, fig / "skill_timeline",
                        descriptions)

    if xcfg.states_file is not None:
        states = load_states_file(xcfg.states_file, model.config.obs_dim)
        source = str(xcfg.states_file)
    else:
        states, source = episode.states, f"the recorded {explained} episode"
    lines = [f"Decision paths of the {explained} tree for states from {source}.", ""]
    for i, s in enumerate(states[: xcfg.max_path_states]):
        lines.append(f"state {i}:")
        lines += [f"  {line}" for line in decision_path_text(explained_tree, s, descriptions)]
        lines.append("")
    write_text(fig / "decision_paths.txt", "\n".join(lines))
    soft = tree.explain(model.normalize_obs(torch.as_tensor(states[0], dtype=torch.float32)))

    out = {"skill_descriptions": descriptions, "skill_subtask_matrix": matrix,
           "subtasks": subtasks, "label_counts": counts,
           "timeline": {"skills": episode.skills, "completions": episode.completions,
                        "num_completed": episode.num_completed},
           "soft_tree_path_of_first_state": soft,
           "figures": sorted(p.name for p in fig.iterdir())}
    write_json(run_dir.file("explain.json"), out)
    for i, d in enumerate(descriptions):
        console.print(f"skill {i:2d}: {d}")
    _finish(cfg, run_dir, "explain", started)
    console.print(f"report: {write_report(run_dir.path)}")
    return out


def run_baseline(cfg: Config) -> dict[str, Any]:
    """One of the paper's baselines (`cfg.method`), side by side with this run's SkillTree."""
    from skilltree.baselines.runner import run_baseline as _run_baseline

    if cfg.method == "skilltree":
        raise SkillTreeError("skilltree baseline: name a baseline (spirl, vq-spirl, bc-sac, "
                             "cart); `skilltree run` trains SkillTree itself")
    torch.set_num_threads(1)
    out = _run_baseline(cfg, cfg.method)
    run_dir = Path(out["run_dir"])
    if out.get("skipped"):
        console.print(f"[bold]{cfg.method}[/bold]: already done in {run_dir}, skipped")
    results_md = run_dir / "results.md"
    if results_md.exists():
        console.rule("results")
        console.print(results_md.read_text())
    console.print(f"run directory: {run_dir}")
    return out


def run_run(cfg: Config) -> dict[str, Any]:
    """All stages in order; a stage already finished here under the same config is skipped.

    With ``cfg.method`` naming a baseline, runs that baseline instead (`run_baseline`)."""
    if cfg.method != "skilltree":
        return run_baseline(cfg)
    run_dir = _prepare(cfg)
    timings: dict[str, float] = {}
    for stage in STAGES:
        if run_dir.is_done(stage, cfg.stage_fingerprint(stage)):
            console.print(f"[bold]{stage}[/bold]: already done in {run_dir.path}, skipped")
            continue
        console.rule(f"{stage}")
        t0 = time.perf_counter()
        globals()[f"run_{stage}"](cfg)
        timings[stage] = time.perf_counter() - t0
    results_md = run_dir.file("results.md")
    if results_md.exists():
        console.rule("results")
        console.print(results_md.read_text())
    console.print(f"run directory: {run_dir.path}  (stage seconds: "
                  + ", ".join(f"{k} {v:.0f}" for k, v in timings.items()) + ")")
    write_json(run_dir.file("run_timings.json"), timings)
    return {"run_dir": str(run_dir.path), "timings": timings}


