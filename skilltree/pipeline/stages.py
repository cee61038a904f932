"""The pipeline's stages, each a function of one `Config`: collect, pretrain, train, distill,
evaluate and explain.

Each stage reads its inputs from the run directory (refusing ones that are missing or were made
under another configuration), writes its artifacts atomically, and marks itself done with the
fingerprint of the configuration it ran under.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np
import torch
from rich.console import Console

from skilltree import protocol
from skilltree.collect import collect
from skilltree.config import Config
from skilltree.data.windows import split_by_trajectory
from skilltree.distill import (
    DistilledTree,
    distill_with_dagger,
    effective_dc_threshold,
    fit_distilled_tree,
)
from skilltree.envs.factory import RENDERED_FAMILIES, load_play_data, make_env
from skilltree.evaluate import PolicyResult, evaluate_policy, results_table
from skilltree.explain.filmstrip import write_filmstrip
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
from skilltree.io import read_json, save_tensors, write_json, write_text
from skilltree.models.skill_model import SkillModel
from skilltree.models.soft_tree import SoftDecisionTree
from skilltree.pipeline.artifacts import (
    DAGGER_VARIANT,
    copy_skills,
    find_reusable_skills,
    finish,
    policy,
    prepare,
    require,
    skill_model,
    variants,
)
from skilltree.pipeline.artifacts import distilled as distilled_trees
from skilltree.pipeline.rollouts import rollout_high_level
from skilltree.pretrain import closed_loop_check, pretrain
from skilltree.report import write_report
from skilltree.rl.rollout import Selector, tree_selector
from skilltree.rl.sac import train
from skilltree.runs import RunDir
from skilltree.subtasks import FAMILY_SUBTASKS

console = Console()


def percent(rate: float | None, why_none: str) -> str:
    """A rate as people read it: `85.0%`, or `n/a (why_none)` when there was nothing to count."""
    return f"n/a ({why_none})" if rate is None else f"{100 * rate:.1f}%"


def run_collect(cfg: Config) -> dict[str, Any]:
    """Generate the play dataset (skipped when a complete one with the same id exists)."""
    started = time.perf_counter()
    run_dir = prepare(cfg)
    if cfg.dataset is not None:
        load_play_data(cfg.preset, cfg.dataset_ref())  # validates it
        info = {"dataset_id": cfg.dataset, "external": True}
    else:
        info = collect(cfg.collect, cfg.preset.family, progress=cfg.progress)
        verb = "found" if info["skipped"] else "wrote"
        made = (f", generated in {info['generation_seconds']:.1f} s"
                if "generation_seconds" in info else "")
        console.print(f"collect: {verb} {info['dataset_id']} ({info['episodes']} episodes, "
                      f"{info['steps']} steps{made}) at {info['path']}")
    write_json(run_dir.file("dataset.json"), info)
    finish(cfg, run_dir, "collect", started, dataset_id=info["dataset_id"])
    return info


def run_pretrain(cfg: Config) -> dict[str, Any]:
    """Stage 1, then the closed-loop check on held-out demonstrations; or, when another run
    finished the same Stage 1 (`find_reusable_skills`), a copy of its skills and report."""
    started = time.perf_counter()
    run_dir = prepare(cfg)
    require(cfg, run_dir, "collect", "pretrain")
    source = find_reusable_skills(cfg)
    if source is not None:
        copy_skills(source, run_dir)
        console.print(f"pretrain: reused the skills of {source.path} (same dataset, seed and "
                      "Stage-1 settings)")
        finish(cfg, run_dir, "pretrain", started, reused_from=str(source.path))
        return read_json(run_dir.file("pretrain.json"))
    data = load_play_data(cfg.preset, cfg.dataset_ref())
    pcfg = replace(cfg.pretrain, seed=cfg.seed)
    summary = pretrain(pcfg, data.episodes, data.feature_names, run_dir, resume=cfg.resume,
                       progress=cfg.progress)
    model = skill_model(run_dir)
    _, held_out = split_by_trajectory(data.episodes, pcfg.val_fraction, pcfg.seed)
    closed = closed_loop_check(
        model, held_out,
        env_factory=lambda n, steps: make_env(cfg.preset, n, cfg.seed, play=True,
                                              max_episode_steps=steps),
        # Data without expert labels (e.g. D4RL/kitchen/mixed-v2): name the env's subtasks.
        subtask_names=data.subtask_names or FAMILY_SUBTASKS[cfg.preset.family],
    )
    used = summary.get("codes_used")
    console.print(f"pretrain: codes used {'?' if used is None else int(used)}/{pcfg.num_skills}, "
                  "closed-loop reproduction "
                  + percent(closed["reproduction_rate"],
                            "the held-out demonstrations complete no subtask")
                  + f" ({closed['reproduced_completions']} of {closed['demo_completions']} "
                  "subtask completions)")
    report = {"dataset_id": data.dataset_id, "summary": summary, "closed_loop": closed}
    write_json(run_dir.file("pretrain.json"), report)
    finish(cfg, run_dir, "pretrain", started)
    return report


def run_train(cfg: Config) -> dict[str, Any]:
    """Stage 2: discrete SAC on the tree policy."""
    started = time.perf_counter()
    run_dir = prepare(cfg)
    require(cfg, run_dir, "pretrain", "train")
    model = skill_model(run_dir)
    result = train(replace(cfg.train, seed=cfg.seed), model,
                   lambda n, seed: make_env(cfg.preset, n, seed), run_dir, resume=cfg.resume,
                   progress=cfg.progress)
    write_json(run_dir.file("train.json"), result)
    finish(cfg, run_dir, "train", started)
    return result


def run_distill(cfg: Config) -> dict[str, Any]:
    """Stage 3: roll out the policy, fit the D and DC+D CARTs (and DC+D+DAgger), measure
    fidelity."""
    started = time.perf_counter()
    run_dir = prepare(cfg)
    require(cfg, run_dir, "train", "distill")
    model = skill_model(run_dir)
    tree, codebook = policy(run_dir)
    dcfg = replace(cfg.distill, seed=cfg.seed)
    data = rollout_high_level(cfg, model, tree, codebook, dcfg.episodes,
                              cfg.seed + protocol.DISTILL_OFFSET)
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
                                  protocol.dagger_seed(cfg.seed, r), actor=distilled.predict)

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
                      "held-out fidelity "
                      + percent(report["fidelity"], "no held-out trajectory to measure it on")
                      + kept)
    out = {"rollout_acs_mean": float(np.mean(data.completed)), "trajectories": data.n_trajectories,
           "variants": reports}
    write_json(run_dir.file("distill.json"), out)
    finish(cfg, run_dir, "distill", started)
    return out


def run_evaluate(cfg: Config) -> dict[str, Any]:
    """Evaluate every policy on the same start states; write results.json and results.md."""
    started = time.perf_counter()
    run_dir = prepare(cfg)
    require(cfg, run_dir, "distill", "evaluate")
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
    finish(cfg, run_dir, "evaluate", started)
    return results


EvalRow = tuple[str, Selector, torch.Tensor, int]
"""(name, select(raw states) -> skills, codebook, leaves): one policy row of a run's table."""


def run_policies(cfg: Config, model: SkillModel, tree: SoftDecisionTree, codebook: torch.Tensor,
                 distilled: dict[str, DistilledTree], seed: int) -> list[EvalRow]:
    """Every policy of a trained run as the evaluation runs it; the sampled ones draw from
    their own generator seeded with `seed`."""
    rows: list[EvalRow] = [
        ("Prior (reference)", tree_selector(model.prior, model.normalize_obs, "sample",
                                            np.random.default_rng(seed)),
         model.codebook.detach(), model.prior.num_leaves),
        ("SkillTree", tree_selector(tree, model.normalize_obs, "sample",
                                    np.random.default_rng(seed)), codebook, tree.num_leaves),
        ("SkillTree (greedy)", tree_selector(tree, model.normalize_obs, "argmax"), codebook,
         tree.num_leaves),
        ("SkillTree (hard)", tree_selector(tree, model.normalize_obs, "hard"), codebook,
         tree.num_leaves),
    ]
    rows += [(f"SkillTree {name}", dt.predict, codebook, dt.n_leaves)
             for name, dt in distilled.items()]
    return rows


def evaluate_run(cfg: Config, run_dir: RunDir) -> list[PolicyResult]:
    """Every policy of a trained run on the same start states (`PolicyResult` rows); writes
    nothing, so a finished run can be re-examined without touching it."""
    model = skill_model(run_dir)
    tree, codebook = policy(run_dir)
    distilled = distilled_trees(cfg, run_dir)
    ecfg, tasks, h = cfg.evaluate, cfg.preset.tasks, model.config.horizon
    seed = ecfg.start_seed(cfg.seed)
    env = make_env(cfg.preset, ecfg.num_envs, seed)
    return [evaluate_policy(name, select, env, model.decode, cb, tasks, ecfg.episodes, seed, h,
                            leaves)
            for name, select, cb, leaves in run_policies(cfg, model, tree, codebook, distilled,
                                                         seed)]


def run_explain(cfg: Config) -> dict[str, Any]:
    """Figures and text: the tree, the skill x subtask matrix, a timeline, decision paths."""
    started = time.perf_counter()
    run_dir = prepare(cfg)
    require(cfg, run_dir, "distill", "explain")
    model = skill_model(run_dir)
    tree, codebook = policy(run_dir)
    distilled = distilled_trees(cfg, run_dir)
    xcfg, h, fig = cfg.explain, model.config.horizon, run_dir.figures
    matrix_seed = cfg.seed + protocol.EXPLAIN_MATRIX_OFFSET
    # Episodes run in rounds of all envs: no more envs than the episodes each skill gets.
    play_env = make_env(cfg.preset, min(cfg.evaluate.num_envs, xcfg.episodes_per_skill),
                        matrix_seed, play=True)
    subtasks = list(play_env.subtasks)
    k = len(codebook)

    matrix = skill_subtask_matrix(play_env, model.decode, codebook, xcfg.episodes_per_skill, h,
                                  matrix_seed)
    data = load_play_data(cfg.preset, cfg.dataset_ref())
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
    episode_seed = cfg.seed + protocol.EXPLAIN_EPISODE_OFFSET
    rendered = cfg.preset.family in RENDERED_FAMILIES
    episode = record_episode(make_env(cfg.preset, 1, episode_seed), model.decode, codebook,
                             explained_tree.predict, h, episode_seed, snapshots=rendered)
    plot_skill_timeline(episode.skills, episode.completions, k, fig / "skill_timeline",
                        descriptions)
    film = None
    if rendered:  # MiniKitchen has no 3-D scene: its timeline and tree are its pictures
        film = write_filmstrip(cfg.env, episode.skills, episode.completions, episode.env_steps,
                               episode.snapshots or [], fig / "filmstrip.png")
        if "skipped" in film:
            console.print(f"explain: no filmstrip: {film['skipped']}", markup=False)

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
           "trees": {name: f"checkpoints/{slug}.json" for name, slug in variants(cfg)},
           "explained_tree": explained, "figures": sorted(p.name for p in fig.iterdir())}
    if film is not None:
        out["filmstrip"] = film
    write_json(run_dir.file("explain.json"), out)
    for i, d in enumerate(descriptions):
        console.print(f"skill {i:2d}: {d}")
    finish(cfg, run_dir, "explain", started)
    console.print(f"report: {write_report(run_dir.path)}")
    return out
