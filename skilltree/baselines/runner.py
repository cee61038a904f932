"""Run a baseline side by side with SkillTree: `run_baseline(cfg, name)`, and re-evaluate a
finished one: `evaluate_baseline_run(path)`. A run's directory and fingerprints are
`skilltree.baselines.context`; each method's stages are `skilltree.baselines.methods`.

Every baseline uses the run's environment preset, dataset, seed, Stage-1 settings (`cfg.pretrain`:
windows, optimiser, steps), the budget and protocol of Stage 2 (`cfg.train`'s
`SHARED_TRAIN_FIELDS`: env steps, envs, evaluation, selection), and the same final evaluation
(`evaluate_policy` on the start states of `cfg.evaluate`, exactly as `skilltree evaluate`). Its
learning settings are its own section of `BaselineConfig` (`baselines.<name>.sac` for the RL
baselines), never SkillTree's.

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

from dataclasses import replace
from pathlib import Path
from typing import Any

from skilltree.baselines.context import (
    BaselineRun,
    baseline_config,
    evaluation_rows,
    make_run,
)
from skilltree.baselines.methods import FINISHED_POLICIES, UNAVAILABLE_ROWS, execute
from skilltree.config import Config, config_from_dict
from skilltree.config.baselines import BASELINES, BaselineConfig
from skilltree.config.run import validate_config
from skilltree.errors import ArtifactError, SkillTreeError
from skilltree.evaluate import PolicyResult
from skilltree.io import read_json
from skilltree.runs import RunDir


def baseline_fingerprint(cfg: Config, name: str, stage: str = "train") -> str:
    """The fingerprint under which baseline `name` of `cfg` marks `stage` done: what decides
    whether a finished stage is reused."""
    return make_run(cfg, baseline_config(cfg), name).fingerprint(stage)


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
    return execute(make_run(cfg, bcfg, key))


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
    run = BaselineRun(cfg, base, cfg.baselines, name, run_dir)
    last = "cart" if name == "cart" else "train"
    if not run_dir.done_marker(last).exists():
        raise ArtifactError(f"{run_dir.path}: the {name} baseline has not finished its '{last}' "
                            "stage; nothing to evaluate")
    policies = FINISHED_POLICIES[name](run)
    missing = UNAVAILABLE_ROWS[name](run) if name in UNAVAILABLE_ROWS else []
    return evaluation_rows(run, policies, missing)
