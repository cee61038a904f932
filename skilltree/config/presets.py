"""Per-environment presets and named compute budgets.

A preset names an environment (a Gymnasium id plus an ordered task), the play dataset it learns
from, and the hyperparameters that differ between environments (number of skills K, target
divergence delta, the data-cleaning threshold). A budget scales the work of every stage; `default`
is the full preset the README's results use, `tiny` is a smoke test that finishes in
seconds. Why each default is what it is: docs/design.md.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field, replace
from typing import Any

from skilltree.errors import SkillTreeError
from skilltree.subtasks import CALVIN, FAMILY_SUBTASKS, MKBL, MLSH, OFFICE


def for_every_baseline_sac(**settings: Any) -> dict[str, Any]:
    """`baselines` overrides that give each RL baseline's own `sac` section the same settings,
    for a preset's choices that hold for every method alike (a critic size, a smoke-test
    budget), as opposed to one method's tuned hyperparameters."""
    return {name: {"sac": dict(settings)} for name in ("spirl", "vq_spirl", "bc_sac")}


RELATIONAL_FAMILIES: tuple[str, ...] = ("office",)
"""Families whose envs have the 'relational' observation layout."""


@dataclass(frozen=True)
class EnvPreset:
    """What one `--env` value means."""

    name: str
    """The preset's name, as given to `--env`."""
    family: str
    """The environment family whose play data the preset uses (`minikitchen`, `kitchen`,
    `calvin`, `office`)."""
    env_id: str
    """The registered Gymnasium id of the evaluation task."""
    play_env_id: str
    """The registered Gymnasium id the play dataset is recorded on (no task, no reward)."""
    tasks: tuple[str, ...]
    """The ordered subtasks of the evaluation task."""
    max_episode_steps: int
    """Episode horizon of the evaluation task."""
    overrides: dict[str, Any]
    """Config overrides, nested as in `Config` (e.g. {"train": {"delta": 1.5}})."""
    budget_overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per budget name, overrides applied on top of that budget for this preset only (a
    budget's episode counts cost far more on a slow simulator with long episodes)."""
    obs_layout: str = "absolute"
    """The observation layout every stage after collection reads: 'absolute', or
    'relational' where the family has relational features (Office-like); play data is always
    recorded in the absolute layout and extended on loading."""


_MINIKITCHEN_COMMON: dict[str, Any] = {
    # 2,400 play trajectories: the skills' closed-loop reproduction is bound by the amount of
    # play data more than by steps or decoder width (docs/design.md, "Stage 1: closed-loop
    # reproduction and the play data size").
    "collect": {"episodes": 2400},
    "pretrain": {"num_skills": 16},
    # MiniKitchen's 13-dim state needs no 5 x 256 critic trunk (the authors' Kitchen size): two
    # layers are much cheaper per update (benchmarks/bench_sac_update.py), which buys more
    # updates in the budget. A soft tree initialised from the prior learns slowly at the
    # authors' 3e-4, so its leaves learn at 3e-3 and its inner nodes at 3e-4 (docs/design.md,
    # "Tree learning rates and model selection"). 16 envs and 0.75 updates per high-level
    # transition keep the default Stage 2 within minutes on 2 cores: more envs per step halve
    # the overhead of collection and evaluation, and the updates drop by a quarter
    # (docs/design.md, "Stage 2 preset: 16 envs, 0.75 updates per transition").
    "train": {"delta": 1.5, "total_env_steps": 150_000, "critic_layers": 2, "policy_lr": 3e-3,
              "router_lr": 3e-4, "alpha_init": 0.1, "eval_every": 25_000,
              "checkpoint_every": 25_000, "num_envs": 16, "updates_per_step": 0.75},
    "distill": {"dc_threshold": 2},
    # Every method's critic gets the same two layers. SPiRL's KL weight 5e-3: at the authors'
    # 5e-4 its Gaussian prior cannot match the posteriors on this data (docs/results/
    # spirl-prior-fit.md, measured on validation states).
    "baselines": {**for_every_baseline_sac(critic_layers=2),
                  "spirl": {"kl_weight": 5e-3, "sac": {"critic_layers": 2}}},
}

PRESETS: dict[str, EnvPreset] = {
    "minikitchen-mkbl": EnvPreset(
        name="minikitchen-mkbl",
        family="minikitchen",
        env_id="MiniKitchen-MKBL-v0",
        play_env_id="MiniKitchen-v0",
        tasks=MKBL,
        max_episode_steps=280,
        overrides=_MINIKITCHEN_COMMON,
    ),
    "minikitchen-mlsh": EnvPreset(
        name="minikitchen-mlsh",
        family="minikitchen",
        env_id="MiniKitchen-MLSH-v0",
        play_env_id="MiniKitchen-v0",
        tasks=MLSH,
        max_episode_steps=280,
        overrides=_MINIKITCHEN_COMMON,
    ),
}
ALIASES = {"minikitchen": "minikitchen-mkbl"}
"""`--env minikitchen` names the family; its task defaults to MKBL (the paper's first)."""

# -- Franka Kitchen (gymnasium-robotics FrankaKitchen-v1, the `kitchen` extra) -------------------
KITCHEN_MAX_EPISODE_STEPS = 400
"""Kitchen episode horizon: 400 steps (32 s of simulated time) instead of the paper's 280, which
a 4-subtask chain at the scripted expert's speed does not fit in, its joint-space transits being
bound by the arm's damping-limited joint speeds (docs/design.md, "Franka Kitchen: horizon,
experts and data"). Results are therefore not directly comparable with the paper's 280-step
numbers."""

_KITCHEN_COMMON: dict[str, Any] = {
    # DART-style play data: three times the plan expert's default action noise, each step
    # labelled with the expert's noise-free action, so the data shows the corrections a
    # closed-loop imitator needs (docs/design.md, "Clean labels under wider noise").
    "collect": {"noise": 0.15, "clean_actions": True},
    # The paper's Kitchen values: K = 16 skills, a depth-6 prior / policy tree.
    "pretrain": {"num_skills": 16, "prior_depth": 6,
                 # 20,000 steps: on the DART-style data the skills redo 50.6% of held-out
                 # completions against 36.4% at 6,000 (docs/results/kitchen-skills.md, 9).
                 "steps": 20000,
                 # Standardised actions: the +-1 fingers no longer dominate what the codes
                 # encode (docs/design.md, "Stage 1: standardised actions").
                 "action_norm": "std",
                 # The decoder reads the robot only, so the code must say which object the arm
                 # is heading for (docs/design.md, "Stage 1: a decoder that reads only the robot").
                 "decoder_features": ("joint*", "finger*")},
    # delta 1.5 is the paper's Kitchen value. 600k env steps: the sparse reward waits on the
    # prior's exploration to find the first subtask, and simulation sets the pace of a Kitchen
    # run (docs/results/kitchen-mkbl-600k.md). The critic is two 256-wide layers, not the
    # authors' five, so updates stay a small share of the loop next to the simulation
    # (docs/design.md, "Franka Kitchen: horizon, experts and data", throughput).
    "train": {"delta": 1.5, "total_env_steps": 600_000, "critic_layers": 2,
              "eval_every": 100_000, "checkpoint_every": 50_000, "env_workers": 2},
    # Kitchen simulates slowly, so the paper's 1,000 distillation roll-outs and 100 evaluation
    # episodes per row become 300 roll-outs and 50 episodes per row, to keep a whole run inside
    # 150 minutes on 2 cores; DAgger gets 2 rounds of 50 CART roll-outs instead of
    # MiniKitchen's 4 of 200 (docs/design.md, "Franka Kitchen: horizon, experts and data").
    "distill": {"dc_threshold": 2, "episodes": 300, "dagger_rounds": 2, "dagger_episodes": 50},
    # Two env worker processes for training and for every roll-out: a Kitchen step costs
    # milliseconds of Python and MuJoCo, so both cores simulate (docs/design.md, "Parallel
    # simulation"). Results do not depend on the worker count.
    "evaluate": {"episodes": 50, "env_workers": 2},
    "baselines": for_every_baseline_sac(critic_layers=2),
}

PRESETS["kitchen-mkbl"] = EnvPreset(
    name="kitchen-mkbl",
    family="kitchen",
    env_id="Kitchen-MKBL-v0",
    play_env_id="Kitchen-v0",
    tasks=MKBL,
    max_episode_steps=KITCHEN_MAX_EPISODE_STEPS,
    overrides=_KITCHEN_COMMON,
)
PRESETS["kitchen-mlsh"] = EnvPreset(
    name="kitchen-mlsh",
    family="kitchen",
    env_id="Kitchen-MLSH-v0",
    play_env_id="Kitchen-v0",
    tasks=MLSH,
    max_episode_steps=KITCHEN_MAX_EPISODE_STEPS,
    overrides=_KITCHEN_COMMON,
)
ALIASES["kitchen"] = "kitchen-mkbl"
"""`--env kitchen` is Franka Kitchen MKBL, like `--env minikitchen`."""

# -- CALVIN-like and Office-like tasks on OGBench manipspace (the `ogbench` extra) -----------------
def _ogbench_common(num_skills: int, dc_threshold: int, stage1_steps: int) -> dict[str, Any]:
    """The paper's K and DC threshold, a depth-6 prior / policy tree, and budgets sized for the
    2-core machine: MuJoCo steps these scenes hundreds of times slower than MiniKitchen
    (speeds: docs/design.md), so Stage 2 gets 100k env steps and distillation / evaluation
    fewer roll-outs.
    600 play trajectories (the paper's data: 1,239 CALVIN, 2,331 Office). Stage 1 standardises
    the actions, whose gripper dimension would otherwise carry half their variance, and runs
    `stage1_steps` steps (docs/results/ogbench-skills.md)."""
    return {
        "collect": {"episodes": 600},
        "pretrain": {"num_skills": num_skills, "prior_depth": 6, "steps": stage1_steps,
                     "action_norm": "std"},
        "train": {"delta": 1.5, "total_env_steps": 100_000, "critic_layers": 2,
                  "eval_every": 50_000, "checkpoint_every": 50_000},
        "distill": {"dc_threshold": dc_threshold, "episodes": 100, "dagger_rounds": 2,
                    "dagger_episodes": 30},
        "evaluate": {"episodes": 30},
        "baselines": for_every_baseline_sac(critic_layers=2),
    }


_OGBENCH_TINY: dict[str, dict[str, Any]] = {
    # A tiny run's cost here is nearly all 350-step evaluation episodes: two envs, two episodes
    # per evaluation and one periodic evaluation keep every stage, row and figure of the run.
    # Of the tiny budget's 8 distillation roll-outs DC+D keeps at least 2, the fewest its
    # held-out split needs (a tiny policy completes a subtask in one roll-out or none).
    "train": {"num_envs": 2, "eval_episodes": 2, "eval_every": 1600},
    "distill": {"dc_min_fraction": 0.25},
    "evaluate": {"episodes": 2, "num_envs": 2},
}


PRESETS["calvin"] = EnvPreset(
    name="calvin",
    family="calvin",
    env_id="Scene-CALVIN-v0",
    play_env_id="Scene-v0",
    tasks=CALVIN,
    max_episode_steps=360,
    overrides=_ogbench_common(num_skills=8, dc_threshold=2, stage1_steps=12_000),
    budget_overrides={"tiny": _OGBENCH_TINY},
)
PRESETS["office"] = EnvPreset(
    name="office",
    family="office",
    env_id="Cube-Office-v0",
    play_env_id="Cube-v0",
    tasks=OFFICE,
    max_episode_steps=350,
    overrides=_ogbench_common(num_skills=16, dc_threshold=1, stage1_steps=6000),
    budget_overrides={"tiny": _OGBENCH_TINY},
)

# Work per stage for each named budget. Keys mirror `Config` sections.
BUDGETS: dict[str, dict[str, dict[str, Any]]] = {
    "tiny": {
        "collect": {"episodes": 12},
        "pretrain": {"steps": 20, "batch_size": 32, "val_windows": 256, "eval_every": 10,
                     "checkpoint_every": 10, "log_every": 10, "prior_refit_steps": 20},
        "train": {"total_env_steps": 1600, "num_envs": 4, "warmup_transitions": 32,
                  "batch_size": 32, "eval_every": 800, "eval_episodes": 4,
                  "checkpoint_every": 800, "log_every": 400, "num_threads": 1},
        "distill": {"episodes": 8, "dagger_rounds": 1, "dagger_episodes": 4},
        "evaluate": {"episodes": 4, "num_envs": 4},
        "explain": {"episodes_per_skill": 1, "label_windows": 500},
        "baselines": {
            "spirl": {"prior_refit_steps": 20, "sac": {"warmup_transitions": 32,
                                                        "batch_size": 32}},
            "vq_spirl": {"prior_steps": 40, "prior_batch_size": 64,
                         "sac": {"warmup_transitions": 32, "batch_size": 32}},
            "bc_sac": {"steps": 40, "batch_size": 64,
                       "sac": {"warmup_transitions": 32, "batch_size": 32,
                               "updates_per_step": 0.05}},
            "cart": {"episodes": 8}},
    },
    "small": {
        "pretrain": {"steps": 1500, "prior_refit_steps": 1000},
        "baselines": {"spirl": {"prior_refit_steps": 1000}},
        "train": {"total_env_steps": 30_000, "eval_every": 10_000, "checkpoint_every": 10_000},
        "distill": {"episodes": 300},
    },
    "default": {},
}


def resolve_preset(name: str) -> EnvPreset:
    """The preset for `--env NAME`, or a one-line error listing the valid names."""
    key = ALIASES.get(name, name)
    if key not in PRESETS:
        valid = ", ".join(sorted([*PRESETS, *ALIASES]))
        raise SkillTreeError(f"unknown --env '{name}'; valid presets: {valid}")
    return PRESETS[key]


def with_tasks(preset: EnvPreset, tasks: tuple[str, ...]) -> EnvPreset:
    """`preset` evaluated on another ordered task of its family (any ordered subset of the
    family's subtasks), on the family's task-configurable env id and under its own name."""
    known = FAMILY_SUBTASKS[preset.family]
    unknown = [t for t in tasks if t not in known]
    if unknown:
        close = {u: difflib.get_close_matches(u, known, n=1) for u in unknown}
        hints = "; ".join(f"'{u}'" + (f" (did you mean '{c[0]}'?)" if c else "")
                          for u, c in close.items())
        raise SkillTreeError(f"--tasks: not a {preset.family} subtask: {hints}; "
                             f"known: {', '.join(known)}")
    if not tasks:
        raise SkillTreeError("--tasks: name at least one subtask")
    if len(set(tasks)) != len(tasks):
        raise SkillTreeError(f"--tasks: a subtask is repeated in {list(tasks)}")
    slug = "+".join(t.replace(" ", "_") for t in tasks)
    return replace(preset, name=f"{preset.family}-{slug}", env_id=preset.play_env_id,
                   tasks=tasks)


def resolve_budget(name: str) -> dict[str, dict[str, Any]]:
    if name not in BUDGETS:
        raise SkillTreeError(f"unknown --budget '{name}'; valid budgets: {', '.join(BUDGETS)}")
    return BUDGETS[name]
