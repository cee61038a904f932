"""Why a policy stalls before a subtask: can any skill do it there, and does the policy (or the
prior) put its mass on those skills?

    python benchmarks/stall_probe.py runs/search-v3/trial0/minikitchen-mkbl/seed0 \
        runs/search-v3/trial0/minikitchen-mkbl/seed0-vq-spirl --episodes 64 --repeats 3 \
        --json OUT.json

For each run (a SkillTree run directory, or a VQ-SPiRL baseline one: both choose among the same
discrete skills), the policy is rolled out from the run's own evaluation start states (its
`evaluate.split`), skills sampled as in its "soft" row (`--act argmax`: its "greedy" row). At
every high-level decision the rollout is copied (`HierarchicalCollector.state`) and each skill k
is tried from that copy, held for up to `--repeats` skill steps; k is *good* in that state when
it completes the subtask due next (the in-order reward arrives). Then, per due subtask: how many
decision states, in what fraction some skill is good, and the probability mass the policy and
the prior give the good skills there, split by whether the episode went on to complete that
subtask. A policy that stalls where good skills exist but gets little mass on them has an
exploration (or a prior-regularisation) problem; one that stalls where no skill is good has
reached states its skills cannot finish from (a skills problem, or a wrong earlier choice).
Writes nothing into the runs; prints Markdown.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from skilltree.baselines.methods import vq_spirl_nets, vq_spirl_skill_model
from skilltree.config import Config, config_from_dict
from skilltree.envs.factory import make_env
from skilltree.io import read_json, write_json
from skilltree.models.skill_model import SkillModel
from skilltree.pipeline.artifacts import policy, skill_model
from skilltree.rl.rollout import HierarchicalCollector, fixed_selector, sample_categorical
from skilltree.runs import RunDir


@dataclass
class Chooser:
    """What a run chooses skills with: its skill model, its policy and prior over the K skills
    (each `.probs(normalised obs) -> (N, K)`) and the codebook its policy acts with."""

    cfg: Config
    model: SkillModel
    policy: Any
    prior: Any
    codebook: torch.Tensor


def load_chooser(path: Path) -> Chooser:
    run = RunDir(path)
    cfg = config_from_dict(read_json(run.file("config.json")))
    if run.file("baseline.json").exists():
        method = read_json(run.file("baseline.json")).get("method")
        if method != "vq-spirl":
            raise SystemExit(f"{path}: a {method} run; only SkillTree and VQ-SPiRL runs choose "
                             "among discrete skills")
        prior, net, codebook = vq_spirl_nets(run)
        return Chooser(cfg, vq_spirl_skill_model(run), net, prior, codebook)
    model = skill_model(run)
    tree, codebook = policy(run)
    return Chooser(cfg, model, tree, model.prior, codebook)


@torch.no_grad()
def probe(ch: Chooser, episodes: int, repeats: int, num_envs: int, act: str = "sample"
          ) -> list[dict[str, Any]]:
    """One record per decision state: the subtask due, the policy's and prior's probabilities,
    which skills are good there, and whether the episode later completed the due subtask."""
    cfg, model = ch.cfg, ch.model
    seed = cfg.evaluate.start_seed(cfg.seed)
    env = make_env(cfg.preset, num_envs, seed)
    h, k_all = model.config.horizon, len(ch.codebook)
    collector = HierarchicalCollector(env, model.decode, h, seed=seed, auto_reset=False)
    rng = np.random.default_rng(seed)
    records: list[dict[str, Any]] = []
    finished = 0
    while finished < episodes:
        collector.reset()
        done_count = np.zeros(num_envs, dtype=np.int64)
        pending: list[list[dict[str, Any]]] = [[] for _ in range(num_envs)]
        while collector.alive.any():
            live = np.flatnonzero(collector.alive)
            x = model.normalize_obs(torch.as_tensor(collector.obs, dtype=torch.float32))
            pi, prior = ch.policy.probs(x).numpy(), ch.prior.probs(x).numpy()
            saved = collector.state()
            t_now = collector.ep_length.copy()
            good = np.zeros((num_envs, k_all), dtype=bool)
            for k in range(k_all):
                collector.load_state(*saved)
                for _ in range(repeats):
                    if not collector.alive.any():
                        break
                    was_live = collector.alive.copy()
                    batch, _ = collector.step(fixed_selector(k), ch.codebook)
                    got = np.zeros(num_envs, dtype=bool)
                    got[np.flatnonzero(was_live)] = batch.reward > 0
                    good[:, k] |= got
            collector.load_state(*saved)
            skills = (pi.argmax(1) if act == "argmax"
                      else sample_categorical(pi.astype(np.float64), rng))
            batch, _ = collector.step(lambda _obs, s=skills: s, ch.codebook)
            for j, i in enumerate(live):
                pending[i].append({"due": int(done_count[i]), "pi": pi[i], "prior": prior[i],
                                   "good": good[i].copy(), "t": int(t_now[i]),
                                   "episode": finished + int(i)})
                done_count[i] += int(batch.reward[j] > 0)
        for i in range(num_envs):
            if finished >= episodes:
                break
            for rec in pending[i]:
                rec["completed_due"] = bool(done_count[i] > rec["due"])
                records.append(rec)
            finished += 1
    return records


def summarise(records: list[dict[str, Any]], tasks: list[str]) -> list[dict[str, Any]]:
    rows = []
    for due, name in enumerate(tasks):
        for outcome in (True, False):
            recs = [r for r in records if r["due"] == due and r["completed_due"] == outcome]
            if not recs:
                continue
            good = np.stack([r["good"] for r in recs])
            reach = good.any(1)
            pi_mass = np.array([(r["pi"] * r["good"]).sum() for r in recs])
            prior_mass = np.array([(r["prior"] * r["good"]).sum() for r in recs])
            argmax_good = np.array([r["good"][int(np.argmax(r["pi"]))] for r in recs])
            counts = good.sum(0)
            first_t: dict[int, int] = {}
            for r in recs:
                first_t.setdefault(r["episode"], r["t"])
            rows.append({
                "due": name, "episode_completed_it": outcome, "episodes": len(first_t),
                "states": len(recs), "due_from_step": float(np.median(list(first_t.values()))),
                "some_skill_good": float(reach.mean()),
                "good_skills_per_state": float(good.sum(1).mean()),
                "policy_mass_on_good": float(pi_mass[reach].mean()) if reach.any() else None,
                "prior_mass_on_good": float(prior_mass[reach].mean()) if reach.any() else None,
                "policy_argmax_good": float(argmax_good[reach].mean()) if reach.any() else None,
                "good_skills": [int(k) for k in np.argsort(-counts)[:3] if counts[k] > 0],
            })
    return rows


def fmt(v: Any) -> str:
    return "-" if v is None else f"{v:.2f}" if isinstance(v, float) else str(v)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3, help="skill steps a tried skill is held")
    ap.add_argument("--act", choices=("sample", "argmax"), default="sample",
                    help="how the rolled-out policy picks its skill (the 'soft' or 'greedy' row)")
    ap.add_argument("--num-envs", type=int, default=32)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    out = {}
    for path in args.runs:
        ch = load_chooser(path)
        tasks = list(ch.cfg.preset.tasks)
        rows = summarise(probe(ch, args.episodes, args.repeats, args.num_envs, args.act), tasks)
        out[str(path)] = {"split": ch.cfg.evaluate.split, "episodes": args.episodes,
                          "repeats": args.repeats, "act": args.act, "rows": rows}
        print(f"\n### {path} ({ch.cfg.evaluate.split} start states, {args.episodes} episodes, "
              f"skills held {args.repeats} skill steps, policy acting by {args.act})\n")
        cols = ["due", "episode_completed_it", "episodes", "due_from_step", "states",
                "some_skill_good",
                "good_skills_per_state", "policy_mass_on_good", "prior_mass_on_good",
                "policy_argmax_good", "good_skills"]
        print("| " + " | ".join(cols) + " |\n|" + "---|" * len(cols))
        for r in rows:
            print("| " + " | ".join(fmt(r[c]) for c in cols) + " |")
    if args.json is not None:
        write_json(args.json, out)


if __name__ == "__main__":
    main()
