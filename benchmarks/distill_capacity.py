"""Can a small CART represent a policy that does the whole task? Distil a finished VQ-SPiRL run's
MLP policy (the same discrete skills as SkillTree) with SkillTree's own Stage 3 and evaluate the
trees on the run's evaluation start states.

    python benchmarks/distill_capacity.py runs/search-v3/trial0/minikitchen-mkbl/seed0-vq-spirl \
        --episodes 1000 --json OUT.json

The roll-outs, the paper's D and DC+D (gini, most likely skills, `distill.dc_threshold` never
lowered), our rows and the depth sweep are exactly what `skilltree distill` fits for a SkillTree
run (`distill.variants.fit_trees`, `fit_depth_sweep`), with the VQ-SPiRL policy in the tree
policy's place; DAgger is left out (it needs no new capacity). If these trees complete the
subtasks the MLP completes, a 64-leaf tree can represent such a policy, and a SkillTree tree that
does not has an optimisation problem, not a capacity one. Writes nothing into the run; prints
Markdown.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import torch

from skilltree import protocol
from skilltree.baselines.methods import vq_spirl_nets, vq_spirl_skill_model
from skilltree.config import config_from_dict
from skilltree.distill.variants import fit_depth_sweep, fit_trees
from skilltree.envs.factory import make_env
from skilltree.evaluate import evaluate_policy, results_table
from skilltree.io import read_json, write_json
from skilltree.pipeline.rollouts import rollout_high_level
from skilltree.rl.rollout import tree_selector
from skilltree.runs import RunDir


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="a finished VQ-SPiRL baseline run directory")
    ap.add_argument("--episodes", type=int, default=None,
                    help="roll-outs to distil from (default: the run's distill.episodes)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    run = RunDir(args.run)
    if read_json(run.file("baseline.json")).get("method") != "vq-spirl":
        raise SystemExit(f"{run.file('baseline.json')}: not a VQ-SPiRL run")
    cfg = config_from_dict(read_json(run.file("config.json")))
    model = vq_spirl_skill_model(run)
    _, net, codebook = vq_spirl_nets(run)
    dcfg = replace(cfg.distill, seed=cfg.seed, dagger_rounds=0,
                   episodes=args.episodes or cfg.distill.episodes)

    data = rollout_high_level(cfg, model, net, codebook, dcfg.episodes,
                              cfg.seed + protocol.DISTILL_OFFSET)
    names = list(model.config.feature_names or [f"x{i}" for i in range(model.config.obs_dim)])
    skills = [f"skill {k}" for k in range(len(codebook))]
    fitted = fit_trees(data, names, skills, dcfg) + fit_depth_sweep(data, names, skills, dcfg)

    ecfg, tasks, h = cfg.evaluate, list(cfg.preset.tasks), model.config.horizon
    seed = ecfg.start_seed(cfg.seed)
    env = make_env(cfg.preset, ecfg.num_envs, seed)
    rows = [evaluate_policy("VQ-SPiRL (greedy)", tree_selector(net, model.normalize_obs,
                                                              "argmax"),
                            env, model.decode, codebook, tasks, ecfg.episodes, seed, h)]
    fidelity = {}
    for f in fitted:
        if f.tree is None:
            continue
        name = f"CART of VQ-SPiRL: {f.spec.name}"
        rows.append(evaluate_policy(name, f.tree.predict, env, model.decode, codebook, tasks,
                                    ecfg.episodes, seed, h, f.tree.n_leaves))
        fidelity[name] = f.report.get("fidelity")
    print(results_table(rows, tasks, f"{args.run} ({ecfg.split} start states, "
                                     f"{dcfg.episodes} roll-outs distilled)"))
    print("\nHeld-out fidelity: " + ", ".join(f"{k}: {v:.3f}" for k, v in fidelity.items()
                                             if v is not None))
    if args.json is not None:
        write_json(args.json, {"run": str(args.run), "split": ecfg.split,
                               "rollouts": dcfg.episodes,
                               "rollout_acs_mean": float(data.completed.mean()),
                               "rows": [r.to_dict() for r in rows], "fidelity": fidelity})


if __name__ == "__main__":
    main()
