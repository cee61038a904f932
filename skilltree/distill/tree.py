"""`DistilledTree`: a fitted CART acting on full state vectors, saved as pickle-free JSON.

Trees are saved as JSON of the fitted arrays and reloaded into a real `DecisionTreeClassifier`
by setting the Cython `Tree` state from those arrays, so no artifact is ever unpickled.
"""

from __future__ import annotations

import inspect
import json
import os
from collections.abc import Sequence
from typing import Any

import numpy as np
import sklearn
from sklearn.tree import DecisionTreeClassifier
from sklearn.tree._tree import NODE_DTYPE, Tree

from skilltree.errors import ArtifactError, SkillTreeError
from skilltree.io import read_json, write_json

TREE_FORMAT = "skilltree.distilled_tree"
TREE_FORMAT_VERSION = 1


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

    def decision_signature(self) -> str:
        """Everything that decides the tree's predictions, as one string: two trees with equal
        signatures pick the same skill in every state, whatever their criterion or training
        counts, so one evaluation serves both."""
        tree = self.estimator.tree_
        picked = np.asarray(self.estimator.classes_)[np.argmax(tree.value[:, 0, :], axis=1)]
        return json.dumps({
            "feature_names": self.feature_names, "used_columns": self.used_columns.tolist(),
            "children_left": tree.children_left.tolist(),
            "children_right": tree.children_right.tolist(), "feature": tree.feature.tolist(),
            "threshold": tree.threshold.tolist(), "picked": picked.tolist(),
        })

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
