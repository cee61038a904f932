"""Stage 3: distil the high-level policy into a CART decision tree (pure core, no env rollouts).

The caller rolls out the trained high-level policy and records, at every high-level step, the
state, the skill the policy executed and (ideally) its full distribution pi_h(.|s). This module
turns those records into a scikit-learn `DecisionTreeClassifier` over the state, with the
caller's feature names, and measures how faithful it is.

Three choices differ from the authors' public code on purpose (see the method notes):

- labels are the policy's most likely skill by default (the code used sampled skills);
- fidelity is measured on states of held-out trajectories, never on the training set;
- features that are constant in the data (Kitchen's 30 goal dimensions) are reported and left
  out of the fit, so the tree can never test them.

Beyond the paper, `distill_with_dagger` refits the CART on the states that the CART itself
visits, labelled by the policy (DAgger, Ross et al. 2011; the policy-extraction step of VIPER,
Bastani et al. 2018). A tree fitted only to the policy's own roll-outs makes a few mistakes per
episode, and each mistake leads it into states the policy never visited, where it has seen no
data; labelling those states with the policy's choice is what closes that gap. A refit can also
make things worse (a new split that one bad round's states pulled in), so by default the tree
kept is the round whose own roll-outs completed the most subtasks, not simply the last.

Also beyond the paper, the default split criterion is not fixed to gini: one tree is fitted
with gini and one with entropy and the one that fits its training targets better is kept
(`DistillConfig.criterion`), because greedy CART's first splits sometimes trap one criterion.

Trees are saved as JSON of the fitted arrays and reloaded into a real `DecisionTreeClassifier`
by setting the Cython `Tree` state from those arrays, so no artifact is ever unpickled.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import sklearn
from sklearn.tree import DecisionTreeClassifier
from sklearn.tree._tree import NODE_DTYPE, Tree

from skilltree.config.distill import BEST_OF, DistillConfig
from skilltree.errors import ArtifactError, DatasetError, SkillTreeError
from skilltree.io import read_json, write_json

TREE_FORMAT = "skilltree.distilled_tree"
TREE_FORMAT_VERSION = 1
@dataclass(frozen=True)
class HighLevelDataset:
    """(state, skill) records of high-level steps, grouped into trajectories.

    Arrays are copied, converted to fixed dtypes and made read-only, so a dataset that passed
    validation stays valid. Trajectory ids are 0..T-1 and index `completed`.
    """

    states: np.ndarray
    """(N, D) float64 states at high-level decision steps."""
    labels: np.ndarray
    """(N,) int64 skill the policy executed there (a sample of pi_h, or its argmax when the
    roll-out acted greedily)."""
    trajectory_ids: np.ndarray
    """(N,) int64 trajectory of each state, in 0..T-1."""
    completed: np.ndarray
    """(T,) int64 subtasks each trajectory completed (what data cleaning filters on)."""
    policy_probs: np.ndarray | None = None
    """(N, K) float64 pi_h(.|s) at each state, or None; without it `labels` are taken to be the
    most likely skills."""

    def __post_init__(self) -> None:
        states = np.array(self.states, dtype=np.float64)
        labels = np.array(self.labels)
        traj = np.array(self.trajectory_ids)
        completed = np.array(self.completed)
        if states.ndim != 2:
            raise DatasetError(f"HighLevelDataset: states must be (N, D), got shape {states.shape}")
        n = states.shape[0]
        for name, arr in (("labels", labels), ("trajectory_ids", traj)):
            if arr.shape != (n,):
                raise DatasetError(f"HighLevelDataset: {name} must be ({n},), got {arr.shape}")
            if n and not np.issubdtype(arr.dtype, np.integer):
                raise DatasetError(f"HighLevelDataset: {name} must be integers, got {arr.dtype}")
        integer_completed = completed.size == 0 or np.issubdtype(completed.dtype, np.integer)
        if completed.ndim != 1 or not integer_completed:
            raise DatasetError(
                f"HighLevelDataset: completed must be a 1-D int array, got {completed.dtype} "
                f"{completed.shape}"
            )
        if not np.all(np.isfinite(states)):
            row = int(np.argwhere(~np.isfinite(states))[0, 0])
            raise DatasetError(f"HighLevelDataset: state {row} is not finite")
        if n and labels.min() < 0:
            raise DatasetError(f"HighLevelDataset: negative skill label {int(labels.min())}")
        if n and (traj.min() < 0 or traj.max() >= completed.shape[0]):
            raise DatasetError(
                f"HighLevelDataset: trajectory ids must lie in 0..{completed.shape[0] - 1}, got "
                f"{int(traj.min())}..{int(traj.max())}"
            )
        probs = None
        if self.policy_probs is not None:
            probs = np.array(self.policy_probs, dtype=np.float64)
            if probs.ndim != 2 or probs.shape[0] != n:
                raise DatasetError(
                    f"HighLevelDataset: policy_probs must be ({n}, K), got {probs.shape}"
                )
            if n and labels.max() >= probs.shape[1]:
                raise DatasetError(
                    f"HighLevelDataset: label {int(labels.max())} >= K = {probs.shape[1]} skills"
                )
            if not np.all(np.isfinite(probs)) or np.any(probs < 0):
                raise DatasetError("HighLevelDataset: policy_probs must be finite and >= 0")
        for name, arr in (
            ("states", states),
            ("labels", labels.astype(np.int64)),
            ("trajectory_ids", traj.astype(np.int64)),
            ("completed", completed.astype(np.int64)),
            ("policy_probs", probs),
        ):
            if arr is not None:
                arr.flags.writeable = False
            object.__setattr__(self, name, arr)

    @classmethod
    def from_trajectories(
        cls,
        states: Sequence[np.ndarray],
        labels: Sequence[np.ndarray],
        completed: Sequence[int],
        policy_probs: Sequence[np.ndarray] | None = None,
    ) -> HighLevelDataset:
        """Stack per-trajectory records (trajectory i gets id i), the shape a roll-out loop has."""
        if not (len(states) == len(labels) == len(completed)):
            raise DatasetError(
                f"HighLevelDataset: {len(states)} state arrays, {len(labels)} label arrays and "
                f"{len(completed)} completion counts; they must match"
            )
        if policy_probs is not None and len(policy_probs) != len(states):
            raise DatasetError(
                f"HighLevelDataset: {len(policy_probs)} probability arrays for {len(states)} "
                f"trajectories"
            )
        if not states:
            raise DatasetError("HighLevelDataset: no trajectories")
        ids = [np.full(len(s), i, dtype=np.int64) for i, s in enumerate(states)]
        return cls(
            states=np.concatenate([np.asarray(s, dtype=np.float64) for s in states]),
            labels=np.concatenate([np.asarray(lab) for lab in labels]).astype(np.int64),
            trajectory_ids=np.concatenate(ids),
            completed=np.asarray(completed, dtype=np.int64),
            policy_probs=None if policy_probs is None else np.concatenate(policy_probs),
        )

    @classmethod
    def concatenate(cls, parts: Sequence[HighLevelDataset]) -> HighLevelDataset:
        """One dataset of all `parts`' trajectories, in order (part j's ids shifted past part
        j-1's). Probabilities are kept only when every part has them."""
        if not parts:
            raise DatasetError("HighLevelDataset.concatenate: no datasets")
        offsets = np.cumsum([0] + [p.n_trajectories for p in parts[:-1]])
        probs = None
        if all(p.policy_probs is not None for p in parts):
            probs = np.concatenate([p.policy_probs for p in parts])
        return cls(
            states=np.concatenate([p.states for p in parts]),
            labels=np.concatenate([p.labels for p in parts]),
            trajectory_ids=np.concatenate([p.trajectory_ids + o for p, o in zip(parts, offsets,
                                                                                strict=True)]),
            completed=np.concatenate([p.completed for p in parts]),
            policy_probs=probs,
        )

    @property
    def n_states(self) -> int:
        return int(self.states.shape[0])

    @property
    def n_trajectories(self) -> int:
        return int(self.completed.shape[0])

    def most_likely(self) -> np.ndarray:
        """The policy's most likely skill per state: argmax of `policy_probs`, else `labels`."""
        if self.policy_probs is None:
            return self.labels
        return np.argmax(self.policy_probs, axis=1).astype(np.int64)

    def select_trajectories(self, keep: np.ndarray) -> HighLevelDataset:
        """The dataset restricted to trajectories `keep` (ids), renumbered 0..len(keep)-1.

        States keep their original order; the new id of a trajectory is its rank in sorted `keep`.
        """
        keep = np.unique(np.asarray(keep, dtype=np.int64))
        if keep.size and (keep[0] < 0 or keep[-1] >= self.n_trajectories):
            raise DatasetError(
                f"HighLevelDataset: trajectory ids to keep must lie in 0..{self.n_trajectories - 1}"
            )
        mask = np.isin(self.trajectory_ids, keep)
        new_id = np.full(self.n_trajectories, -1, dtype=np.int64)
        new_id[keep] = np.arange(keep.size)
        return HighLevelDataset(
            states=self.states[mask],
            labels=self.labels[mask],
            trajectory_ids=new_id[self.trajectory_ids[mask]],
            completed=self.completed[keep],
            policy_probs=None if self.policy_probs is None else self.policy_probs[mask],
        )

    def split_by_trajectory(
        self, heldout_fraction: float, rng: np.random.Generator
    ) -> tuple[HighLevelDataset, HighLevelDataset]:
        """(train, held-out) with whole trajectories on each side, so no episode leaks across.

        round(fraction * T) trajectories are held out, at least one when the fraction is positive
        and at least one always stays for training.
        """
        if not 0.0 <= heldout_fraction < 1.0:
            raise SkillTreeError(f"heldout_fraction must be in [0, 1), got {heldout_fraction}")
        t = self.n_trajectories
        n_held = int(round(heldout_fraction * t))
        if heldout_fraction > 0:
            n_held = max(n_held, 1)
        if n_held >= t:
            raise DatasetError(
                f"HighLevelDataset: {t} trajectory(ies) cannot be split into a training part and "
                f"{n_held} held-out trajectory(ies); record more episodes or set heldout_fraction=0"
            )
        order = rng.permutation(t)
        return self.select_trajectories(order[n_held:]), self.select_trajectories(order[:n_held])


def dc_filter(data: HighLevelDataset, threshold: int | None) -> HighLevelDataset:
    """Data cleaning: keep exactly the trajectories that completed MORE than `threshold` subtasks.

    `None` keeps everything. Removing failed episodes keeps the tree from imitating the policy
    where it was wrong, which is what the paper's DC variant does.
    """
    if threshold is None:
        return data
    return data.select_trajectories(np.flatnonzero(data.completed > threshold))


def effective_dc_threshold(completed: np.ndarray, threshold: int, min_fraction: float) -> int:
    """The largest threshold <= `threshold` that keeps at least max(1, ceil(min_fraction * T))
    of the T trajectories (kept = completed MORE than it); -1 keeps every trajectory."""
    completed = np.asarray(completed, dtype=np.int64)
    need = max(1, int(np.ceil(min_fraction * completed.size)))
    t = int(threshold)
    while t >= 0 and int(np.sum(completed > t)) < need:
        t -= 1
    return t


def constant_features(states: np.ndarray, names: Sequence[str]) -> list[str]:
    """Names of the features that take a single value over `states` (N, D).

    A constant feature carries no information about the skill in this data, and a tree that tests
    it would be explained by something the policy never saw vary; they are left out of the fit.
    Values are compared as float32, the precision the tree sees: a feature that varies only below
    it could never be split on either.
    """
    states = np.asarray(states, dtype=np.float32)
    if states.ndim != 2 or states.shape[1] != len(names):
        raise SkillTreeError(
            f"constant_features: states of shape {states.shape} do not match {len(names)} names"
        )
    if states.shape[0] == 0:
        return list(names)
    is_constant = np.all(states == states[:1], axis=0)
    return [name for name, c in zip(names, is_constant, strict=True) if c]


class DistilledTree:
    """A fitted CART over the used (non-constant) state features, acting on full state vectors.

    `estimator` is a plain `DecisionTreeClassifier` fitted on the used columns, with
    `feature_names_in_` set to their names, so sklearn's own tools (`export_text`, `plot_tree`,
    `decision_path`) apply to it directly. This wrapper selects the used columns itself, so callers
    always pass the full state the environment returns.
    """

    def __init__(
        self,
        estimator: DecisionTreeClassifier,
        feature_names: Sequence[str],
        used_columns: Sequence[int],
        skill_names: Sequence[str],
    ):
        self.estimator = estimator
        self.feature_names = [str(n) for n in feature_names]
        self.used_columns = np.asarray(used_columns, dtype=np.int64)
        self.skill_names = [str(n) for n in skill_names]
        if not hasattr(estimator, "tree_"):
            raise SkillTreeError("DistilledTree needs a fitted DecisionTreeClassifier")
        if estimator.n_features_in_ != self.used_columns.size:
            raise SkillTreeError(
                f"DistilledTree: the estimator has {estimator.n_features_in_} features but "
                f"{self.used_columns.size} used columns were given"
            )
        if self.used_columns.size and (
            self.used_columns.min() < 0 or self.used_columns.max() >= len(self.feature_names)
        ):
            raise SkillTreeError("DistilledTree: used column index outside the feature names")
        if int(np.max(estimator.classes_)) >= len(self.skill_names):
            raise SkillTreeError(
                f"DistilledTree: skill {int(np.max(estimator.classes_))} has no name among "
                f"{len(self.skill_names)} skill names"
            )

    # -- acting ---------------------------------------------------------------------------------
    @property
    def used_feature_names(self) -> list[str]:
        return [self.feature_names[i] for i in self.used_columns]

    @property
    def n_leaves(self) -> int:
        return int(self.estimator.get_n_leaves())

    @property
    def depth(self) -> int:
        return int(self.estimator.get_depth())

    def used_inputs(self, states: np.ndarray) -> np.ndarray:
        """Full (N, D) states -> the float32 (N, n_used) matrix the estimator was fitted on.

        float32 is what sklearn compares against thresholds, so explanations that re-check a
        split on these values agree with the tree bit for bit.
        """
        x = np.asarray(states, dtype=np.float32)
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != len(self.feature_names):
            raise SkillTreeError(
                f"DistilledTree: expected states with {len(self.feature_names)} features, got "
                f"shape {np.shape(states)}"
            )
        if not np.all(np.isfinite(x)):
            raise SkillTreeError("DistilledTree: states must be finite")
        return np.ascontiguousarray(x[:, self.used_columns])

    def predict(self, states: np.ndarray) -> np.ndarray:
        """Skill index (int64) for each full state in `states` (N, D); a (D,) state gives (1,)."""
        # check_input=False: `used_inputs` already validated and cast, and sklearn would otherwise
        # warn that a numpy array has no feature names.
        out = self.estimator.predict(self.used_inputs(states), check_input=False)
        return np.asarray(out, dtype=np.int64)

    def act(self, state: np.ndarray) -> int:
        """The skill index for one full state (D,), as the distilled policy acts."""
        return int(self.predict(np.asarray(state)[None, :])[0])

    def predict_proba(self, states: np.ndarray) -> np.ndarray:
        """(N, len(classes)) leaf class fractions, columns ordered as `estimator.classes_`."""
        return self.estimator.predict_proba(self.used_inputs(states), check_input=False)

    def decision_path(self, states: np.ndarray):  # -> scipy.sparse.csr_matrix
        """sklearn's node indicator (N, node_count) for full states."""
        return self.estimator.decision_path(self.used_inputs(states), check_input=False)

    def apply(self, states: np.ndarray) -> np.ndarray:
        """Leaf node id reached by each full state."""
        return self.estimator.apply(self.used_inputs(states), check_input=False)

    # -- persistence ----------------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        """Every fitted array of the tree plus the names needed to act and explain, as JSON."""
        est, tree = self.estimator, self.estimator.tree_
        params = {k: v for k, v in est.get_params().items() if _jsonable_param(v)}
        return {
            "format": TREE_FORMAT,
            "format_version": TREE_FORMAT_VERSION,
            "sklearn_version": sklearn.__version__,
            "params": params,
            "feature_names": self.feature_names,
            "used_columns": self.used_columns.tolist(),
            "used_feature_names": self.used_feature_names,
            "skill_names": self.skill_names,
            "classes": np.asarray(est.classes_).tolist(),
            "max_depth": int(tree.max_depth),
            "node_count": int(tree.node_count),
            "children_left": tree.children_left.tolist(),
            "children_right": tree.children_right.tolist(),
            "feature": tree.feature.tolist(),
            "threshold": tree.threshold.tolist(),
            "impurity": tree.impurity.tolist(),
            "n_node_samples": tree.n_node_samples.tolist(),
            "weighted_n_node_samples": tree.weighted_n_node_samples.tolist(),
            "missing_go_to_left": tree.missing_go_to_left.astype(int).tolist(),
            "value": tree.value.tolist(),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> DistilledTree:
        """Rebuild an identical `DecisionTreeClassifier` from `to_json` output, without pickle.

        The node table is rebuilt as a NumPy structured array and handed to `Tree.__setstate__`,
        the same entry point unpickling uses, but the data comes from plain JSON lists.
        """
        try:
            if d.get("format") != TREE_FORMAT:
                raise ValueError(f"format is {d.get('format')!r}, expected {TREE_FORMAT!r}")
            if int(d["format_version"]) > TREE_FORMAT_VERSION:
                raise ValueError(f"format_version {d['format_version']} is newer than this code")
            classes = np.asarray(d["classes"], dtype=np.int64)
            used_columns = np.asarray(d["used_columns"], dtype=np.int64)
            n_nodes = int(d["node_count"])
            nodes = np.zeros(n_nodes, dtype=NODE_DTYPE)
            for field, key in (
                ("left_child", "children_left"),
                ("right_child", "children_right"),
                ("feature", "feature"),
                ("threshold", "threshold"),
                ("impurity", "impurity"),
                ("n_node_samples", "n_node_samples"),
                ("weighted_n_node_samples", "weighted_n_node_samples"),
                ("missing_go_to_left", "missing_go_to_left"),
            ):
                column = np.asarray(d[key])
                if column.shape != (n_nodes,):
                    raise ValueError(f"{key} has shape {column.shape}, expected ({n_nodes},)")
                nodes[field] = column
            values = np.ascontiguousarray(np.asarray(d["value"], dtype=np.float64))
            tree = Tree(used_columns.size, np.array([classes.size], dtype=np.intp), 1)
            tree.__setstate__(
                {
                    "max_depth": int(d["max_depth"]),
                    "node_count": n_nodes,
                    "nodes": nodes,
                    "values": values,
                }
            )
            allowed = set(inspect.signature(DecisionTreeClassifier).parameters)
            est = DecisionTreeClassifier(**{k: v for k, v in d["params"].items() if k in allowed})
            est.n_features_in_ = int(used_columns.size)
            est.feature_names_in_ = np.asarray(d["used_feature_names"], dtype=object)
            est.n_outputs_ = 1
            est.classes_ = classes
            est.n_classes_ = np.int64(classes.size)
            est.max_features_ = int(used_columns.size)
            est.tree_ = tree
            return cls(est, d["feature_names"], used_columns, d["skill_names"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ArtifactError(f"distilled tree JSON is not valid: {exc}") from None

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the tree as JSON, atomically."""
        write_json(path, self.to_json())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> DistilledTree:
        """Read a tree written by `save`; a corrupt file raises a one-line `ArtifactError`."""
        d = read_json(path)
        if not isinstance(d, dict):
            raise ArtifactError(f"{path}: not a distilled tree (top level is not an object)")
        try:
            return cls.from_json(d)
        except ArtifactError as exc:
            raise ArtifactError(f"{path}: {exc}") from None


def _jsonable_param(value: Any) -> bool:
    return value is None or isinstance(value, bool | int | float | str)


def fit_distilled_tree(
    data: HighLevelDataset,
    feature_names: Sequence[str],
    skill_names: Sequence[str],
    config: DistillConfig,
    extra: HighLevelDataset | None = None,
) -> tuple[DistilledTree, dict[str, Any]]:
    """Clean, split by trajectory, drop constant features, fit the CART and measure fidelity.

    `extra` (the states DAgger's CART roll-outs visited, labelled by the policy) joins the
    training set as it is: it is neither cleaned (its labels are the policy's, not the CART's
    executed choices) nor held out, so `fidelity` stays measured on the policy's own held-out
    trajectories whatever `extra` holds.

    Returns the tree and a report: `fidelity` is the tree's agreement with the policy's most
    likely skill on the held-out trajectories' states (None when nothing is held out),
    `train_agreement` its agreement with its own training targets, plus sizes and what was dropped.
    The held-out trajectories are `dc_filter(data, dc_threshold).split_by_trajectory(
    heldout_fraction, np.random.default_rng(seed))[1]`, so a caller can reproduce the split.
    Constant features are found on the training trajectories, the only states the fit sees.
    """
    feature_names = [str(n) for n in feature_names]
    if data.states.shape[1] != len(feature_names):
        raise SkillTreeError(
            f"fit_distilled_tree: states have {data.states.shape[1]} features but "
            f"{len(feature_names)} feature names were given"
        )
    if len(set(feature_names)) != len(feature_names):
        raise SkillTreeError("fit_distilled_tree: feature names must be unique")
    n_skills = len(skill_names)
    top = max(int(data.labels.max()), int(data.most_likely().max())) if data.n_states else -1
    if top >= n_skills:
        raise SkillTreeError(
            f"fit_distilled_tree: skill labels reach {top} but only {n_skills} skill names were "
            f"given"
        )

    cleaned = dc_filter(data, config.dc_threshold)
    if cleaned.n_states == 0:
        best = int(data.completed.max()) if data.n_trajectories else 0
        raise DatasetError(
            f"data cleaning kept no trajectory: none completed more than {config.dc_threshold} "
            f"subtasks (best: {best}); lower dc_threshold or improve the policy"
        )
    rng = np.random.default_rng(config.seed)
    train, heldout = cleaned.split_by_trajectory(config.heldout_fraction, rng)
    n_policy_train_states = train.n_states
    if extra is not None:
        if extra.states.shape[1] != len(feature_names):
            raise SkillTreeError(
                f"fit_distilled_tree: extra states have {extra.states.shape[1]} features but "
                f"{len(feature_names)} feature names were given"
            )
        train = HighLevelDataset.concatenate([train, extra])

    dropped = constant_features(train.states, feature_names)
    used_columns = [i for i, n in enumerate(feature_names) if n not in set(dropped)]
    if not used_columns:
        raise DatasetError(
            "every state feature is constant over the training trajectories; nothing to split on"
        )
    targets = train.most_likely() if config.labels == "most_likely" else train.labels

    x_train = np.ascontiguousarray(train.states[:, used_columns].astype(np.float32))
    candidates = BEST_OF if config.criterion == "best" else (config.criterion,)
    fits = {
        criterion: DecisionTreeClassifier(
            criterion=criterion,
            max_depth=config.max_depth,
            min_samples_leaf=config.min_samples_leaf,
            random_state=config.seed,
        ).fit(x_train, targets)
        for criterion in candidates
    }
    agreement = {c: float(np.mean(f.predict(x_train) == targets)) for c, f in fits.items()}
    est = fits[max(agreement, key=agreement.__getitem__)]  # max keeps the first of equals: gini
    # Fitting on a bare array leaves no names; record the caller's, as fitting a DataFrame would.
    est.feature_names_in_ = np.asarray([feature_names[i] for i in used_columns], dtype=object)
    tree = DistilledTree(est, feature_names, used_columns, skill_names)

    train_pred = tree.predict(train.states)
    fidelity = majority = None
    if heldout.n_states:
        heldout_ref = heldout.most_likely()
        fidelity = float(np.mean(tree.predict(heldout.states) == heldout_ref))
        # What always predicting the commonest training target would score: context for fidelity.
        majority = float(np.mean(heldout_ref == np.bincount(targets).argmax()))
    report = {
        "fidelity": fidelity,
        "fidelity_majority_baseline": majority,
        "train_agreement": float(np.mean(train_pred == targets)),
        "train_fidelity": float(np.mean(train_pred == train.most_likely())),
        "n_leaves": tree.n_leaves,
        "depth": tree.depth,
        "criterion": est.criterion,
        "criterion_train_agreement": agreement,
        "constant_features": dropped,
        "used_features": tree.used_feature_names,
        "labels": config.labels,
        "fidelity_reference": (
            "argmax policy_probs" if data.policy_probs is not None else "recorded labels"
        ),
        "dc_threshold": config.dc_threshold,
        "n_trajectories": data.n_trajectories,
        "n_trajectories_kept": cleaned.n_trajectories,
        "n_train_trajectories": train.n_trajectories,
        "n_heldout_trajectories": heldout.n_trajectories,
        "n_train_states": train.n_states,
        "n_heldout_states": heldout.n_states,
        "n_extra_states": train.n_states - n_policy_train_states,
    }
    return tree, report


TreeRollout = Callable[[DistilledTree, int], HighLevelDataset]
"""(tree, round) -> the trajectories of `tree` acting, with the POLICY's pi_h(.|s) and skill
labels recorded at every state it visited (`completed` counts the tree's own subtasks)."""


def distill_with_dagger(
    data: HighLevelDataset,
    feature_names: Sequence[str],
    skill_names: Sequence[str],
    config: DistillConfig,
    rollout: TreeRollout,
    start: tuple[DistilledTree, dict[str, Any]] | None = None,
) -> tuple[DistilledTree, dict[str, Any]]:
    """Fit on `data`, then `config.dagger_rounds` times: roll out the tree, add what it visited
    (labelled by the policy) to the training set, refit. Returns the selected fit.

    `start` is the plain fit `fit_distilled_tree(data, feature_names, skill_names, config)`
    when the caller already has it (the pipeline's DC+D tree); it is not fitted again.
    `rollout(tree, r)` must use fresh seeds for every `r`: round r = dagger_rounds + 1 is the
    selection roll-out of the last refit.

    The report is the selected fit's, plus `dagger`: per round, the CART that acted (round r
    acts with the tree of round r-1; round 1 with the plain fit) and how it did, i.e. its mean
    completed subtasks over its roll-outs and its agreement with the policy's most likely
    skill on the states it visited, measured before those states were added to the fit; and
    `dagger_selected_round`, the round whose refit was kept (0: the plain fit).
    """
    if start is None:
        start = fit_distilled_tree(data, feature_names, skill_names, config)
    fits = [(start[0], dict(start[1]))]
    visited: list[HighLevelDataset] = []
    rounds = []
    last = config.dagger_rounds + (1 if config.dagger_select and config.dagger_rounds else 0)
    for r in range(1, last + 1):
        tree = fits[-1][0]
        new = rollout(tree, r)
        if new.n_states == 0:
            raise DatasetError(f"DAgger round {r}: the CART roll-outs recorded no state")
        rounds.append({
            "round": r,
            "acting_tree_leaves": tree.n_leaves,
            "acting_tree_acs": float(np.mean(new.completed)),
            "on_tree_fidelity": float(np.mean(tree.predict(new.states) == new.most_likely())),
            "states_added": new.n_states if r <= config.dagger_rounds else 0,
        })
        if r > config.dagger_rounds:
            break  # the selection roll-out: scored, not learned from
        visited.append(new)
        fits.append(fit_distilled_tree(data, feature_names, skill_names, config,
                                       extra=HighLevelDataset.concatenate(visited)))
    if config.dagger_select and config.dagger_rounds:
        scores = [r["acting_tree_acs"] for r in rounds]  # scores[i] belongs to fits[i]
        selected = max(range(len(scores)), key=lambda i: (scores[i], i))
    else:
        selected = len(fits) - 1
    tree, report = fits[selected][0], dict(fits[selected][1])
    report["dagger"] = rounds
    report["dagger_rounds"] = config.dagger_rounds
    report["dagger_selected_round"] = selected
    return tree, report
