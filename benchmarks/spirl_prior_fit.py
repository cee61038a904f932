"""How well SPiRL's Gaussian skill prior matches its skills' posteriors, and what it does alone.

    python benchmarks/spirl_prior_fit.py OUT_DIR [--env minikitchen-mkbl] [--seed 0]
        [--kl-weights 5e-4 5e-3 5e-2] [--episodes 32] [--budget default]

For each KL weight of the skill model (the authors' 5e-4 first), learn SPiRL's skills on the
preset's play data exactly as `skilltree baseline spirl` does, then measure on held-out windows:
the posteriors' KL to N(0, I), the prior-to-posterior KL before and after the prior refit
(`baselines.spirl.prior_refit_steps`), the reconstruction error, and the ACS of the prior alone
(what SPiRL's SAC policy is at step 0) on VALIDATION start states, before and after the refit.
Development seeds only (protocol: docs/protocol.md). Writes OUT_DIR/spirl_prior_fit.json and
a markdown table; resumable per KL weight (finished ones are read back).
"""

from __future__ import annotations

import argparse
import copy
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from skilltree import protocol
from skilltree.baselines.spirl import ContinuousSelector, gaussian_act, pretrain_spirl
from skilltree.baselines.spirl.skills import refit_gaussian_prior
from skilltree.config import build_config
from skilltree.data.windows import split_by_trajectory
from skilltree.envs.factory import load_play_data, make_env
from skilltree.evaluate import evaluate_policy
from skilltree.io import read_json, write_json, write_text
from skilltree.pipeline import run_collect
from skilltree.runs import RunDir


def prior_acs(model: Any, cfg: Any, episodes: int, scale: float) -> dict[str, float]:
    """ACS of the prior alone, sampled, on the run's validation start states."""
    seed = cfg.seed + protocol.VALIDATION_OFFSET
    env = make_env(cfg.preset, cfg.train.num_envs, cfg.seed + protocol.VALIDATION_ENV_OFFSET)
    rng = np.random.default_rng(seed)
    select = ContinuousSelector(
        lambda obs: gaussian_act(model.prior, model.normalize_obs, scale, obs, "sample", rng),
        env.num_envs, model.config.latent_dim)
    result = evaluate_policy("prior", select, env, model.decode, select.table, cfg.preset.tasks,
                             episodes, seed, model.config.horizon)
    return {"acs_mean": result.acs_mean, "acs_std": result.acs_std}


def measure(cfg: Any, kl_weight: float, out: Path, episodes: int) -> dict[str, Any]:
    spirl = replace(cfg.baselines.spirl, kl_weight=kl_weight)
    data = load_play_data(cfg.preset, cfg.dataset_ref())
    pcfg = replace(cfg.pretrain, seed=cfg.seed)
    started = time.perf_counter()
    model, summary = pretrain_spirl(pcfg, replace(spirl, prior_refit_steps=0), data.episodes,
                                    data.feature_names, RunDir(out / f"kl{kl_weight:g}").create(),
                                    progress=cfg.progress)
    joint = copy.deepcopy(model)
    train_eps, val_eps = split_by_trajectory(data.episodes, pcfg.val_fraction, pcfg.seed)
    refit = refit_gaussian_prior(model, train_eps, val_eps, pcfg, spirl)
    scale = spirl.action_range
    return {"kl_weight": kl_weight, "val_recon": summary["val_recon"],
            "val_kl_to_standard_normal": refit["val_kl_to_standard_normal"],
            "val_prior_kl_joint": refit["val_prior_kl_before"],
            "val_prior_kl_refit": refit.get("val_prior_kl_after"),
            "prior_acs_joint": prior_acs(joint, cfg, episodes, scale),
            "prior_acs_refit": prior_acs(model, cfg, episodes, scale),
            "refit_steps": spirl.prior_refit_steps, "seconds": time.perf_counter() - started}


def markdown(rows: Sequence[dict[str, Any]], meta: dict[str, Any]) -> str:
    lines = [f"SPiRL skill prior on {meta['env']}, seed {meta['seed']} (budget {meta['budget']}),"
             f" {meta['episodes']} validation episodes per ACS.", "",
             "| KL weight | val recon | KL(q ‖ N(0, I)) | KL(q ‖ p) joint | KL(q ‖ p) refit |"
             " prior ACS joint | prior ACS refit |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['kl_weight']:g} | {r['val_recon']:.4f} | {r['val_kl_to_standard_normal']:.2f}"
            f" | {r['val_prior_kl_joint']:.2f} | {r['val_prior_kl_refit']:.2f}"
            f" | {r['prior_acs_joint']['acs_mean']:.2f} | {r['prior_acs_refit']['acs_mean']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    parser = argparse.ArgumentParser(prog="python benchmarks/spirl_prior_fit.py")
    parser.add_argument("out", type=Path)
    parser.add_argument("--env", default="minikitchen-mkbl")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--budget", default="default")
    parser.add_argument("--kl-weights", type=float, nargs="+", default=[5e-4, 5e-3, 5e-2])
    parser.add_argument("--episodes", type=int, default=32)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    if args.seed not in protocol.DEVELOPMENT_SEEDS:
        parser.error(f"--seed {args.seed} is not a development seed (docs/protocol.md)")
    torch.set_num_threads(args.threads)
    cfg = build_config(env=args.env, budget=args.budget,
                       file_overrides={"runs_root": str(args.out / "runs")})
    cfg = replace(cfg, seed=args.seed, progress=False)
    run_collect(cfg)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "spirl_prior_fit.json"
    done = {r["kl_weight"]: r for r in (read_json(path)["rows"] if path.exists() else [])}
    meta = {"env": cfg.preset.name, "seed": cfg.seed, "budget": args.budget,
            "episodes": args.episodes}
    rows = []
    for w in args.kl_weights:
        rows.append(done.get(w) or measure(cfg, w, args.out, args.episodes))
        write_json(path, {**meta, "rows": rows})
        print(markdown(rows, meta), flush=True)
    write_text(args.out / "spirl_prior_fit.md", markdown(rows, meta))
    return rows


if __name__ == "__main__":
    main()
