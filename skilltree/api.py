"""The Python API over a finished run: `run = skilltree.load("runs/NAME")`.

A `Run` answers what its policies would do in a state (`act`), why (`explain`), what each skill
does (`skills`), how well they do on any task of the family (`evaluate`), and what the run's own
evaluation measured (`results`). Nothing here writes to the run directory.

    run = skilltree.load("runs/minikitchen-mkbl-seed0")
    run.act(obs, policy="dc+d")          # the paper's distilled DC+D tree's skill per state
    run.explain(obs).text                # its root-to-leaf tests, in words
    run.evaluate(episodes=20, tasks=("kettle", "light switch"))
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from skilltree.config import Config, config_from_dict
from skilltree.distill import DistilledTree, ours_trees
from skilltree.errors import ArtifactError, SkillTreeError
from skilltree.evaluate import PolicyResult
from skilltree.explain.paths import DecisionStep, decision_path_text, decision_steps
from skilltree.io import read_json
from skilltree.models.skill_model import SkillModel
from skilltree.models.soft_tree import SoftDecisionTree
from skilltree.pipeline.artifacts import policy, row_name, skill_model, stored_trees
from skilltree.pipeline.stages import evaluate_run, run_policies
from skilltree.rl.rollout import Selector
from skilltree.runs import RunDir
from skilltree.threads import torch_threads

POLICIES: dict[str, str] = {
    "prior": "Prior (reference)",
    "soft": "SkillTree",
    "greedy": "SkillTree (greedy)",
    "hard": "SkillTree (hard)",
    "d": "SkillTree D",
    "dc+d": "SkillTree DC+D",
    "d-best": "SkillTree D (ours: best criterion)",
    "dc+d-best": "SkillTree DC+D (ours: best criterion, threshold fallback)",
    "dc+d+dagger": "SkillTree DC+D+DAgger",
}
"""`act`/`explain` policy names -> the row names of the run's results table. `soft` samples from
the soft tree's mixture, `greedy` takes its most likely skill, `hard` routes to one leaf; `d` and
`dc+d` are the paper's distilled trees, `d-best`, `dc+d-best` and `dc+d+dagger` ours (`d-best`
and `dc+d-best` name our trees under whichever `distill.criterion` the run used)."""
_OURS = {"d-best": 0, "dc+d-best": 1}
"""The `POLICIES` keys of our D and DC+D, whose row names follow the run's criterion."""


@dataclass(frozen=True)
class Skill:
    """One learned skill, as the `explain` stage measured it."""

    index: int
    """k, the skill's codebook index (what the trees output)."""
    description: str
    """What the skill does, in words, from the measurements below."""
    success: dict[str, float]
    """Per subtask, the fraction of episodes that complete it when this skill runs throughout."""


@dataclass(frozen=True)
class Explanation:
    """Why a policy chose `skill` in one state."""

    policy: str
    """The policy name (a key of `POLICIES`)."""
    skill: int
    """The chosen skill."""
    skill_description: str
    """What that skill does ('' before the explain stage has run)."""
    leaf: int
    """The leaf reached (sklearn node id for a CART, leaf index for the soft tree)."""
    steps: list[DecisionStep]
    """A CART's root-to-leaf tests, read from sklearn's `decision_path`; empty for soft trees."""
    soft_path: dict[str, Any] | None
    """For the soft tree: its hard path with each node's branch probability and top features."""
    text: list[str]
    """The explanation in words, one line per test, then the choice."""


@dataclass(frozen=True)
class Results:
    """A run's evaluation table: one `PolicyResult` per policy, on the same start states."""

    env: str
    tasks: tuple[str, ...]
    seed: int
    episodes: int
    rows: tuple[PolicyResult, ...]

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Results:
        rows = tuple(PolicyResult(**{**r, "out_of_order": r.get("out_of_order", {})})
                     for r in data["rows"])
        return cls(env=str(data["env"]), tasks=tuple(data["tasks"]), seed=int(data["seed"]),
                   episodes=int(data["episodes"]), rows=rows)

    def row(self, name: str) -> PolicyResult:
        """The row named `name` (a table name like 'SkillTree DC+D' or a `POLICIES` key)."""
        wanted = POLICIES.get(name, name)
        # Our trees are named after the run's criterion: any "... (ours: <criterion> ...)" row.
        prefix = wanted.split("(ours: ")[0] + "(ours: " if name in _OURS else None
        for r in self.rows:
            if r.name == wanted or (prefix is not None and r.name.startswith(prefix)):
                return r
        raise KeyError(f"no row {wanted!r}; rows: {', '.join(r.name for r in self.rows)}")

    def to_frame(self) -> Any:
        """The table as a pandas DataFrame, one row per policy (needs pandas)."""
        import pandas as pd  # optional: only this method needs it

        records = []
        for r in self.rows:
            rec = {"policy": r.name, "acs_mean": r.acs_mean, "acs_std": r.acs_std,
                   "leaves": r.leaves, "length_mean": r.length_mean, "episodes": r.episodes,
                   "unavailable": r.unavailable}
            rec.update({f"success/{t}": r.success.get(t) for t in self.tasks})
            records.append(rec)
        return pd.DataFrame.from_records(records).set_index("policy")


class Run:
    """A finished run directory, loaded on demand (models are read once, when first needed)."""

    def __init__(self, path: str | Path):
        self.run_dir = RunDir(Path(path))
        config_file = self.run_dir.file("config.json")
        if not config_file.exists():
            raise ArtifactError(f"{config_file}: not found; is {path} a skilltree run directory?")
        self.config: Config = config_from_dict(read_json(config_file))
        for stage in ("pretrain", "train", "distill"):
            if not self.run_dir.done_marker(stage).exists():
                raise ArtifactError(f"{self.run_dir.path}: stage '{stage}' has not finished; "
                                    f"run `skilltree run` (or `skilltree {stage}`) first")

    @property
    def path(self) -> Path:
        return self.run_dir.path

    @functools.cached_property
    def skill_model(self) -> SkillModel:
        """Stage 1's skill model (decoder, codebook, prior, state normalisation)."""
        return skill_model(self.run_dir)

    @functools.cached_property
    def _policy(self) -> tuple[SoftDecisionTree, torch.Tensor]:
        return policy(self.run_dir)

    @property
    def tree(self) -> SoftDecisionTree:
        """Stage 2's soft-decision-tree policy."""
        return self._policy[0]

    @functools.cached_property
    def _stored_trees(self) -> dict[str, Any]:
        return {row_name(t.name): t for t in stored_trees(self.run_dir)[0]}

    @functools.cached_property
    def distilled(self) -> dict[str, DistilledTree]:
        """Stage 3's fitted CARTs by name ('D', 'DC+D', 'DC+D (ours: ...)', 'DC+D+DAgger');
        a tree Stage 3 could not fit (see `results`) is absent."""
        return {t.name: t.tree for t in self._stored_trees.values() if t.tree is not None}

    def _row_name(self, policy_name: str) -> str:
        """The results row of `POLICIES` key `policy_name` in this run."""
        if policy_name in _OURS:
            return row_name(ours_trees(self.config.distill)[_OURS[policy_name]].name)
        return POLICIES[policy_name]

    def _tree_of(self, policy_name: str) -> DistilledTree:
        stored = (self._stored_trees.get(self._row_name(policy_name))
                  if policy_name in POLICIES else None)
        if stored is None:
            raise SkillTreeError(f"policy {policy_name!r} is not a distilled tree of this run")
        if stored.tree is None:
            raise SkillTreeError(f"this run has no {stored.name} tree: {stored.unavailable}")
        return stored.tree

    def _selector(self, policy_name: str, seed: int) -> Selector:
        if policy_name not in POLICIES:
            raise SkillTreeError(f"unknown policy {policy_name!r}; valid: {', '.join(POLICIES)}")
        tree, codebook = self._policy
        rows = run_policies(self.config, self.skill_model, tree, codebook, self.distilled, seed)
        by_name = {name: select for name, select, _, _ in rows}
        wanted = self._row_name(policy_name)
        if wanted not in by_name:
            stored = self._stored_trees.get(wanted)
            why = "" if stored is None or stored.tree is not None else f": {stored.unavailable}"
            raise SkillTreeError(f"this run has no {wanted!r} policy{why}")
        return by_name[wanted]

    def _states(self, obs: Any) -> tuple[np.ndarray, bool]:
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        x = x.reshape(1, -1) if single else x
        dim = self.skill_model.config.obs_dim
        if x.ndim != 2 or x.shape[1] != dim:
            raise SkillTreeError(f"states must have shape ({dim},) or (N, {dim}), "
                                 f"got {np.asarray(obs).shape}")
        return x, single

    def act(self, obs: Any, policy: str = "dc+d", seed: int = 0) -> Any:
        """The skill `policy` chooses in each state: an int for one state (obs_dim,), an array
        for a batch (N, obs_dim). `soft` and `prior` sample, from a generator seeded `seed`."""
        x, single = self._states(obs)
        skills = np.asarray(self._selector(policy, seed)(x), dtype=np.int64)
        return int(skills[0]) if single else skills

    @functools.cached_property
    def _explain_json(self) -> dict[str, Any] | None:
        path = self.run_dir.file("explain.json")
        return read_json(path) if path.exists() else None

    @property
    def skills(self) -> list[Skill]:
        """Every skill with its description and its skill x subtask success row."""
        info = self._explain_json
        if info is None:
            raise ArtifactError(f"{self.run_dir.file('explain.json')}: not found; run "
                                "`skilltree explain` first")
        subtasks = list(info["subtasks"])
        return [Skill(index=k, description=str(desc),
                      success={s: float(v) for s, v in zip(subtasks, row, strict=True)})
                for k, (desc, row) in enumerate(zip(info["skill_descriptions"],
                                                    info["skill_subtask_matrix"], strict=True))]

    def _descriptions(self) -> list[str] | None:
        info = self._explain_json
        return None if info is None else [str(d) for d in info["skill_descriptions"]]

    def explain(self, obs: Any, policy: str = "dc+d") -> Explanation:
        """Why `policy` picks its skill in the one state `obs`: a CART's tests along the path
        sklearn's `decision_path` takes, or the soft tree's most probable path."""
        x, single = self._states(obs)
        if not single and len(x) != 1:
            raise SkillTreeError(f"explain takes one state, got {len(x)}")
        descriptions = self._descriptions()
        if policy in ("hard", "soft", "greedy"):
            normalized = self.skill_model.normalize_obs(torch.as_tensor(x[0]))
            path = self.tree.explain(normalized)
            skill = self.act(x[0], "hard") if policy == "hard" else self.act(x[0], "greedy")
            text = [f"node {n['node']}: go {n['direction']} (p = {n['branch_probability']:.2f})"
                    for n in path["path"]]
            if policy == "hard":
                text.append(f"leaf {path['leaf']}: choose skill {skill}")
            else:  # the mixture over every leaf decides, not the most probable leaf alone
                text.append(f"most probable leaf {path['leaf']}; the soft mixture over all "
                            f"leaves makes skill {skill} the most likely")
            return Explanation(policy, skill, descriptions[skill] if descriptions else "",
                               int(path["leaf"]), [], path, text)
        tree = self._tree_of(policy)
        steps, leaf = decision_steps(tree, x[0])
        skill = int(tree.predict(x)[0])
        text = decision_path_text(tree, x[0], descriptions)
        return Explanation(policy, skill, descriptions[skill] if descriptions else "", leaf,
                           steps, None, text)

    @property
    def results(self) -> Results:
        """The run's own evaluation (results.json)."""
        path = self.run_dir.file("results.json")
        if not path.exists():
            raise ArtifactError(f"{path}: not found; run `skilltree evaluate` first")
        return Results.from_json(read_json(path))

    def evaluate(self, episodes: int | None = None, tasks: Sequence[str] | None = None,
                 seed_offset: int | None = None) -> Results:
        """Evaluate every policy again, writing nothing: on `tasks` (any ordered subtasks of
        the family; default the run's), `episodes` per policy, start states seeded
        `seed + seed_offset` (default the run's own evaluation settings)."""
        ecfg = self.config.evaluate
        cfg = replace(self.config,
                      tasks=tuple(tasks) if tasks is not None else self.config.tasks,
                      evaluate=replace(ecfg,
                                       episodes=ecfg.episodes if episodes is None else episodes,
                                       seed_offset=(ecfg.seed_offset if seed_offset is None
                                                    else seed_offset)))
        with torch_threads(1):  # as the pipeline's stages run: small batches, one thread is fastest
            rows = evaluate_run(cfg, self.run_dir)
        return Results(env=cfg.preset.env_id, tasks=tuple(cfg.preset.tasks), seed=cfg.seed,
                       episodes=cfg.evaluate.episodes, rows=tuple(rows))


def load(path: str | Path) -> Run:
    """The finished run directory `path` (a `skilltree run` output)."""
    return Run(path)
