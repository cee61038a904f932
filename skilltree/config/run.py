"""The configuration of a whole run: one dataclass per stage, composed into `Config`.

Every field has a docstring (shown by `--help`). A run's configuration is built in three layers,
each overriding the one before: the environment preset and named budget
(`skilltree.config.presets`), an optional JSON/YAML file (`--config file.yaml`, nested like
`Config`), then command-line flags (`--train.delta 2.0`). The result is written to
`runs/<name>/config.json`.
"""

from __future__ import annotations

import copy
import difflib
import json
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any, Literal

from skilltree import protocol
from skilltree.config.baselines import BaselineConfig
from skilltree.config.collect import CollectConfig
from skilltree.config.distill import DistillConfig
from skilltree.config.evaluate import EvaluateConfig
from skilltree.config.explain import ExplainConfig
from skilltree.config.presets import (
    RELATIONAL_FAMILIES,
    EnvPreset,
    resolve_budget,
    resolve_preset,
    with_tasks,
)
from skilltree.config.pretrain import PretrainConfig
from skilltree.config.train import TrainConfig
from skilltree.errors import SkillTreeError
from skilltree.fingerprint import EXECUTION, fingerprint, fingerprint_fields


@dataclass
class Config:
    """Everything one `skilltree` run needs."""

    env: str = "minikitchen-mkbl"
    """Environment preset: minikitchen-mkbl, minikitchen-mlsh, kitchen-mkbl, kitchen-mlsh
    (minikitchen = minikitchen-mkbl, kitchen = kitchen-mkbl; Kitchen needs the extra)."""
    budget: str = "default"
    """Named compute budget: tiny (smoke test), small (minutes), default (the full preset)."""
    tasks: tuple[str, ...] | None = None
    """Ordered subtasks of the evaluation task, e.g. --tasks "kettle,light switch,slide cabinet"
    (any ordered subset of the family's subtasks; `skilltree tasks --env ENV` lists them);
    default: the preset's task. Stage 1 does not depend on it, so skills are reused."""
    seed: int = 0
    """Seed of the learning stages; it replaces their own `seed` fields. The dataset has its own."""
    obs_layout: Literal["absolute", "relational"] | None = None
    """Observation layout of every stage after collection: 'absolute' (robot and object
    states) or 'relational' (then per object its offsets from the gripper and from each
    target; Office-like only); default: the preset's."""
    run_name: str | None = field(default=None, metadata=EXECUTION)
    """Run directory name under runs_root; default `<env>-seed<seed>` (+ `-<budget>`), with a
    custom task `<family>-<task>-seed<seed>`."""
    runs_root: Path = field(default=Path("runs"), metadata=EXECUTION)
    """Folder holding run directories."""
    dataset: str | None = None
    """Minari dataset id or path to learn from; default: the preset's generated play data."""
    config: Path | None = field(default=None, metadata=EXECUTION)
    """JSON or YAML file of overrides (nested like this config), applied before the flags."""
    resume: bool = field(default=False, metadata=EXECUTION)
    """Continue an interrupted stage from its last checkpoint instead of starting it afresh."""
    progress: bool = field(default=True, metadata=EXECUTION)
    """Show progress bars."""
    reuse_skills: bool = field(default=True, metadata=EXECUTION)
    """Copy a finished Stage 1 of the same dataset, seed and Stage-1 settings (found under
    `skill_cache`) instead of training it again, e.g. for a second task on the same data."""
    skill_cache: Path | None = field(default=None, metadata=EXECUTION)
    """Folder searched, up to three levels deep, for such a Stage 1; default runs_root."""
    method: Literal["skilltree", "spirl", "vq-spirl", "bc-sac", "cart"] = "skilltree"
    """What `skilltree run` trains: SkillTree, or one of the paper's baselines (same data,
    env-step budget and evaluation; its run directory is this run's name + `-<method>`)."""
    collect: CollectConfig = field(default_factory=CollectConfig)
    """Stage 0: generate the task-agnostic play dataset with the scripted demonstrator."""
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    """Stage 1: learn discrete skills and the skill prior."""
    train: TrainConfig = field(default_factory=TrainConfig)
    """Stage 2: train the soft-decision-tree policy by discrete SAC with the skill prior."""
    distill: DistillConfig = field(default_factory=DistillConfig)
    """Stage 3: distil the policy into CARTs (the paper's D and DC+D, ours, DC+D+DAgger, and
    the paper's DC+D at smaller depths)."""
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    """Evaluate every policy like the paper's Table 1."""
    explain: ExplainConfig = field(default_factory=ExplainConfig)
    """Figures and text that explain the skills and the tree."""
    baselines: BaselineConfig = field(default_factory=BaselineConfig)
    """The baselines' own settings (SPiRL, VQ-SPiRL, BC+SAC, CART); the rest is shared."""

    def __post_init__(self) -> None:
        if self.tasks is not None:  # "a,b" from the command line is two subtasks
            self.tasks = tuple(t.strip() for item in self.tasks for t in str(item).split(",")
                               if t.strip())

    @property
    def preset(self) -> EnvPreset:
        """The environment preset, with `tasks` (when given) as its evaluation task."""
        preset = resolve_preset(self.env)
        if self.obs_layout is not None and self.obs_layout != preset.obs_layout:
            preset = replace(preset, obs_layout=self.obs_layout)
        if self.tasks is None or tuple(self.tasks) == preset.tasks:
            return preset
        return with_tasks(preset, tuple(self.tasks))

    @property
    def run_dir_path(self) -> Path:
        name = self.run_name
        if name is None:
            name = f"{self.preset.name}-seed{self.seed}"
            if self.budget != "default":
                name += f"-{self.budget}"
        return self.runs_root / name

    def dataset_ref(self) -> str:
        """The dataset id (or path) this run learns from."""
        if self.dataset is not None:
            return self.dataset
        return self.collect.resolved_dataset_id(self.preset.family)

    def stage_fingerprint(self, stage: str) -> str:
        """Hash of everything that determines `stage`'s output, upstream stages included."""
        order = ["collect", "pretrain", "train", "distill", "evaluate", "explain"]
        upto = order[: order.index(stage) + 1]
        parts: dict[str, Any] = {"dataset": self.dataset_ref()}
        if stage != "collect":
            parts["seed"] = self.seed
            if self.preset.obs_layout != "absolute":  # absent otherwise: fingerprints unchanged
                parts["obs_layout"] = self.preset.obs_layout
        if "train" in upto:
            parts["env"] = self.preset.name
            if self.preset.tasks != resolve_preset(self.env).tasks:
                parts["tasks"] = list(self.preset.tasks)
        for s in upto:
            if s == "collect" and self.dataset is not None:
                continue  # an external dataset is identified by its id alone
            parts[s] = fingerprint_fields(getattr(self, s))
        return fingerprint(parts)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["runs_root"] = str(self.runs_root)
        return d


# -- building a Config from layers ---------------------------------------------------------------


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    """Convert a JSON/YAML value to the field's declared type (enough for our simple configs)."""
    if isinstance(annotation, str):
        annotation = eval(annotation, vars(typing), {"Path": Path})  # noqa: S307 (our own types)
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where)
            except (TypeError, ValueError, SkillTreeError):
                continue
        raise SkillTreeError(f"{where}: cannot use {value!r} as {annotation}")
    if origin is typing.Literal:
        if value not in args:
            raise SkillTreeError(f"{where}: {value!r} is not one of {list(args)}")
        return value
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise SkillTreeError(f"{where}: expected a list, got {value!r}")
        inner = args[0] if args else Any
        seq = [_coerce(v, inner, where) if inner is not Any else v for v in value]
        return tuple(seq) if origin is tuple else seq
    if annotation is Path:
        return Path(value)
    if annotation is bool:
        if not isinstance(value, bool):
            raise SkillTreeError(f"{where}: expected true/false, got {value!r}")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise SkillTreeError(f"{where}: expected an integer, got {value!r}")
        if not float(value).is_integer():
            raise SkillTreeError(f"{where}: expected an integer, got {value!r}")
        return int(value)
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise SkillTreeError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if annotation is str:
        if not isinstance(value, str):
            raise SkillTreeError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def apply_overrides(obj: Any, overrides: dict[str, Any], where: str = "config",
                    prefix: str = "") -> Any:
    """Return a copy of dataclass `obj` with nested `overrides` applied; unknown keys are errors.

    Errors read `<where>: <key path>: <problem>`, `where` naming the source (a file's path)."""
    if not isinstance(overrides, dict):
        what = f"{prefix[:-1]}: " if prefix else ""
        raise SkillTreeError(f"{where}: {what}expected a mapping, got "
                             f"{type(overrides).__name__}")
    by_name = {f.name: f for f in fields(obj)}
    hints = typing.get_type_hints(type(obj), localns={"Path": Path})
    changes: dict[str, Any] = {}
    for key, value in overrides.items():
        key = str(key).replace("-", "_")
        if key not in by_name:
            section = f"{prefix[:-1]}: " if prefix else ""
            raise SkillTreeError(f"{where}: {section}unknown field '{key}'"
                                 f"{suggest(key, by_name)}")
        current = getattr(obj, key)
        if is_dataclass(current):
            changes[key] = apply_overrides(current, value, where, f"{prefix}{key}.")
        else:
            changes[key] = _coerce(value, hints[key], f"{where}: {prefix}{key}")
    return replace(obj, **changes)


def suggest(name: str, valid: typing.Iterable[str], listing: str | None = None) -> str:
    """`; did you mean 'x'?` for the closest valid name (difflib), else `listing` (default:
    the valid names)."""
    valid = list(valid)
    close = difflib.get_close_matches(name, valid, n=1, cutoff=0.6)
    if close:
        return f"; did you mean '{close[0]}'?"
    return f" (valid: {', '.join(valid)})" if listing is None else listing


def load_override_file(path: str | Path) -> dict[str, Any]:
    """Read a JSON or YAML override file (nested like `Config`)."""
    path = Path(path)
    if not path.exists():
        raise SkillTreeError(f"{path}: config file not found")
    text = path.read_text()
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text) or {}
        else:
            data = json.loads(text)
    except Exception as exc:
        raise SkillTreeError(f"{path}: cannot parse config file ({exc})") from None
    if not isinstance(data, dict):
        raise SkillTreeError(f"{path}: the top level must be a mapping of config sections")
    return data


def deep_merge(base: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """`base` with `extra` merged in, nested mappings key by key; neither input is changed."""
    out = copy.deepcopy(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def build_config(
    env: str = "minikitchen-mkbl",
    budget: str = "default",
    file_overrides: dict[str, Any] | None = None,
    source: str = "config",
) -> Config:
    """The defaults for `env` and `budget`, with a file's overrides on top (CLI flags come last).

    `source` names the overrides in error messages (the file's path)."""
    file_overrides = dict(file_overrides or {})
    env = file_overrides.pop("env", env)
    budget = file_overrides.pop("budget", budget)
    preset = resolve_preset(env)
    layers = deep_merge(deep_merge(preset.overrides, resolve_budget(budget)),
                        preset.budget_overrides.get(budget, {}))
    base = apply_overrides(Config(env=env, budget=budget), layers)
    return apply_overrides(base, file_overrides, where=source)


def config_from_dict(d: dict[str, Any]) -> Config:
    """Rebuild a `Config` from `Config.to_dict()` output (e.g. a run's config.json)."""
    return apply_overrides(Config(), d)


# -- ranges and cross-field rules, checked once every layer is applied ---------------------------

_SAC_SECTIONS = ("spirl", "vq_spirl", "bc_sac")
"""Baseline sections with their own `sac` settings."""

_AT_LEAST_1 = (
    "collect.episodes", "collect.workers",
    "pretrain.steps", "pretrain.batch_size", "pretrain.latent_dim", "pretrain.horizon",
    "pretrain.encoder_hidden", "pretrain.decoder_hidden", "pretrain.decoder_layers",
    "pretrain.prior_depth", "pretrain.dead_after", "pretrain.val_windows", "pretrain.log_every",
    "pretrain.eval_every", "pretrain.checkpoint_every", "pretrain.num_threads",
    "train.num_envs", "train.skill_horizon", "train.batch_size", "train.replay_capacity",
    "train.critic_hidden", "train.critic_layers", "train.critic_embed_dim",
    "train.critic_code_hidden", "train.eval_every", "train.eval_episodes",
    "train.checkpoint_every", "train.log_every", "train.num_threads", "train.env_workers",
    "evaluate.episodes", "evaluate.num_envs", "evaluate.env_workers",
    "explain.episodes_per_skill", "explain.label_windows",
    "baselines.num_threads", "baselines.spirl.prior_hidden", "baselines.spirl.prior_layers",
    "baselines.vq_spirl.prior_hidden", "baselines.vq_spirl.prior_layers",
    "baselines.vq_spirl.prior_batch_size", "baselines.bc_sac.hidden", "baselines.bc_sac.layers",
    "baselines.bc_sac.batch_size", "baselines.cart.episodes", "baselines.cart.max_depth",
    "baselines.cart.min_samples_leaf",
    *(f"baselines.{m}.sac.{k}" for m in _SAC_SECTIONS
      for k in ("batch_size", "replay_capacity", "critic_hidden", "critic_layers")),
)
"""Sizes, counts and intervals: at least 1."""
_NOT_NEGATIVE = (
    "seed", "collect.seed", "collect.noise", "pretrain.decoder_steps", "pretrain.prior_refit_steps",
    "pretrain.beta", "pretrain.revive_noise", "train.total_env_steps", "train.delta",
    "train.warmup_transitions", "train.updates_per_step", "train.codebook_lr",
    "train.codebook_radius", "explain.max_path_states", "baselines.spirl.kl_weight",
    "baselines.spirl.delta", "baselines.vq_spirl.delta", "baselines.vq_spirl.prior_steps",
    "baselines.bc_sac.steps", "baselines.spirl.prior_refit_steps",
    *(f"baselines.{m}.sac.{k}" for m in _SAC_SECTIONS
      for k in ("warmup_transitions", "updates_per_step")),
)
"""Budgets, weights and rates that may be 0 (off) but not negative."""
_POSITIVE = (
    "pretrain.lr", "pretrain.obs_clip", "pretrain.prior_refit_lr", "train.policy_lr",
    "train.router_lr", "train.critic_lr", "train.alpha_lr", "train.alpha_init",
    "baselines.spirl.action_range", "baselines.vq_spirl.prior_lr", "baselines.bc_sac.lr",
    "baselines.spirl.prior_refit_lr",
    *(f"baselines.{m}.sac.{k}" for m in _SAC_SECTIONS
      for k in ("policy_lr", "critic_lr", "alpha_lr", "alpha_init")),
)
"""Learning rates and scales: above 0."""
_FRACTIONS = {
    "pretrain.min_lr_fraction": (0.0, 1.0, "[0, 1]"),
    "pretrain.val_fraction": (0.0, 1.0, "(0, 1)"),
    "train.gamma": (0.0, 1.0, "[0, 1]"),
    "train.tau": (0.0, 1.0, "(0, 1]"),
    **{f"baselines.{m}.sac.gamma": (0.0, 1.0, "[0, 1]") for m in _SAC_SECTIONS},
    **{f"baselines.{m}.sac.tau": (0.0, 1.0, "(0, 1]") for m in _SAC_SECTIONS},
    "train.prior_mix": (0.0, 1.0, "[0, 1)"),
    **{f"baselines.{m}.sac.prior_mix": (0.0, 1.0, "[0, 1)") for m in _SAC_SECTIONS},
    "baselines.bc_sac.action_clip": (0.0, 1.0, "(0, 1)"),
    "baselines.cart.heldout_fraction": (0.0, 1.0, "[0, 1)"),
}
"""Fractions with their interval (brackets: closed, parentheses: open)."""


def _get(cfg: Config, path: str) -> Any:
    value: Any = cfg
    for part in path.split("."):
        value = getattr(value, part)
    return value


def _in(value: float, lo: float, hi: float, interval: str) -> bool:
    above = value >= lo if interval[0] == "[" else value > lo
    below = value <= hi if interval[-1] == "]" else value < hi
    return above and below


def config_problems(cfg: Config) -> list[str]:
    """Every out-of-range value and cross-field inconsistency of `cfg`, one phrase each."""
    problems = []
    for path in _AT_LEAST_1:
        v = _get(cfg, path)
        if v is not None and v < 1:
            problems.append(f"{path} must be >= 1, got {v}")
    for path in _NOT_NEGATIVE:
        v = _get(cfg, path)
        if v is not None and (v < 0 or (isinstance(v, float) and math.isnan(v))):
            problems.append(f"{path} must be >= 0, got {v}")
    for path in _POSITIVE:
        v = _get(cfg, path)
        if v is not None and not v > 0:
            problems.append(f"{path} must be > 0, got {v}")
    for path, (lo, hi, interval) in _FRACTIONS.items():
        v = _get(cfg, path)
        if not _in(v, lo, hi, interval):
            problems.append(f"{path} must be in {interval}, got {v}")
    if cfg.baselines.bc_sac.sac.prior_mix != 0:
        problems.append("baselines.bc_sac.sac.prior_mix must be 0: BC+SAC has no skill prior "
                        f"to explore with, got {cfg.baselines.bc_sac.sac.prior_mix}")
    problems += cfg.collect.family_problems(cfg.preset.family)
    if cfg.preset.obs_layout not in ("absolute", "relational"):
        problems.append(f"obs_layout must be 'absolute' or 'relational', "
                        f"got {cfg.preset.obs_layout!r}")
    elif cfg.preset.obs_layout == "relational" and cfg.preset.family not in RELATIONAL_FAMILIES:
        problems.append(f"obs_layout=relational: the {cfg.preset.family} family has no "
                        f"relational features (they exist for: {', '.join(RELATIONAL_FAMILIES)})")
    p, t = cfg.pretrain, cfg.train
    if p.num_skills < 2:
        problems.append(f"pretrain.num_skills (K) must be >= 2, got {p.num_skills}")
    if p.decoder_steps > p.horizon:
        problems.append(f"pretrain.decoder_steps must be <= pretrain.horizon ({p.horizon}), "
                        f"got {p.decoder_steps}")
    if p.encoder_steps and p.encoder_steps < p.horizon:
        problems.append(f"pretrain.encoder_steps must be 0 (= h) or >= pretrain.horizon "
                        f"({p.horizon}), got {p.encoder_steps}")
    if p.decode_context and p.encoder_steps <= p.horizon:
        problems.append(f"pretrain.decode_context needs pretrain.encoder_steps > "
                        f"pretrain.horizon ({p.horizon}), got {p.encoder_steps}")
    if p.effect_weight < 0:
        problems.append(f"pretrain.effect_weight must be >= 0, got {p.effect_weight}")
    if p.effect_features is not None and p.effect_weight <= 0:
        problems.append("pretrain.effect_features needs pretrain.effect_weight > 0")
    if t.skill_horizon != p.horizon:
        problems.append(f"train.skill_horizon ({t.skill_horizon}) must equal pretrain.horizon "
                        f"({p.horizon}), the skill model's horizon")
    split, reserved = cfg.evaluate.split, cfg.seed in protocol.TABLE_SEEDS
    if split == "test" and not reserved:
        problems.append(f"evaluate.split=test is reserved for the table seeds "
                        f"{protocol.TABLE_SEEDS.start}-{protocol.TABLE_SEEDS.stop - 1}, "
                        f"got seed {cfg.seed} (docs/protocol.md)")
    if reserved and split != "test":
        problems.append(f"seed {cfg.seed} is reserved for final tables, evaluated with "
                        "evaluate.split=test; develop on seeds 0-99 (docs/protocol.md)")
    if cfg.distill.dagger_rounds > protocol.MAX_DAGGER_ROUNDS:
        problems.append(f"distill.dagger_rounds must be <= {protocol.MAX_DAGGER_ROUNDS} (their "
                        f"roll-outs would reach the explanation's start states), "
                        f"got {cfg.distill.dagger_rounds}")
    n_tasks = len(cfg.preset.tasks)
    dc = cfg.distill.dc_threshold
    if dc is not None and not 0 <= dc <= n_tasks:
        problems.append(f"distill.dc_threshold must be in 0..{n_tasks}, the task's subtask "
                        f"count ({cfg.preset.name}; roll-outs that completed MORE than it are "
                        f"kept), or None, got {dc}")
    return problems


def validate_config(cfg: Config) -> Config:
    """`cfg` unchanged, or one `SkillTreeError` line listing every problem (before any work)."""
    problems = config_problems(cfg)
    if problems:
        raise SkillTreeError("invalid configuration: " + "; ".join(problems))
    return cfg
