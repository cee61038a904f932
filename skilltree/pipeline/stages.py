"""The pipeline's stages, each a function of one `Config`: collect, pretrain, train, distill,
evaluate and explain.

Each stage reads its inputs from the run directory (refusing ones that are missing or were made
under another configuration), writes its artifacts atomically, and marks itself done with the
fingerprint of the configuration it ran under.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch
from rich.console import Console

from skilltree import protocol
from skilltree.collect import collect
from skilltree.config import Config
from skilltree.data.episode import Episode
from skilltree.data.windows import split_by_trajectory
from skilltree.distill import PAPER_DCD, DistilledTree, FittedTree, fit_depth_sweep, fit_trees
from skilltree.envs.factory import RENDERED_FAMILIES, load_play_data, make_env
from skilltree.errors import ArtifactError
from skilltree.evaluate import (
    WITHIN,
    PolicyResult,
    depth_sweep_table,
    evaluate_policy,
    results_table,
    smallest_within,
)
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
from skilltree.io import read_json, write_json, write_text
from skilltree.models.skill_model import SkillModel
from skilltree.models.soft_tree import SoftDecisionTree
from skilltree.pipeline.artifacts import (
    StoredTree,
    copy_skills,
    find_reusable_skills,
    finish,
    policy,
    prepare,
    require,
    row_name,
    skill_model,
    stored_trees,
    variants,
)
from skilltree.pipeline.artifacts import distilled as distilled_trees
from skilltree.pipeline.rollouts import rollout_high_level
from skilltree.pretrain import closed_loop_check, pretrain, seeded_starts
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
    finished the same Stage 1 (`find_reusable_skills`), a copy of its skills and report, the
    check made again if this copy of the data restarts a different number of demonstrations
    exactly (the Stage-1 fingerprint does not see reset seeds: they do not change the skills)."""
    started = time.perf_counter()
    run_dir = prepare(cfg)
    require(cfg, run_dir, "collect", "pretrain")
    data = load_play_data(cfg.preset, cfg.dataset_ref())
    pcfg = replace(cfg.pretrain, seed=cfg.seed)
    _, held_out = split_by_trajectory(data.episodes, pcfg.val_fraction, pcfg.seed)
    source = find_reusable_skills(cfg)
    if source is not None:
        copy_skills(source, run_dir)
        console.print(f"pretrain: reused the skills of {source.path} (same dataset, seed and "
                      "Stage-1 settings)")
        report = read_json(run_dir.file("pretrain.json"))
        copied = report["closed_loop"]
        seeded = seeded_starts(held_out, pcfg.horizon)
        if copied.get("seeded_starts", copied.get("exact_starts", 0)) != seeded:
            console.print(f"pretrain: {seeded} held-out demonstrations record reset seeds here, "
                          f"{copied.get('exact_starts', 0)} restarted exactly in the copied "
                          "report: closed-loop check made again")
            report["closed_loop"] = _closed_loop(cfg, skill_model(run_dir), held_out,
                                                 data.subtask_names)
            report["closed_loop_remade"] = True
            write_json(run_dir.file("pretrain.json"), report)
        finish(cfg, run_dir, "pretrain", started, reused_from=str(source.path))
        return report
    summary = pretrain(pcfg, data.episodes, data.feature_names, run_dir, resume=cfg.resume,
                       progress=cfg.progress)
    closed = _closed_loop(cfg, skill_model(run_dir), held_out, data.subtask_names)
    used = summary.get("codes_used")
    console.print(f"pretrain: codes used {'?' if used is None else int(used)}/{pcfg.num_skills}")
    report = {"dataset_id": data.dataset_id, "summary": summary, "closed_loop": closed}
    write_json(run_dir.file("pretrain.json"), report)
    finish(cfg, run_dir, "pretrain", started)
    return report


def _closed_loop(cfg: Config, model: SkillModel, held_out: list[Episode],
                 subtask_names: list[str] | None) -> dict[str, Any]:
    """`closed_loop_check` of `model` on the held-out demonstrations in the preset's play env."""
    closed = closed_loop_check(
        model, held_out,
        env_factory=lambda n, steps: make_env(cfg.preset, n, cfg.seed, play=True,
                                              max_episode_steps=steps,
                                              workers=cfg.evaluate.env_workers),
        # Data without expert labels (e.g. D4RL/kitchen/mixed-v2): name the env's subtasks.
        subtask_names=subtask_names or FAMILY_SUBTASKS[cfg.preset.family],
    )
    console.print("pretrain: closed-loop reproduction "
                  + percent(closed["reproduction_rate"],
                            "the held-out demonstrations complete no subtask")
                  + f" ({closed['reproduced_completions']} of {closed['demo_completions']} "
                  f"subtask completions, {closed['exact_starts']} exact restarts)")
    return closed


def run_train(cfg: Config) -> dict[str, Any]:
    """Stage 2: discrete SAC on the tree policy."""
    started = time.perf_counter()
    run_dir = prepare(cfg)
    require(cfg, run_dir, "pretrain", "train")
    model = skill_model(run_dir)
    result = train(replace(cfg.train, seed=cfg.seed), model,
                   lambda n, seed: make_env(cfg.preset, n, seed, workers=cfg.train.env_workers),
                   run_dir, resume=cfg.resume,
                   progress=cfg.progress)
    write_json(run_dir.file("train.json"), result)
    finish(cfg, run_dir, "train", started)
    return result


def run_distill(cfg: Config) -> dict[str, Any]:
    """Stage 3: roll out the policy once; from those roll-outs fit the paper's D and DC+D, ours,
    DC+D+DAgger and the paper's DC+D at the depths of `distill.depth_sweep`; measure fidelity."""
    started = time.perf_counter()
    run_dir = prepare(cfg)
    require(cfg, run_dir, "train", "distill")
    model = skill_model(run_dir)
    tree, codebook = policy(run_dir)
    dcfg = replace(cfg.distill, seed=cfg.seed)
    data = rollout_high_level(cfg, model, tree, codebook, dcfg.episodes,
                              cfg.seed + protocol.DISTILL_OFFSET)
    data.save(run_dir.checkpoints / "distill_rollouts.safetensors")
    obs_dim = model.config.obs_dim
    feature_names = list(model.config.feature_names or [f"x{i}" for i in range(obs_dim)])
    skill_names = [f"skill {k}" for k in range(len(codebook))]

    def tree_rollout(distilled: Any, r: int) -> Any:
        return rollout_high_level(cfg, model, tree, codebook, dcfg.dagger_episodes,
                                  protocol.dagger_seed(cfg.seed, r), actor=distilled.predict)

    fitted = fit_trees(data, feature_names, skill_names, dcfg, tree_rollout)
    depths = fit_depth_sweep(data, feature_names, skill_names, dcfg)
    reports = {f.spec.name: _store_tree(run_dir, f) for f in fitted}
    for f in fitted:
        console.print(_distill_line(f, dcfg))
    if depths:
        console.print(_depth_line(depths))
    out = {"rollout_acs_mean": float(np.mean(data.completed)), "trajectories": data.n_trajectories,
           "variants": reports,
           "depth_sweep": [{"name": f.spec.name, **_store_tree(run_dir, f)} for f in depths]}
    write_json(run_dir.file("distill.json"), out)
    finish(cfg, run_dir, "distill", started)
    return out


def _store_tree(run_dir: RunDir, fitted: FittedTree) -> dict[str, Any]:
    """Save a fitted tree's checkpoint (remove a stale one when it is unavailable); its
    distill.json entry."""
    path = run_dir.checkpoints / f"{fitted.spec.slug}.json"
    if fitted.tree is None:
        path.unlink(missing_ok=True)
        return {**fitted.report, "checkpoint": None}
    fitted.tree.save(path)
    return {**fitted.report, "checkpoint": path.relative_to(run_dir.path).as_posix()}


def _distill_line(fitted: FittedTree, dcfg: Any) -> str:
    r = fitted.report
    if fitted.tree is None:
        return f"[yellow]distill {fitted.spec.name}: n/a ({fitted.unavailable})[/yellow]"
    kept = (f", kept round {r['dagger_selected_round']} of {dcfg.dagger_rounds}"
            if "dagger_selected_round" in r else "")
    used, configured = r.get("dc_threshold_used"), r.get("dc_threshold_configured")
    to = "keeping every roll-out" if used is not None and used < 0 else f"more than {used}"
    lowered = (f"; [yellow]threshold lowered from more than {configured} subtasks to {to} "
               f"(fewer than {dcfg.dc_min_fraction:.0%} of the roll-outs passed)[/yellow]"
               if used != configured else "")
    return (f"distill {fitted.spec.name}: {r['n_leaves']} leaves, depth {r['depth']}, "
            f"{r['criterion']}, {r['n_trajectories_kept']} of {r['n_trajectories']} roll-outs, "
            "held-out fidelity "
            + percent(r["fidelity"], "no held-out trajectory to measure it on") + kept + lowered)


def _depth_line(depths: list[FittedTree]) -> str:
    if all(f.tree is None for f in depths):
        return f"[yellow]distill DC+D depth sweep: n/a ({depths[0].unavailable})[/yellow]"
    cells = [f"depth {f.spec.depth}: " + ("n/a" if f.tree is None else
                                          f"{f.tree.n_leaves} leaves, fidelity "
                                          + percent(f.report["fidelity"], "none held out"))
             for f in depths]
    return "distill DC+D depth sweep (the paper's settings): " + "; ".join(cells)


def run_evaluate(cfg: Config) -> dict[str, Any]:
    """Evaluate every policy (and the DC+D depth sweep) on the same start states; write
    results.json and results.md."""
    started = time.perf_counter()
    run_dir = prepare(cfg)
    require(cfg, run_dir, "distill", "evaluate")
    ev = evaluate_all(cfg, run_dir, depth_sweep=True)
    tasks = cfg.preset.tasks
    title = f"{cfg.preset.env_id}: {' -> '.join(tasks)} (seed {cfg.seed})"
    table = results_table(ev.rows, tasks, title) + "\n" + distill_notes(ev, cfg)
    results = {"env": cfg.preset.env_id, "tasks": list(tasks), "seed": cfg.seed,
               "dataset_id": cfg.dataset_ref(), "episodes": cfg.evaluate.episodes,
               "rows": [r.to_dict() for r in ev.rows], "same_tree": ev.same_tree}
    if ev.depths:
        reference = next((r for r in ev.rows if r.name == REFERENCE_ROW), None)
        ref_acs = None if reference is None else reference.acs_mean
        smallest = smallest_within({d["depth"]: d["acs_mean"] for d in ev.depths}, ref_acs)
        results["depth_sweep"] = {
            "tree": PAPER_DCD.name, "criterion": "gini", "dc_threshold": cfg.distill.dc_threshold,
            "reference": REFERENCE_ROW, "reference_acs": ref_acs, "tolerance": WITHIN,
            "smallest_within": smallest, "rows": ev.depths}
        table += (f"\n#### {row_name(PAPER_DCD.name)} at depths "
                  f"{', '.join(str(d['depth']) for d in ev.depths)}\n\nThe paper's DC+D "
                  "settings on the same roll-outs, evaluated on the same start states.\n\n"
                  + depth_sweep_table(ev.depths, REFERENCE_ROW, ref_acs, smallest))
    write_json(run_dir.file("results.json"), results)
    write_text(run_dir.file("results.md"), table)
    console.print(table)
    finish(cfg, run_dir, "evaluate", started)
    return results


REFERENCE_ROW = "SkillTree"
"""The policy a distilled tree is compared with (the soft tree, skills sampled)."""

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
        (REFERENCE_ROW, tree_selector(tree, model.normalize_obs, "sample",
                                      np.random.default_rng(seed)), codebook, tree.num_leaves),
        ("SkillTree (greedy)", tree_selector(tree, model.normalize_obs, "argmax"), codebook,
         tree.num_leaves),
        ("SkillTree (hard)", tree_selector(tree, model.normalize_obs, "hard"), codebook,
         tree.num_leaves),
    ]
    rows += [(row_name(name), dt.predict, codebook, dt.n_leaves)
             for name, dt in distilled.items()]
    return rows


@dataclass(frozen=True)
class Evaluation:
    """A run's evaluation on one set of start states."""

    rows: list[PolicyResult]
    """Every policy, the distilled trees in table order (an unavailable one as its reason)."""
    depths: list[dict[str, Any]]
    """The DC+D depth sweep: per depth its leaves, ACS, fidelity (empty when not asked for)."""
    same_tree: dict[str, str]
    """Row -> the earlier row whose tree decides every state the same way; one evaluation
    serves both."""
    trees: list[StoredTree]
    """The distilled trees of the table, as Stage 3 left them."""


def evaluate_run(cfg: Config, run_dir: RunDir) -> list[PolicyResult]:
    """Every policy of a trained run on the same start states (`PolicyResult` rows); writes
    nothing, so a finished run can be re-examined without touching it."""
    return evaluate_all(cfg, run_dir).rows


def evaluate_all(cfg: Config, run_dir: RunDir, depth_sweep: bool = False) -> Evaluation:
    """`evaluate_run`, and with `depth_sweep` the DC+D depth sweep's trees, on the same start
    states. Trees that decide alike (`DistilledTree.decision_signature`) are evaluated once."""
    model = skill_model(run_dir)
    tree, codebook = policy(run_dir)
    table_trees, depth_trees = stored_trees(run_dir)
    ecfg, tasks, h = cfg.evaluate, cfg.preset.tasks, model.config.horizon
    seed = ecfg.start_seed(cfg.seed)
    env = make_env(cfg.preset, ecfg.num_envs, seed, workers=ecfg.env_workers)
    by_signature: dict[str, PolicyResult] = {}
    same: dict[str, str] = {}

    def run(name: str, select: Selector, cb: torch.Tensor, leaves: int) -> PolicyResult:
        return evaluate_policy(name, select, env, model.decode, cb, tasks, ecfg.episodes, seed, h,
                               leaves)

    def run_tree(stored: StoredTree) -> PolicyResult:
        name = row_name(stored.name)
        if stored.tree is None:
            return PolicyResult.not_available(name, str(stored.unavailable))
        key = stored.tree.decision_signature()
        if key in by_signature:
            same[name] = by_signature[key].name
            return replace(by_signature[key], name=name)
        by_signature[key] = run(name, stored.tree.predict, codebook, stored.tree.n_leaves)
        return by_signature[key]

    rows = [run(*row) for row in run_policies(cfg, model, tree, codebook, {}, seed)]
    rows += [run_tree(t) for t in table_trees]
    table_same = dict(same)
    depths = []
    for t in depth_trees if depth_sweep else []:
        r = run_tree(t)
        depths.append({"name": r.name, "depth": int(t.report["max_depth"]), "leaves": r.leaves,
                       "tree_depth": t.report.get("depth"), "acs_mean": r.acs_mean,
                       "acs_std": r.acs_std, "fidelity": t.report.get("fidelity"),
                       "episodes": r.episodes, "unavailable": r.unavailable,
                       "same_tree_as": same.get(r.name)})
    return Evaluation(rows, depths, table_same, table_trees)


def distill_notes(ev: Evaluation, cfg: Config) -> str:
    """What each distilled row of results.md is: the paper's or ours, its settings, the
    roll-outs it kept, its fidelity, or why it is n/a."""
    lines = ["Distilled trees (all from the same roll-outs):", ""]
    for t in ev.trees:
        r, name = t.report, row_name(t.name)
        who = "the paper's" if r.get("paper") else "ours"
        used, configured = r.get("dc_threshold_used"), r.get("dc_threshold_configured")
        kept = f"{r.get('n_trajectories_kept')} of {r.get('n_trajectories')} roll-outs"
        if used is None:
            data = f"every roll-out ({kept})"
        elif used < 0:
            data = (f"every roll-out ({kept}; the threshold lowered from more than "
                    f"{configured} until it kept them all)")
        else:
            data = f"{kept} (completed more than {used} subtasks"
            data += (f", lowered from more than {configured})" if used != configured else
                     (", never lowered)" if r.get("paper") else ")"))
        if t.tree is None:
            lines.append(f"- {name}: {who}; n/a: {t.unavailable}.")
            continue
        fidelity = percent(r.get("fidelity"), "nothing held out")
        how = (f"criterion {cfg.distill.criterion} (chose {r.get('criterion')})"
               if not r.get("paper") and cfg.distill.criterion == "best"
               else f"criterion {r.get('criterion')}")
        lines.append(f"- {name}: {who}; {how}, depth at most {r.get('max_depth')}, "
                     f"{r.get('labels', 'most_likely').replace('_', ' ')} labels, fitted on "
                     f"{data}; held-out fidelity {fidelity}"
                     + (f"; the same tree as {ev.same_tree[name]}" if name in ev.same_tree
                        else "") + ".")
    return "\n".join(lines) + "\n"


def run_explain(cfg: Config) -> dict[str, Any]:
    """Figures and text: the tree, the skill x subtask matrix, a timeline, decision paths."""
    started = time.perf_counter()
    run_dir = prepare(cfg)
    require(cfg, run_dir, "distill", "explain")
    model = skill_model(run_dir)
    tree, codebook = policy(run_dir)
    distilled = distilled_trees(run_dir)
    if not distilled:
        raise ArtifactError(f"{run_dir.file('distill.json')}: no distilled tree was fitted "
                            "(each says why); nothing to explain")
    slugs = dict(variants(cfg))
    xcfg, h, fig = cfg.explain, model.config.horizon, run_dir.figures
    matrix_seed = cfg.seed + protocol.EXPLAIN_MATRIX_OFFSET
    # Episodes run in rounds of all envs: no more envs than the episodes each skill gets.
    play_env = make_env(cfg.preset, min(cfg.evaluate.num_envs, xcfg.episodes_per_skill),
                        matrix_seed, play=True, workers=cfg.evaluate.env_workers)
    subtasks = list(play_env.subtasks)
    k = len(codebook)

    matrix = skill_subtask_matrix(play_env, model.decode, codebook, xcfg.episodes_per_skill, h,
                                  matrix_seed)
    data = load_play_data(cfg.preset, cfg.dataset_ref())
    counts = demonstrator_label_counts(model, data.episodes, len(subtasks), xcfg.label_windows)
    descriptions = describe_skills(matrix, subtasks, counts)
    plot_skill_subtask_matrix(matrix, [f"skill {i}" for i in range(k)], subtasks,
                              fig / "skill_subtask_matrix")

    for name, dt in distilled.items():
        plot_distilled_tree(dt, fig / f"tree_{slugs[name]}", descriptions)
        write_text(fig / f"tree_{slugs[name]}.txt", tree_rules_text(dt))

    # The timeline and decision paths explain the last (most refined) tree that was fitted.
    explained = list(distilled)[-1]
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
           "trees": {name: f"checkpoints/{slugs[name]}.json" for name in distilled},
           "explained_tree": explained, "figures": sorted(p.name for p in fig.iterdir())}
    if film is not None:
        out["filmstrip"] = film
    write_json(run_dir.file("explain.json"), out)
    for i, d in enumerate(descriptions):
        console.print(f"skill {i:2d}: {d}")
    finish(cfg, run_dir, "explain", started)
    console.print(f"report: {write_report(run_dir.path)}")
    return out
